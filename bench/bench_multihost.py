"""Benchmark: the lockstep rate of the graph across two hosts against one host (issue 16).

Hosts are network namespaces on a bridge in a namespace of its own (``test/support/netns``,
the multi-host test's lab; root only), discovery the deployment guide's (LOCALHOST range
plus ``ROS_STATIC_PEERS``). Three layouts of the whole graph (joint_sim, controller,
recorder, learner and the orchestrator) run lockstep trials of the project's parameter
file (4300 samples), alternating, so that a change of the machine's load affects each
alike:

* ``one_host``: every node and the orchestrator on the workstation host;
* ``two_hosts``: joint_sim and the controller on the robot host, the recorder, the
  learner and the orchestrator on the workstation (``run_trials --attach``): the
  deployment guide's layout; every encoder sample and command crosses to the recorder;
* ``split_loop``: only joint_sim on the robot, the controller on the workstation: every
  lockstep round trip crosses the hosts (a layout the guide advises against; here to
  show what crossing costs).

The lockstep rate of a trial is its samples over the time from the accepted
``joint_sim/start_trial`` to ``joint_sim/trial_done`` as the orchestrator sees them;
trial 0 (first allocations, first matches) is left out. The figure of a layout is the
median over its trials of every repeat, and the ratios are of medians of the same run.

Run alone: ``.venv/bin/python bench/bench_multihost.py [--quick] [--out FILE]`` (as
root). The script is also the orchestrator's process (``--role orchestrate``), which runs
inside the workstation's namespace.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from bench_ros import work_dir
from hilc_experiment.bench import bench_parser, run_alone
from hilc_ros.protocol import configure_ros_network, names

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "test"))  # the lab of the multi-host test

from support import netns  # noqa: E402

SETTING = "refilc_l+trqilc_l"
#: Where each layout's nodes run: host -> nodes (the orchestrator is on "ws").
LAYOUTS: dict[str, dict[str, tuple[str, ...]]] = {
    "one_host": {"robot": (), "ws": names.NODES},
    "two_hosts": {
        "robot": (names.JOINT_SIM, names.CONTROLLER),
        "ws": (names.RECORDER, names.LEARNER),
    },
    "split_loop": {
        "robot": (names.JOINT_SIM,),
        "ws": (names.CONTROLLER, names.RECORDER, names.LEARNER),
    },
}
#: Longest wait for one layout's run [s] and for one step in it.
RUN_TIMEOUT_S = 600.0
STEP_TIMEOUT_S = 120.0
#: The issue's goal: two hosts at least this fraction of the one-host rate.
GOAL_FRACTION = 0.90


# ---------------------------------------------------------------------------- the role
def orchestrate_role(args: argparse.Namespace) -> int:
    """Drive a run's trials (the nodes of ``--start`` started here), timing each."""
    configure_ros_network()
    from hilc_experiment.config import HilcConfig
    from hilc_experiment.orchestrate import Orchestrator, check_attached, effective_config
    from hilc_experiment.orchestrate.hosts import written_token
    from hilc_ros.protocol.qos import topic_profile
    from std_msgs.msg import UInt32

    run_dir = Path(args.run_dir)
    start = tuple(n for n in args.start.split(",") if n)
    attached = tuple(n for n in names.NODES if n not in start)
    token = written_token(run_dir)
    config = effective_config(HilcConfig.load(args.config), SETTING, run_dir)
    for sub in ("bags", "learner", "logs"):
        (run_dir / sub).mkdir(parents=True, exist_ok=True)
    started: list[float] = []
    done: list[float] = []

    class Timed(Orchestrator):
        def call(self, service: str) -> str:
            message = super().call(service)
            if service == names.START_TRIAL:
                started.append(time.monotonic())
            return message

    orchestrator = Timed(
        run_dir,
        STEP_TIMEOUT_S,
        n_samples=config.common.n_samples,
        attached=attached,
        token=token,
    )
    trials = []
    with orchestrator:
        orchestrator.ros.node.create_subscription(
            UInt32,
            names.TRIAL_DONE,
            lambda _msg: done.append(time.monotonic()),
            topic_profile(names.TRIAL_DONE),
        )
        if attached:
            orchestrator.wait_active()
            check_attached(orchestrator, config)
        for i in range(args.iterations + 1):
            t0 = time.monotonic()
            orchestrator.run_trial(i)
            trials.append(
                {
                    "trial_id": i,
                    "lockstep_s": done[-1] - started[-1],
                    "cycle_s": time.monotonic() - t0,
                }
            )
    Path(args.out).write_text(json.dumps({"trials": trials}, indent=2) + "\n")
    return 0


# ---------------------------------------------------------------------------- the runs
def _one_run(
    lab: Any, layout: str, config: Path, iterations: int, work: Path, n: int
) -> dict[str, Any]:
    from hilc_experiment.orchestrate import find_executable, write_params

    run_dir = work / "run"
    params = write_params(config, SETTING, run_dir)
    hosts = LAYOUTS[layout]
    robot = [
        lab.popen(
            "robot",
            [str(find_executable(name)), "--ros-args", "--params-file", str(params)],
            work / "robot_logs" / f"{name}.log",
        )
        for name in hosts["robot"]
    ]
    out = work / "timings.json"
    role = [
        sys.executable, str(Path(__file__).resolve()), "--role", "orchestrate",
        "--run-dir", str(run_dir), "--config", str(config), "--start", ",".join(hosts["ws"]),
        "--iterations", str(iterations), "--out", str(out),
    ]  # fmt: skip
    orchestrator = lab.popen("ws", role, work / "orchestrator.log")
    try:
        code = orchestrator.wait(timeout=RUN_TIMEOUT_S)
    finally:
        for proc in robot:
            proc.send_signal(2)
        for proc in robot:
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=10)
    if code != 0:
        tail = (work / "orchestrator.log").read_text(errors="replace")[-2000:]
        raise RuntimeError(f"{layout}: the orchestrator exited with {code}:\n{tail}")
    trials = json.loads(out.read_text())["trials"]
    for t in trials:
        t["samples_per_s"] = n / t["lockstep_s"]
    return {"trials": trials, "exit_codes": [p.returncode for p in robot]}


def run(
    quick: bool = False, say: Callable[[str], None] = print, workdir: Path | None = None
) -> dict[str, Any]:
    """The three layouts, alternating; rates and their ratios to one host.

    Returns
    -------
    dict
        ``skipped`` (why, where namespaces are not permitted) or: ``samples_per_trial``,
        ``layouts`` (name -> ``runs`` with each trial's ``lockstep_s``, ``cycle_s``,
        ``samples_per_s``, and ``samples_per_s`` / ``cycle_s``: medians over trials >= 1),
        ``two_hosts_fraction`` and ``split_loop_fraction`` (rate / one-host rate), ``goals``.
    """
    reason = netns.not_permitted()
    if reason is not None:
        say(f"  skipped: {reason}")
        return {"skipped": reason}
    from hilc_experiment.config import HilcConfig, default_config_path

    config = default_config_path()
    n = HilcConfig.load(config).common.n_samples
    repeats, iterations = (1, 2) if quick else (3, 3)
    runs: dict[str, list[dict[str, Any]]] = {name: [] for name in LAYOUTS}
    netns.remove_stale()
    with work_dir(workdir, "multihost") as work, netns.Lab(["robot", "ws"]) as lab:
        for r in range(repeats):
            for layout in LAYOUTS:
                result = _one_run(lab, layout, config, iterations, work / f"{layout}_{r}", n)
                runs[layout].append(result)
                rates = [t["samples_per_s"] for t in result["trials"][1:]]
                say(f"    {layout} run {r}: {statistics.median(rates):.0f} samples/s")
    layouts: dict[str, Any] = {}
    for name, results in runs.items():
        trials = [t for res in results for t in res["trials"][1:]]
        layouts[name] = {
            "runs": results,
            "samples_per_s": statistics.median(t["samples_per_s"] for t in trials),
            "cycle_s": statistics.median(t["cycle_s"] for t in trials),
        }
    base = layouts["one_host"]["samples_per_s"]
    fraction = layouts["two_hosts"]["samples_per_s"] / base
    return {
        "samples_per_trial": n,
        "repeats": repeats,
        "iterations": iterations,
        "discovery": "ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST + ROS_STATIC_PEERS",
        "layouts": layouts,
        "two_hosts_fraction": fraction,
        "split_loop_fraction": layouts["split_loop"]["samples_per_s"] / base,
        "goals": {"two_hosts_fraction_min": GOAL_FRACTION, "met": fraction >= GOAL_FRACTION},
    }


def main(argv: Sequence[str] | None = None) -> int:
    """CLI: the benchmark, or the orchestrator's role."""
    parser = bench_parser(__doc__, ROOT / "bench" / "multihost.json")
    parser.add_argument("--role", choices=("orchestrate",), default=None)
    parser.add_argument("--run-dir", default="")
    parser.add_argument("--config", default="")
    parser.add_argument("--start", default="")
    parser.add_argument("--iterations", type=int, default=1)
    args = parser.parse_args(argv)
    if args.role == "orchestrate":
        return orchestrate_role(args)
    results = run_alone(run, args.quick, args.out, args.keep_dir)
    print(json.dumps({k: v for k, v in results.items() if k != "layouts"}, indent=2))
    return 0


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    raise SystemExit(main())
