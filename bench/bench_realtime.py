"""Benchmark: the controller's 1 kHz real-time loop against a bare rclpy 1 kHz timer.

The ``controller`` node runs in realtime mode (``mode: realtime``, ``realtime_duration``
= the benchmark's duration, 60 s, or 10 s with ``--quick``), once with each
``realtime_trigger`` (``timer``: its own wall-clock ticks; ``sample``: a tick per arriving
sample, phase-locked to the simulator's clock), beside the ``joint_sim`` node
in realtime mode, which runs one trial of the paper's trajectory lengthened to cover the
loop's duration but its first and last :data:`MARGIN_S` seconds (its 1 kHz wall-clock loop
publishes the encoder samples, the controller's loop answers them). Reported:

* the controller's tick periods (time between consecutive ticks of its loop, both within
  the simulator's trial: before and after it, trigger ``sample`` ticks every two periods
  for want of samples): p50, p99, p99.9, max, and the number of periods longer than 2 ms
  (a tick at least one full period late);
* lost samples: encoder samples the controller never acted on (``samples_skipped``: a
  newer one arrived before its next tick), its ticks without a new sample, and the
  simulator's counters (commands missing at a sample, late, loop overruns).

The node reports p50, p99 and max on ``/diagnostics``, not the whole distribution; so the
controller runs in a child process that is the console script's ``main`` (the same
:func:`hilc_ros.framework.main` with the same node) and, after
the node exits, saves the tick times the node recorded (``tick_times()``, on the
CLOCK_MONOTONIC of every process) for this benchmark. Its ``/diagnostics`` figures (over
the whole loop) are kept beside ours as a cross-check.

The baseline is a bare rclpy node with ``create_timer(0.001)`` spun by rclpy's default
SingleThreadedExecutor, alone, for the same duration, right after (same run); its period
is the time between consecutive callbacks. A full run repeats the three (timer trigger,
sample trigger, bare timer) :data:`REPEATS` times and reports medians.

Run alone: ``.venv/bin/python bench/bench_realtime.py [--quick] [--out FILE]``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from bench_ros import Driver, node, ros_env, run_alone, script, set_params, work_dir, write_params
from bench_simulator import config_data, scenario
from hilc_experiment.orchestrate import NodeProcess, stop_processes
from hilc_ros.protocol.network import configure_ros_network
from numpy.typing import NDArray

#: Loop duration of a full and of a quick run [s].
DURATION_S = 60.0
QUICK_DURATION_S = 10.0
#: The simulator's trial starts after the loop started and ends this long before it
#: ends, at most [s] (the controller's start-up is not part of the loop).
MARGIN_S = 2.5
#: A tick period above this is counted as late [s].
LATE_PERIOD_S = 0.002
#: Longest wait for a process to come up or to finish beyond its duration [s].
SLACK_S = 60.0
PERIOD_S = 0.001
#: Repeats of a full run (each: both triggers and the bare timer, 60 s each).
REPEATS = 3
#: The controller's ``realtime_trigger`` values measured, in this order.
TRIGGERS = ("timer", "sample")


def tick_statistics(periods: NDArray[np.float64]) -> dict[str, Any]:
    """p50, p99, p99.9 and max tick period [ms], mean rate, and periods over 2 ms."""
    p50, p99, p999 = np.percentile(periods, [50.0, 99.0, 99.9]) * 1e3
    return {
        "periods": int(periods.size),
        "period_p50_ms": float(p50),
        "period_p99_ms": float(p99),
        "period_p99_9_ms": float(p999),
        "period_max_ms": float(periods.max() * 1e3),
        "mean_rate_hz": float(1.0 / periods.mean()),
        "periods_over_2ms": int(np.count_nonzero(periods > LATE_PERIOD_S)),
    }


# ---------------------------------------------------------------------------- child roles
def controller_role(ticks_out: Path, ros_args: list[str]) -> int:
    """The controller node's main, then its recorded tick times to ``ticks_out``."""
    configure_ros_network()
    from hilc_ros.controller import ControllerNode
    from hilc_ros.framework import main as run_node

    class Recorded(ControllerNode):
        """The controller, saving its tick times when it closes."""

        def close(self) -> None:
            np.save(ticks_out, self.tick_times())
            super().close()

    return int(run_node(Recorded, ros_args))


def timer_role(duration: float, periods_out: Path) -> int:
    """A bare rclpy 1 kHz timer for ``duration`` seconds; its periods to ``periods_out``."""
    configure_ros_network()
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    rclpy.init()
    bare = rclpy.create_node("bench_bare_timer")
    stamps = np.zeros(round(duration / PERIOD_S) + 1000)
    count = [0]

    def tick() -> None:
        i = count[0]
        if i < stamps.size:
            stamps[i] = time.perf_counter()
            count[0] = i + 1

    bare.create_timer(PERIOD_S, tick)
    executor = SingleThreadedExecutor()
    executor.add_node(bare)
    try:
        end = time.perf_counter() + duration
        while time.perf_counter() < end:
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        return 130
    finally:
        executor.shutdown(timeout_sec=1.0)
        bare.destroy_node()
        rclpy.try_shutdown()
    np.save(periods_out, np.diff(stamps[: count[0]]))
    return 0


# ---------------------------------------------------------------------------- the run
def _controller_values(driver: Driver) -> dict[str, str]:
    return driver.status.get("controller", {})


def run(
    quick: bool = False, say: Callable[[str], None] = print, workdir: Path | None = None
) -> dict[str, Any]:
    """The real-time loop with the simulator for each trigger, then the bare timer; repeated.

    Each repeat runs trigger ``timer``, trigger ``sample`` and the bare timer in turn (a
    change of the machine's load affects all three alike); every figure is the median
    over the repeats, each repeat's figures are kept under ``runs``.

    Parameters
    ----------
    quick
        One repeat of 10 s instead of :data:`REPEATS` of 60 s.
    say
        Progress messages.
    workdir
        Where parameter files, logs and period arrays go (kept); temporary if None.

    Returns
    -------
    dict
        ``duration_s``, ``repeats``, ``trial_s``, ``trial_samples``; ``triggers``: for
        ``timer`` and ``sample`` (the controller's ``realtime_trigger``), ``controller``
        (its tick statistics, see :func:`tick_statistics`, with ``samples_skipped``,
        ``ticks_without_sample``, ``answered``), ``joint_sim`` (its counters),
        ``lost_samples`` (samples the controller never acted on), ``missing_commands``
        (samples the simulator integrated without a new command), ``late_commands``
        (integrated commands computed from an older sample), ``trial_within_loop`` (every
        repeat's trial ran inside the loop), and ``runs`` (each repeat's record, with the
        node's own ``/diagnostics`` figures and a timeline); ``bare_timer``: tick
        statistics and ``runs``.
    """
    duration = QUICK_DURATION_S if quick else DURATION_S
    repeats = 1 if quick else REPEATS
    runs: dict[str, list[dict[str, Any]]] = {t: [] for t in TRIGGERS}
    bare_runs: list[dict[str, Any]] = []
    with work_dir(workdir, "realtime") as work:
        for i in range(repeats):
            for trigger in TRIGGERS:
                say(f"    repeat {i + 1}/{repeats}, controller trigger {trigger}:")
                runs[trigger].append(_loop_run(trigger, duration, work / f"{trigger}_{i}", say))
            say(f"    repeat {i + 1}/{repeats}, bare rclpy timer for {duration:g} s")
            bare_runs.append(_bare_timer_run(duration, work / f"timer_{i}"))
    first = runs[TRIGGERS[0]][0]
    return {
        "duration_s": duration,
        "repeats": repeats,
        "trial_s": first["trial_s"],
        "trial_samples": first["trial_samples"],
        "triggers": {t: _median_record(r) for t, r in runs.items()},
        "bare_timer": {
            "executor": "SingleThreadedExecutor",
            **_median_of(bare_runs),
            "runs": bare_runs,
        },
    }


def _median(values: Sequence[float]) -> float | int:
    """The median; an int for counts (an odd number of them, or an integral median)."""
    m = float(np.median(values))
    return int(m) if all(isinstance(v, int) for v in values) and m.is_integer() else m


def _median_of(records: Sequence[Mapping[str, Any]]) -> dict[str, float | int]:
    """The median of each numeric field over records with the same fields."""
    keys = [k for k, v in records[0].items() if isinstance(v, int | float)]
    return {k: _median([r[k] for r in records]) for k in keys}


def _median_record(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """A trigger's figures: medians over its repeats, and the repeats."""
    late = [int(r["joint_sim"]["late_commands"]) for r in runs]
    return {
        "controller": _median_of([r["controller"] for r in runs]),
        "joint_sim": _median_of([_numbers(r["joint_sim"]) for r in runs]),
        "lost_samples": _median([r["lost_samples"] for r in runs]),
        "missing_commands": _median([r["missing_commands"] for r in runs]),
        "late_commands": _median(late),
        "trial_within_loop": all(r["trial_within_loop"] for r in runs),
        "runs": runs,
    }


def _numbers(values: Mapping[str, Any]) -> dict[str, float | int]:
    """/diagnostics strings as numbers (counts as int), unreported ones left out."""
    out: dict[str, float | int] = {}
    for k, v in values.items():
        if v is not None:
            out[k] = int(v) if isinstance(v, str) and v.lstrip("-").isdigit() else float(v)
    return out


def _bare_timer_run(duration: float, work: Path) -> dict[str, Any]:
    """A bare rclpy 1 kHz timer process for ``duration``; its tick statistics."""
    logs = work / "logs"
    periods = work / "timer_periods.npy"
    timer = script(
        "timer",
        Path(__file__),
        ["--role", "timer", "--duration", str(duration), "--periods-out", str(periods)],
        logs,
        ros_env(logs),
    )
    try:
        timer.start()
        code = timer.wait(duration + SLACK_S)
    finally:
        stop_processes([timer])
    if code != 0:
        raise RuntimeError(timer.describe_exit(-1 if code is None else code))
    return tick_statistics(np.load(periods))


def _loop_run(
    trigger: str, duration: float, work: Path, say: Callable[[str], None]
) -> dict[str, Any]:
    """One real-time trial beside the controller's loop with this trigger."""
    trial_s = duration - 2 * MARGIN_S
    data = config_data()
    data["/**"]["ros__parameters"]["trajectory"]["duration"] = trial_s
    set_params(data, "joint_sim", mode="realtime")
    set_params(
        data, "controller", mode="realtime", realtime_duration=duration, realtime_trigger=trigger
    )
    sc = scenario(data)
    n = sc.common.n_samples
    logs = work / "logs"
    params = write_params(data, work / "params.yaml")
    env = ros_env(logs)
    sim = node("joint_sim", params, logs, env)
    ctl_ticks = work / "controller_ticks.npy"
    ctl = script(
        "controller",
        Path(__file__),
        [
            *("--role", "controller", "--ticks-out", str(ctl_ticks)),
            *("--ros-args", "--params-file", str(params)),
        ],
        logs,
        env,
    )
    children: list[NodeProcess] = [sim, ctl]
    driver: Driver | None = None
    timeline: dict[str, float] = {}
    try:
        sim.start()
        driver = Driver(f"bench_realtime_{os.getpid()}", [sim])
        driver.wait_for_services()
        driver.publish_arrays(sc.feedforward)
        ctl.start()
        t0 = time.perf_counter()
        driver.processes.append(ctl)
        driver.wait_controller_holds(sc.feedforward.trial_id)
        timeline["controller_ready_s"] = time.perf_counter() - t0
        driver.call("reset")
        timeline["trial_start_s"] = time.perf_counter() - t0
        driver.call("start")
        started_at = time.perf_counter()
        say(f"    real-time trial of {trial_s:g} s running beside the {duration:g} s loop")
        driver.spin_until(lambda: bool(driver.done), "waiting for the trial", trial_s + SLACK_S)
        done_at = driver.done[-1][0]
        timeline["trial_done_s"] = done_at - t0
        # The trial must have ended while the loop ran, or the counters mean little.
        covered = _controller_values(driver).get("finished") != "true"
        driver.spin_until(
            lambda: driver.status.get("joint_sim", {}).get("samples") == str(n),
            "waiting for joint_sim's diagnostics",
            SLACK_S,
        )
        sim_values = dict(driver.status["joint_sim"])
        driver.processes.remove(ctl)
        driver.spin_until(
            lambda: ctl.poll() is not None,
            "waiting for the controller's loop",
            duration + SLACK_S,
        )
        driver.spin_until(
            lambda: _controller_values(driver).get("finished") == "true",
            "waiting for the controller's final diagnostics",
            SLACK_S,
        )
        ctl_values = dict(_controller_values(driver))
    finally:
        if driver is not None:
            driver.close()
        stopped = stop_processes(children)
    if stopped["controller"][0] != 0:
        raise RuntimeError(ctl.describe_exit(stopped["controller"][0]))
    ticks = np.load(ctl_ticks)
    # perf_counter is CLOCK_MONOTONIC in every process: the driver's times bound the trial.
    during = ticks[(ticks >= started_at) & (ticks <= done_at)]
    controller = tick_statistics(np.diff(during))
    node_keys = ("tick_period_p50_ms", "tick_period_p99_ms", "tick_period_max_ms", "overruns")
    return {
        "trial_s": trial_s,
        "trial_samples": n,
        "trial_within_loop": covered,
        "timeline_s": timeline,
        "controller": {
            **controller,
            "node_reported": {k: ctl_values.get(k) for k in node_keys},
            "samples_skipped": int(ctl_values.get("samples_skipped", -1)),
            "ticks_without_sample": int(ctl_values.get("ticks_without_sample", -1)),
            "answered": int(ctl_values.get("answered", -1)),
        },
        "joint_sim": {
            k: sim_values.get(k)
            for k in ("samples", "commands", "late_commands", "missing_commands", "overruns")
        }
        | {"max_lateness_ms": 1e3 * float(sim_values.get("max_lateness_s", "nan"))},
        "lost_samples": int(ctl_values.get("samples_skipped", -1)),
        "missing_commands": int(sim_values.get("missing_commands", -1)),
    }


def main(argv: Sequence[str] | None = None) -> int:
    """CLI: the benchmark, or one of its child processes (``--role``)."""
    args_in = list(sys.argv[1:] if argv is None else argv)
    own = args_in[: args_in.index("--ros-args")] if "--ros-args" in args_in else args_in
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--out", type=Path, default=Path("bench/realtime.json"))
    parser.add_argument("--role", choices=("bench", "controller", "timer"), default="bench")
    parser.add_argument("--periods-out", type=Path, help="timer role: its periods")
    parser.add_argument("--ticks-out", type=Path, help="controller role: its tick times")
    parser.add_argument("--duration", type=float, default=DURATION_S)
    parser.add_argument("--keep-dir", type=Path, default=None, help="keep logs under this")
    args = parser.parse_args(own)
    if args.role == "controller":
        return controller_role(args.ticks_out, args_in[len(own) :])
    if args.role == "timer":
        return timer_role(args.duration, args.periods_out)
    results = run_alone(run, args.quick, args.out, args.keep_dir)
    rows = [(f"controller, trigger {t}", r["controller"]) for t, r in results["triggers"].items()]
    for name, st in [*rows, ("bare rclpy timer", results["bare_timer"])]:
        print(
            f"{name:26s} p50 {st['period_p50_ms']:.3f} p99 {st['period_p99_ms']:.3f} p99.9 "
            f"{st['period_p99_9_ms']:.3f} max {st['period_max_ms']:.2f} ms, "
            f"{st['periods_over_2ms']} periods > 2 ms"
        )
    for t, r in results["triggers"].items():
        print(
            f"trigger {t}: lost samples {r['lost_samples']:g}, missing commands "
            f"{r['missing_commands']:g}, late commands {r['late_commands']:g} of "
            f"{results['trial_samples']}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
