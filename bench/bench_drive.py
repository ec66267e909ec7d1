"""Benchmark: hilc on the emulated ros2_control robot, against lockstep in the same run.

Issue 21's goals, measured with real processes (``run_trials --mode drive``: the
controller, recorder and learner, and ``joint_sim``'s ``emulated_robot``):

1. ``learning``: RefILC(L)+TrqILC(L), accurate model, 10 iterations (``--quick``: 3), in
   lockstep and on the emulated robot in real time, one after the other. Both plants are
   joint_sim's without its fictitious motor torque in trial time (a drive knows no trials:
   docs/ROBOT.md), so that they compare. Every trial's bag accepted; the drive's final load
   RMS over lockstep's (goal at most 1.5); trial 0's RMS over lockstep trial 0's (goal
   within 5 %); each trial's homing time and the RMS deviation from the start state over the
   hold, in encoder counts (goal at most 1 of each).
2. ``imperfections``: the same on a robot with +-0.2 ms of stamp jitter and 0.1 % of its
   samples dropped; the drive's counts (samples lost, duplicated, commands late and missing)
   reported; the same goal against the same lockstep run.
3. ``safety``, short trials, three graphs: ``watchdog``: the emulated robot stopped
   (SIGSTOP, 0.3 s) during each learning trial, the watchdog at 2.5 ms: the time from the
   stamp of the last drive sample to the controller's publication of the zero torque
   (rmw's source timestamp; both on this host's clock; goal: median at most 3 ms);
   ``stop``: trial 1 stopped (``controller/stop``): the samples between the stop's
   publication and the abort (goal at most 2), and nothing of it in the learner (trial 2
   runs with trial 1's arrays, bit for bit); ``bound``: a motor-error bound at half of the
   initial trial's peak: the sample at which the abort took effect against the first
   sample beyond the bound (goal: the same sample or the next).
4. ``delay``: offline, the effect of the command path's delay: the loop's gain margin and
   closed-loop pole radius for 0, 1, 2 samples; TrqILC(L) on the accurate linear plant with
   the feedforward advanced past the delay and without.

Run alone: ``.venv/bin/python bench/bench_drive.py [--quick] [--out FILE]``.
"""

from __future__ import annotations

import math
import os
import re
import signal
import statistics
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import control as ct
import numpy as np
from bench_ros import work_dir
from hilc_core.config import ParameterFile
from hilc_core.controller import FeedbackController, delayed, make_controller
from hilc_core.ilc import Feedforward, ILCParams, feedforward, initial_state, make_learner, update
from hilc_core.models import joint_models
from hilc_core.params import CommonParams
from hilc_core.runner import LinearPlant, run_trial
from hilc_experiment.bench import bench_parser, run_alone
from hilc_experiment.orchestrate import run_trials
from hilc_ros.bag import read_trial, window_events
from hilc_ros.protocol import cdr, window

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config" / "hilc.yaml"
SETTING = "refilc_l+trqilc_l"
MOTOR_COUNT = 2 * math.pi / 20000
LOAD_COUNT = 2 * math.pi / 144000
#: Issue 21's goals.
GOAL_DRIVE_OVER_LOCKSTEP = 1.5
GOAL_TRIAL0 = 0.05
GOAL_WATCHDOG_MS = 3.0
GOAL_STOP_SAMPLES = 2


def _config(directory: Path, **sections: Any) -> Path:
    """config/hilc.yaml without the fictitious motor torque, ``sections`` merged in."""
    changes: dict[str, Any] = {"joint_sim": {"motor_disturbance": {"enabled": False}}}
    for name, values in sections.items():
        changes[name.replace("__", "/")] = values
    directory.mkdir(parents=True, exist_ok=True)
    return ParameterFile.read(CONFIG).updated(changes).write(directory / "hilc.yaml")


def _rms(values: Any) -> float:
    return float(values[0])


def _learning(run: Any, lockstep: Any) -> dict[str, Any]:
    """The drive run's figures against the lockstep run's."""
    m, lm = run.metrics, lockstep.metrics
    homing = []
    for bag, trial in zip(run.bags, run.trials, strict=True):
        start = window_events(bag)[0]
        homing.append(
            {
                "homing_s": trial.homing_s,
                "motor_rms_counts": start.value("motor_rms") / MOTOR_COUNT,
                "load_rms_counts": start.value("load_rms") / LOAD_COUNT,
            }
        )
    counts: dict[str, int] = {}
    for x in m:
        for key, value in x.counts.items():
            counts[key] = counts.get(key, 0) + value
    final, final_lockstep = _rms(m[-1].load_rms), _rms(lm[-1].load_rms)
    return {
        "trials": len(m),
        "accepted": sum(1 for x in m if x.finite and not x.aborted),
        "load_rms": [_rms(x.load_rms) for x in m],
        "lockstep_load_rms": [_rms(x.load_rms) for x in lm],
        "final_over_lockstep": final / final_lockstep,
        "trial0_over_lockstep": _rms(m[0].load_rms) / _rms(lm[0].load_rms),
        "homing": homing,
        "worst_start_counts": {
            "motor": max(h["motor_rms_counts"] for h in homing),
            "load": max(h["load_rms_counts"] for h in homing),
        },
        "counts": counts,
        "wall_s": run.wall_time_s,
        "goals": {
            "every_bag_accepted": all(x.finite and not x.aborted for x in m),
            "final_within_1_5x_lockstep": final <= GOAL_DRIVE_OVER_LOCKSTEP * final_lockstep,
            "trial0_within_5_percent": abs(_rms(m[0].load_rms) / _rms(lm[0].load_rms) - 1)
            <= GOAL_TRIAL0,
            "start_within_a_count": all(
                h["motor_rms_counts"] <= 1.0 and h["load_rms_counts"] <= 1.0 for h in homing
            ),
        },
    }


class _Probe:
    """A test node beside the graph: the drive's samples and the commands, timestamped."""

    def __init__(self) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rclpy.signals import SignalHandlerOptions
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray

        self.context = Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(f"bench_drive_probe_{os.getpid()}", context=self.context)
        qos = QoSProfile(depth=20000, reliability=ReliabilityPolicy.RELIABLE)
        self.samples: list[tuple[int, int]] = []  # (receive ns monotonic, stamp ns)
        #: (receive ns monotonic, label, values, when the controller published it [ns,
        #: system clock: the drive's stamps' clock on this host])
        self.commands: list[tuple[int, str, list[float], int]] = []
        self.node.create_subscription(JointState, "/joint_states", self._on_sample, qos, raw=True)
        self.node.create_subscription(
            Float64MultiArray, "/effort_controller/commands", self._on_command, qos, raw=True
        )
        self._rclpy = rclpy
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _on_sample(self, raw: bytes) -> None:
        self.samples.append((time.monotonic_ns(), cdr.joint_state_stamp_ns(raw)))

    def _on_command(self, raw: bytes, info: Any) -> None:
        label, values = cdr.parse_float64_multiarray(raw)
        self.commands.append((time.monotonic_ns(), label, values, int(info["source_timestamp"])))

    def _spin(self) -> None:
        from rclpy.executors import SingleThreadedExecutor

        executor = SingleThreadedExecutor(context=self.context)
        executor.add_node(self.node)
        while not self._stop.is_set():
            executor.spin_once(timeout_sec=0.01)
        executor.remove_node(self.node)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5.0)
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.context)


SHORT = {"trajectory": {"duration": 1.5, "move_starts": [0.2], "move_distances": [0.3]}}
#: A fault (SIGSTOP, stop) comes this long after its trial's start event [s].
SILENCE_AFTER_S = 0.4
SHORT_LEARNER = {"learner": {"ilc": {"start_ramp": 0.1, "extension": 300}}}


def _when_started(orch: Any, trial: int, act: Callable[[], None]) -> None:
    """``act()`` :data:`SILENCE_AFTER_S` after trial ``trial``'s start event (in a thread)."""

    def watch() -> None:
        deadline = time.monotonic() + 120.0
        while time.monotonic() < deadline:
            if any(e.trial_id == trial and e.event == window.START for e in orch.windows):
                time.sleep(SILENCE_AFTER_S)
                act()
                return
            time.sleep(0.005)

    threading.Thread(target=watch, daemon=True).start()


def _watchdog(tmp: Path, say: Callable[[str], None], silences: int) -> dict[str, Any]:
    """The emulated robot stopped (SIGSTOP, 0.3 s) in trials 1.. with a 2.5 ms watchdog:
    the time from the stamp of the last drive sample a probe saw to the publication of the
    controller's zero torque (its source timestamp)."""
    config = _config(
        tmp, **{"__**": {**SHORT, "drive": {"watchdog_timeout": 0.0025}}}, **SHORT_LEARNER
    )
    probe = _Probe()
    stops: dict[int, int] = {}  # trial -> the SIGSTOP's time [ns, system clock]

    def after_trial(i: int, orch: Any) -> None:
        if i >= silences:
            return
        pid = orch.robot.pid

        def silence() -> None:
            stops[i + 1] = time.time_ns()
            os.kill(pid, signal.SIGSTOP)
            time.sleep(0.3)
            os.kill(pid, signal.SIGCONT)

        _when_started(orch, i + 1, silence)

    try:
        summary = run_trials(
            config, SETTING, silences, tmp / "run", mode="drive", after_trial=after_trial,
            timeout_s=120.0, progress=lambda r: say(f"    {r}"),
        )  # fmt: skip
    finally:
        probe.close()
    # From the last drive sample's stamp to the publication of the zero (its source
    # timestamp), both on this host's system clock as the stop's time: the probe's own
    # delays (it shares this process with the orchestrator, at normal priority) do not
    # enter. The drive publishes nothing stamped between the SIGSTOP and the SIGCONT.
    m = summary.metrics
    # The same 2.5 ms watchdog trips on this non-real-time host when the emulated robot
    # itself runs late (it skips cycles): such a trial ends before the silence, which
    # then finds the controller holding; not a latency of the watchdog's trip.
    dt = _common(summary).dt
    ours = {
        t
        for t in stops
        if (hit := re.match(r"watchdog at sample (\d+)", m[t].aborted))
        and int(hit.group(1)) * dt >= SILENCE_AFTER_S - 0.05
    }
    latencies = []
    stamps = sorted(st for _t, st in probe.samples)
    for _trial, stop_ns in sorted((t, stops[t]) for t in ours):
        before = [st for st in stamps if st <= stop_ns + 20_000_000]
        zero = min(
            (
                published
                for _t, label, values, published in probe.commands
                if published > stop_ns
                and label.startswith("joint")
                and all(v == 0.0 for v in values)
            ),
            default=None,
        )
        if before and zero is not None:
            latencies.append((zero - before[-1]) * 1e-6)
    return {
        "latencies_ms": latencies,
        "median_ms": statistics.median(latencies) if latencies else None,
        "max_ms": max(latencies) if latencies else None,
        "aborted": [x.aborted for x in m],
        "trips_not_ours": sum(
            1 for t, x in enumerate(m) if x.aborted.startswith("watchdog") and t not in ours
        ),
    }


def _stop(tmp: Path, say: Callable[[str], None]) -> dict[str, Any]:
    """Trial 1 stopped (controller/stop): the samples from the stop's publication to the
    abort; nothing of it learned (trial 2 runs with trial 1's arrays, bit for bit)."""
    config = _config(tmp, **{"__**": SHORT}, **SHORT_LEARNER)
    probe = _Probe()
    marks: dict[str, int] = {}

    def after_trial(i: int, orch: Any) -> None:
        if i == 0:

            def stop() -> None:
                marks["stop_ns"] = time.monotonic_ns()
                orch.stop_trial()

            _when_started(orch, 1, stop)

    try:
        summary = run_trials(
            config, SETTING, 2, tmp / "run", mode="drive", after_trial=after_trial,
            timeout_s=120.0, progress=lambda r: say(f"    {r}"),
        )  # fmt: skip
    finally:
        probe.close()
    events = window_events(summary.bags[1])
    abort = next((e for e in events if e.event == window.ABORT), None)
    seen = [st for t, st in probe.samples if t <= marks.get("stop_ns", 0)]
    samples = None
    if abort is not None and abort.reason == "stop" and seen and events[0].stamp_ns is not None:
        assert abort.samples is not None
        samples = abort.samples - round((max(seen) - events[0].stamp_ns) / 1e6)
    n = _common(summary).n_samples
    arrays = [read_trial(b, 1, n, 0.001, allow_missing=True).feedforward for b in summary.bags]
    return {
        "aborted": [x.aborted for x in summary.metrics],
        "samples": samples,
        "nothing_learned": bool(
            np.array_equal(arrays[2].torque, arrays[1].torque)
            and np.array_equal(arrays[2].motor_reference, arrays[1].motor_reference)
        ),
    }


def _bound(tmp: Path, say: Callable[[str], None]) -> dict[str, Any]:
    """A motor-error bound at half of the initial trial's peak: where the abort took
    effect against the first sample beyond it."""
    config = _config(tmp / "free", **{"__**": SHORT}, **SHORT_LEARNER)
    free = run_trials(config, SETTING, 0, tmp / "free_run", mode="drive", timeout_s=120.0)
    n = _common(free).n_samples
    rec = read_trial(free.bags[0], 1, n, 0.001)
    peak = float(np.max(np.abs(rec.feedforward.motor_reference[0] - rec.data.motor[0])))
    config = _config(
        tmp / "bound",
        **{"__**": SHORT},
        **SHORT_LEARNER,
        controller={"safety": {"max_motor_error": peak / 2}},
    )
    bound = run_trials(config, SETTING, 0, tmp / "bound_run", mode="drive", timeout_s=120.0)
    event = next(e for e in window_events(bound.bags[0]) if e.event == window.ABORT)
    rec = read_trial(bound.bags[0], 1, n, 0.001, allow_missing=True)
    error = np.abs(rec.feedforward.motor_reference[0] - rec.data.motor[0])
    beyond = np.flatnonzero(error > peak / 2)
    out: dict[str, Any] = {
        "bound_rad": peak / 2,
        "abort_sample": event.samples,
        "first_beyond": int(beyond[0]) if beyond.size else None,
        "reason": event.reason,
    }
    if beyond.size and event.samples is not None:
        out["samples_late"] = event.samples - int(beyond[0])
    return out


def _safety(tmp: Path, say: Callable[[str], None], quick: bool) -> dict[str, Any]:
    out = {
        "watchdog": _watchdog(tmp / "watchdog", say, 2 if quick else 4),
        "stop": _stop(tmp / "stop", say),
        "bound": _bound(tmp / "bound", say),
    }
    median = out["watchdog"]["median_ms"]
    out["watchdog_ms"] = median
    out["stop_samples"] = out["stop"]["samples"]
    out["goals"] = {
        "watchdog_within_3_ms": median is not None and median <= GOAL_WATCHDOG_MS,
        "stop_within_2_samples": out["stop_samples"] is not None
        and out["stop_samples"] <= GOAL_STOP_SAMPLES,
        "bound_on_the_next_sample": out["bound"].get("samples_late") in (0, 1),
        "nothing_of_an_aborted_trial_learned": out["stop"]["nothing_learned"],
    }
    return out


def _common(summary: Any) -> CommonParams:
    from hilc_experiment.config import HilcConfig

    return HilcConfig.load(summary.params_file).common


def _delay() -> dict[str, Any]:
    """The command path's delay offline: margins, and the advance of the feedforward."""
    c = CommonParams()
    pmu = joint_models(c.model, c.dt).pmu.tf()
    cz = make_controller(c.feedback, c.dt, 1).transfer_function(0)
    margins = {}
    for d in (0, 1, 2):
        loop = delayed(cz, d) * pmu
        gm, _pm, _wcg, _wcp = ct.margin(loop)
        radius = float(max(abs(np.asarray(ct.poles(ct.feedback(loop, 1))))))
        margins[str(d)] = {"gain_margin_db": float(20 * np.log10(gm)), "pole_radius": radius}
    t = np.arange(c.n_samples) * c.dt
    d_fm = np.where(t >= 3.0, 0.2 * np.sin(2 * np.pi * (t - 3.0)), 0.0)[None, :]
    runs = {}
    drive = CommonParams(interface="drive")
    for name, common, late in (("advanced", drive, False), ("not_advanced", c, True)):
        plant = LinearPlant(c.model, c.dt, motor_disturbance=d_fm)
        learner = make_learner(common, ILCParams(setting="trqilc_l", monitor="off"))
        controller = FeedbackController.from_params(c.feedback, c.dt)
        state = initial_state(learner)
        ff = feedforward(learner, state)
        rms = []
        for _ in range(4):
            ran = ff
            if late:
                shifted = np.concatenate([ff.torque[:, :1], ff.torque[:, :-1]], axis=1)
                ran = Feedforward(ff.trial_id, ff.motor_reference, shifted)
            record = run_trial(plant, controller, ran, command_delay=1)
            ff, state, diag = update(record.data, state, learner)
            rms.append(float(diag.load_rms[0]))
        runs[name] = rms
    return {"loop": margins, "trqilc_l_load_rms": runs}


def run(
    quick: bool = False, say: Callable[[str], None] = print, workdir: Path | None = None
) -> dict[str, Any]:
    """Every figure of the module docstring."""
    iterations = 3 if quick else 10
    out: dict[str, Any] = {"iterations": iterations}
    with work_dir(workdir, "drive") as tmp:
        base = _config(tmp / "plain")
        say(f"  lockstep, {iterations} iterations")
        lockstep = run_trials(base, SETTING, iterations, tmp / "lockstep", mode="lockstep")
        say(f"  drive, {iterations} iterations (the emulated robot, real time)")
        drive = run_trials(
            base, SETTING, iterations, tmp / "drive_run", mode="drive", timeout_s=180.0,
            progress=lambda r: say(f"    {r}"),
        )  # fmt: skip
        out["learning"] = _learning(drive, lockstep)
        noisy = _config(
            tmp / "noisy",
            emulated_robot={"stamp_jitter": 2e-4, "drop_rate": 0.001, "seed": 7},
        )
        say("  drive with +-0.2 ms stamp jitter and 0.1 % dropped samples")
        imperfect = run_trials(
            noisy, SETTING, iterations, tmp / "noisy_run", mode="drive", timeout_s=180.0,
            progress=lambda r: say(f"    {r}"),
        )  # fmt: skip
        out["imperfections"] = _learning(imperfect, lockstep)
        say("  safety: watchdog, stop, error bound")
        out["safety"] = _safety(tmp / "safety", say, quick)
    out["delay"] = _delay()
    return out


def main() -> None:
    args = bench_parser(__doc__ or "", ROOT / "bench" / "drive.json").parse_args()
    results = run_alone(run, args.quick, args.out, args.keep_dir)
    for section in ("learning", "imperfections", "safety"):
        print(section, results[section].get("goals"))


if __name__ == "__main__":
    main()
