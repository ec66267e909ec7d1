"""Benchmark: the hardened 1 kHz loop, each hardening measure alone and all together.

joint_sim and the controller both run in realtime mode (the one loop of
``hilc_ros.framework.realtime``): the simulator runs one trial of the paper's trajectory
lengthened to the benchmark's duration (60 s, 10 s with ``--quick``), the controller
answers its samples. Each *variant* sets the ``realtime.*`` parameters of both nodes:

* ``none``: ordinary scheduling, memory not locked, garbage collection on;
* ``fifo``: SCHED_FIFO :data:`PRIORITY` for both processes (their DDS threads included);
* ``gc_off``: no garbage collection during the trial;
* ``lock_memory``: ``mlockall``;
* ``all``: the three together (the configuration docs/REALTIME.md recommends).

Reported per variant (medians over the repeats, each repeat kept):

* at the plant: samples whose command was late or missing, as % of the trial's samples
  (the goal: at most 0.1 %), and its loop overruns;
* the controller's tick period within the trial (time between two answered samples):
  p50, p99, p99.9 (the goal: at most 1.5 ms), max, periods over 2 ms; samples it skipped;
* CPU: the controller's per tick and the plant's per sample (each process's whole CPU
  time, its DDS threads included, from /proc over the trial, divided by the ticks), and
  the two processes' together as % of one core.

Baselines in the same run, interleaved with the variants: a bare rclpy node with
``create_timer(0.001)`` spun by the SingleThreadedExecutor (its callback periods), and the
**machine floor**: a bare SCHED_FIFO ``clock_nanosleep`` 1 kHz loop with no ROS at all
(the share of its ticks more than 0.5 ms late). On a shared VM the floor, not the
design, decides whether the goals can be met (docs/REALTIME.md).

Run alone: ``.venv/bin/python bench/bench_realtime.py [--quick] [--out FILE]``.
"""

from __future__ import annotations

import os
import signal
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from bench_ros import (
    Driver,
    node,
    ros_env,
    script,
    set_params,
    work_dir,
    write_params,
)
from bench_simulator import config_data, scenario
from hilc_experiment.bench import bench_parser, run_alone
from hilc_experiment.orchestrate import NodeProcess, stop_processes
from hilc_ros.protocol.network import configure_ros_network
from numpy.typing import NDArray

#: Trial duration of a full and of a quick run [s].
DURATION_S = 60.0
QUICK_DURATION_S = 10.0
#: The controller's loop runs this much longer than the trial on either side [s].
MARGIN_S = 5.0
#: A tick period above this is counted as late [s].
LATE_PERIOD_S = 0.002
#: A machine-floor tick later than this is counted late [s] (the round trip's slack).
FLOOR_LATE_S = 0.0005
#: Longest wait for a process to come up or to finish beyond its duration [s].
SLACK_S = 60.0
PERIOD_S = 0.001
#: SCHED_FIFO priority of the fifo and all variants, and of the machine floor.
PRIORITY = 50
#: Variants: name -> the realtime.* parameters of both nodes.
VARIANTS: dict[str, dict[str, Any]] = {
    "none": {"priority": 0, "lock_memory": False, "gc_off": False},
    "fifo": {"priority": PRIORITY, "lock_memory": False, "gc_off": False},
    "gc_off": {"priority": 0, "lock_memory": False, "gc_off": True},
    "lock_memory": {"priority": 0, "lock_memory": True, "gc_off": False},
    "all": {"priority": PRIORITY, "lock_memory": True, "gc_off": True},
}
#: Variants of the goals (repeated); the single measures run once per full run.
GOAL_VARIANTS = ("none", "all")
REPEATS = 2


def tick_statistics(periods: NDArray[np.float64]) -> dict[str, Any]:
    """p50, p99, p99.9 and max tick period [ms], mean rate, and periods over 2 ms."""
    if periods.size == 0:
        return {"periods": 0}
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


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process, all its threads [s] (/proc/<pid>/stat)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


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
            stamps[i] = time.monotonic()
            count[0] = i + 1

    bare.create_timer(PERIOD_S, tick)
    executor = SingleThreadedExecutor()
    executor.add_node(bare)
    try:
        end = time.monotonic() + duration
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        return 130
    finally:
        executor.shutdown(timeout_sec=1.0)
        bare.destroy_node()
        rclpy.try_shutdown()
    np.save(periods_out, np.diff(stamps[: count[0]]))
    return 0


def floor_role(duration: float, out: Path) -> int:
    """The machine floor: a SCHED_FIFO clock_nanosleep 1 kHz loop, no ROS; its tick
    times and lateness [ns] to ``out`` (``.npz``)."""
    from hilc_ros.framework.realtime import AbsoluteSleeper, TickRecorder, configure_realtime

    report = configure_realtime(PRIORITY, None, True, scope="process", warn=print)
    n = round(duration / PERIOD_S)
    period = round(PERIOD_S * 1e9)
    ticks = TickRecorder(n, period)
    sleeper = AbsoluteSleeper()
    t0 = time.monotonic_ns() + period
    for k in range(n):
        deadline = t0 + k * period
        sleeper.sleep_until(deadline)
        ticks.record(time.monotonic_ns(), deadline)
    np.savez(out, t=ticks.times_ns(), late=ticks.lateness_ns(), fifo=report.priority is not None)
    return 0


# ---------------------------------------------------------------------------- the run
def run(
    quick: bool = False, say: Callable[[str], None] = print, workdir: Path | None = None
) -> dict[str, Any]:
    """Every variant beside the simulator, the bare timer and the machine floor.

    A full run repeats :data:`GOAL_VARIANTS`, the bare timer and the floor
    :data:`REPEATS` times, interleaved (a change of the machine's load affects them
    alike), and runs each single measure once; a quick run runs the goal variants, the
    timer and the floor once, for 10 s.

    Parameters
    ----------
    quick
        10 s, one repeat, the goal variants only.
    say
        Progress messages.
    workdir
        Where parameter files, logs and tick arrays go (kept); temporary if None.

    Returns
    -------
    dict
        ``duration_s``, ``repeats``, ``trial_samples``, ``fifo_permitted``; ``variants``:
        per variant its ``realtime`` parameters, medians of ``bad_percent`` (late + missing
        commands at the plant, % of samples), ``late_commands``, ``missing_commands``,
        ``plant_overruns``, ``samples_unanswered``, the controller's tick statistics
        (:func:`tick_statistics`), ``controller_cpu_us_per_tick``,
        ``plant_cpu_us_per_sample``, ``graph_cpu_percent`` (% of one core), and ``runs``
        (each repeat); ``bare_timer``, ``machine_floor``: their statistics and ``runs``.
    """
    duration = QUICK_DURATION_S if quick else DURATION_S
    repeats = 1 if quick else REPEATS
    plan: list[tuple[str, int]] = []
    for i in range(repeats):
        plan += [(v, i) for v in GOAL_VARIANTS] + [("bare_timer", i), ("machine_floor", i)]
    if not quick:
        plan += [(v, 0) for v in VARIANTS if v not in GOAL_VARIANTS]
    runs: dict[str, list[dict[str, Any]]] = {}
    with work_dir(workdir, "realtime") as work:
        for step, (what, i) in enumerate(plan, start=1):
            say(f"    {step}/{len(plan)}: {what} (repeat {i + 1}), {duration:g} s")
            where = work / f"{what}_{i}"
            if what == "bare_timer":
                record = _bare_timer_run(duration, where)
            elif what == "machine_floor":
                record = _floor_run(duration, where)
            else:
                record = _variant_run(what, duration, where, say)
            runs.setdefault(what, []).append(record)
    variants = {v: _median_record(r) for v, r in runs.items() if v in VARIANTS}
    for v in variants:
        variants[v]["realtime"] = VARIANTS[v]
    first = runs[GOAL_VARIANTS[0]][0]
    return {
        "duration_s": duration,
        "repeats": repeats,
        "trial_samples": first["trial_samples"],
        "fifo_permitted": all(r["fifo_applied"] for r in runs.get("all", [])),
        "variants": variants,
        "bare_timer": {
            "executor": "SingleThreadedExecutor",
            **_median_of(runs["bare_timer"]),
            "runs": runs["bare_timer"],
        },
        "machine_floor": {**_median_of(runs["machine_floor"]), "runs": runs["machine_floor"]},
    }


def _median(values: Sequence[float]) -> float | int:
    """The median; an int for counts (an integral median of integers)."""
    m = float(np.median(values))
    return int(m) if all(isinstance(v, int) for v in values) and m.is_integer() else m


def _median_of(records: Sequence[Mapping[str, Any]]) -> dict[str, float | int]:
    """The median of each numeric field over records with the same fields."""
    keys = [
        k for k, v in records[0].items() if isinstance(v, int | float) and not isinstance(v, bool)
    ]
    return {k: _median([r[k] for r in records if k in r]) for k in keys}


def _median_record(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """A variant's figures: medians over its repeats, and the repeats."""
    return {**_median_of(runs), "runs": runs}


def _run_role(role: str, duration: float, work: Path, out_flag: str, out: Path) -> None:
    """This script as a child process in ``role`` for ``duration``; it writes ``out``."""
    logs = work / "logs"
    child = script(
        role,
        Path(__file__),
        ["--role", role, "--duration", str(duration), out_flag, str(out)],
        logs,
        ros_env(logs),
    )
    try:
        child.start()
        code = child.wait(duration + SLACK_S)
    finally:
        stop_processes([child])
    if code != 0:
        raise RuntimeError(child.describe_exit(-1 if code is None else code))


def _bare_timer_run(duration: float, work: Path) -> dict[str, Any]:
    """A bare rclpy 1 kHz timer process for ``duration``; its tick statistics."""
    periods = work / "timer_periods.npy"
    _run_role("timer", duration, work, "--periods-out", periods)
    return tick_statistics(np.load(periods))


def _floor_run(duration: float, work: Path) -> dict[str, Any]:
    """The machine floor for ``duration``: late ticks, tick period statistics."""
    out = work / "floor.npz"
    _run_role("floor", duration, work, "--floor-out", out)
    with np.load(out) as data:
        t, late, fifo = data["t"], data["late"], bool(data["fifo"])
    return {
        **tick_statistics(np.diff(t) * 1e-9),
        "late_percent": float(100.0 * np.mean(late > FLOOR_LATE_S * 1e9)),
        "late_max_ms": float(late.max() * 1e-6),
        "fifo_applied": fifo,
    }


def _variant_run(
    variant: str, duration: float, work: Path, say: Callable[[str], None]
) -> dict[str, Any]:
    """One real-time trial of ``duration`` with the hardening of ``variant``."""
    hardening = VARIANTS[variant]
    data = config_data()
    data["/**"]["ros__parameters"]["trajectory"]["duration"] = duration
    set_params(data, "joint_sim", mode="realtime", realtime=dict(hardening))
    loop_s = duration + 2 * MARGIN_S + SLACK_S
    set_params(
        data, "controller", mode="realtime", realtime_duration=loop_s, realtime=dict(hardening)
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
    try:
        sim.start()
        driver = Driver(f"bench_realtime_{os.getpid()}", [sim])
        driver.wait_for_services()
        driver.publish_arrays(sc.feedforward)
        ctl.start()
        driver.processes.append(ctl)
        driver.wait_controller_holds(sc.feedforward.trial_id)
        driver.call("reset")
        assert sim.pid is not None
        assert ctl.pid is not None
        cpu0 = {"plant": cpu_seconds(sim.pid), "controller": cpu_seconds(ctl.pid)}
        driver.call("start")
        started_at = time.monotonic()
        driver.spin_until(lambda: bool(driver.done), "waiting for the trial", duration + SLACK_S)
        cpu1 = {"plant": cpu_seconds(sim.pid), "controller": cpu_seconds(ctl.pid)}
        done_at = driver.done[-1][0]
        driver.spin_until(
            lambda: driver.status.get("joint_sim", {}).get("samples") == str(n),
            "waiting for joint_sim's diagnostics",
            SLACK_S,
        )
        sim_values = dict(driver.status["joint_sim"])
        driver.processes.remove(ctl)
        ctl.send(signal.SIGINT)  # the loop ends, the node saves its tick times
        driver.spin_until(lambda: ctl.poll() is not None, "waiting for the controller", SLACK_S)
    finally:
        if driver is not None:
            driver.close()
        stopped = stop_processes(children)
    if stopped["controller"][0] != 0:
        raise RuntimeError(ctl.describe_exit(stopped["controller"][0]))
    ticks = np.load(ctl_ticks)
    during = ticks[(ticks >= started_at) & (ticks <= done_at)]
    wall = done_at - started_at
    late, missing = int(sim_values["late_commands"]), int(sim_values["missing_commands"])
    log = (logs / "joint_sim.log").read_text(errors="replace")
    say(f"      {100.0 * (late + missing) / n:.2f} % late or missing, {during.size} ticks")
    return {
        "trial_samples": n,
        "fifo_applied": f"SCHED_FIFO {PRIORITY}" in log,
        "bad_percent": 100.0 * (late + missing) / n,
        "late_commands": late,
        "missing_commands": missing,
        "plant_overruns": int(sim_values["overruns"]),
        "samples_unanswered": n - during.size,
        **tick_statistics(np.diff(during)),
        "controller_cpu_us_per_tick": 1e6
        * (cpu1["controller"] - cpu0["controller"])
        / max(during.size, 1),
        "plant_cpu_us_per_sample": 1e6 * (cpu1["plant"] - cpu0["plant"]) / n,
        "graph_cpu_percent": 100.0 * sum(cpu1[k] - cpu0[k] for k in cpu0) / wall,
    }


def main(argv: Sequence[str] | None = None) -> int:
    """CLI: the benchmark, or one of its child processes (``--role``)."""
    args_in = list(sys.argv[1:] if argv is None else argv)
    own = args_in[: args_in.index("--ros-args")] if "--ros-args" in args_in else args_in
    parser = bench_parser(__doc__, Path("bench/realtime.json"))
    parser.add_argument(
        "--role", choices=("bench", "controller", "timer", "floor"), default="bench"
    )
    parser.add_argument("--periods-out", type=Path, help="timer role: its periods")
    parser.add_argument("--ticks-out", type=Path, help="controller role: its tick times")
    parser.add_argument("--floor-out", type=Path, help="floor role: its ticks")
    parser.add_argument("--duration", type=float, default=DURATION_S)
    args = parser.parse_args(own)
    if args.role == "controller":
        return controller_role(args.ticks_out, args_in[len(own) :])
    if args.role == "timer":
        return timer_role(args.duration, args.periods_out)
    if args.role == "floor":
        return floor_role(args.duration, args.floor_out)
    results = run_alone(run, args.quick, args.out, args.keep_dir)
    print(table(results))
    return 0


def table(results: Mapping[str, Any]) -> str:
    """The variants beside the baselines, one line each."""
    lines = [
        f"{'variant':14s} {'bad %':>7s} {'p50':>6s} {'p99':>6s} {'p99.9':>6s} {'max':>7s} "
        f"{'>2ms':>5s} {'ctl us/tick':>11s} {'plant us':>8s} {'graph %':>7s}"
    ]
    for name, v in results["variants"].items():
        lines.append(
            f"{name:14s} {v['bad_percent']:7.3f} {v['period_p50_ms']:6.3f} "
            f"{v['period_p99_ms']:6.3f} {v['period_p99_9_ms']:6.3f} {v['period_max_ms']:7.2f} "
            f"{v['periods_over_2ms']:5.0f} {v['controller_cpu_us_per_tick']:11.0f} "
            f"{v['plant_cpu_us_per_sample']:8.0f} {v['graph_cpu_percent']:7.1f}"
        )
    for name in ("bare_timer", "machine_floor"):
        b = results[name]
        extra = f", {b['late_percent']:.3f} % of ticks > 0.5 ms late" if "late_percent" in b else ""
        lines.append(
            f"{name:14s} {'':>7s} {b['period_p50_ms']:6.3f} {b['period_p99_ms']:6.3f} "
            f"{b['period_p99_9_ms']:6.3f} {b['period_max_ms']:7.2f} {b['periods_over_2ms']:5.0f}"
            + extra
        )
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
