"""Real-time factor of the joint simulator: the library (1 and 6 joints) and the node (lockstep).

One trial is the paper's scenario, 4.3 s at 1 kHz (4300 samples). The library runs it in
closed loop with a PD law on the quantized motor encoder (the motor follows N times a
cycloidal +0.8 / -0.8 rad load move), through ``JointSimulator.step``; the open-loop
``simulate`` of the torques so obtained is timed too. The node runs it in lockstep against
a trivial controller (the same PD law in a :class:`joint_sim.node_client.LockstepClient`
callback, in this process). Real-time factor = simulated time / wall time; the median of
the repeats is reported.

Goals: library >= 20x real time for one joint; node lockstep >= 2.5x.

Usage::

    .venv/bin/python bench/bench_joint_sim.py [--out bench/joint_sim.json] [--repeats 5]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from hilc_ros.protocol.network import configure_ros_network, session_domain_id

# a domain of its own (by process ID) unless the user chose one: no cross-talk with
# other runs on this machine
configure_ros_network(domain_id=None if os.environ.get("ROS_DOMAIN_ID") else session_domain_id())

from hilc_core.config import ParameterFile  # noqa: E402
from hilc_core.params import CommonParams  # noqa: E402
from joint_sim.params import SimParams  # noqa: E402
from joint_sim.plant import JointSimulator  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config" / "hilc.yaml"
N = 80.0
KP, KD = 1.43, 0.067  # J w^2 and 2 zeta w J, J = Jm + Jl/N^2, w = 30 rad/s, zeta = 0.7


def reference(n_samples: int, dt: float) -> tuple[list[float], list[float]]:
    """Motor reference [rad], [rad/s]: N times +0.8 rad over 0.3-2.1 s, -0.8 over 2.4-4.2 s."""
    pos, vel = [], []
    for k in range(n_samples):
        t = k * dt
        p = v = 0.0
        for t0, d in ((0.3, 0.8), (2.4, -0.8)):
            s = min(max((t - t0) / 1.8, 0.0), 1.0)
            p += d * (s - math.sin(2 * math.pi * s) / (2 * math.pi))
            v += d * (1 - math.cos(2 * math.pi * s)) / 1.8 if 0.0 < s < 1.0 else 0.0
        pos.append(N * p)
        vel.append(N * v)
    return pos, vel


def common_for(n_joints: int) -> CommonParams:
    """The default ``/**`` section with ``n_joints`` identical joints."""
    base = CommonParams()
    model = replace(base.model, **{k: v * n_joints for k, v in vars(base.model).items()})
    feedback = replace(
        base.feedback,
        **{k: v * n_joints for k, v in vars(base.feedback).items() if isinstance(v, tuple)},
    )
    names = tuple(f"joint{j + 1}" for j in range(n_joints))
    return replace(base, joint_names=names, model=model, feedback=feedback)


def closed_loop_trial(plant: JointSimulator, qd: list[float], vd: list[float]) -> np.ndarray:
    """One trial with a PD law on the motor encoder (velocity by backward difference).

    The law runs on plain floats so that the time measured is the simulator's.
    """
    n = plant.n_joints
    inv_t = 1.0 / plant.dt
    r = plant.reset()
    prev = r.motor.tolist()
    torques = []
    for k in range(len(qd)):
        motor = r.motor.tolist()
        q, v = qd[k], vd[k]
        u = [KP * (q - motor[j]) + KD * (v - (motor[j] - prev[j]) * inv_t) for j in range(n)]
        prev = motor
        torques.append(u)
        r = plant.step(u)
    return np.array(torques).T


def bench_library(n_joints: int, repeats: int) -> dict[str, Any]:
    common = common_for(n_joints)
    plant = JointSimulator(common, SimParams())
    qd, vd = reference(common.n_samples, common.dt)
    duration = common.n_samples * common.dt
    closed, opened = [], []
    torques = closed_loop_trial(plant, qd, vd)  # warm-up
    for _ in range(repeats):
        t0 = time.perf_counter()
        torques = closed_loop_trial(plant, qd, vd)
        closed.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        plant.simulate(torques)
        opened.append(time.perf_counter() - t0)
    return {
        "joints": n_joints,
        "samples": common.n_samples,
        "substeps": plant.sim.substeps,
        "closed_loop_wall_s": statistics.median(closed),
        "closed_loop_rtf": duration / statistics.median(closed),
        "open_loop_wall_s": statistics.median(opened),
        "open_loop_rtf": duration / statistics.median(opened),
    }


def _cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def bench_node(repeats: int, executor: str) -> dict[str, Any]:
    """The node (which spins rclpy's EventsExecutor) against a client spinning ``executor``."""
    import rclpy
    from joint_sim.client import LockstepClient
    from rclpy.context import Context

    common, _ = ParameterFile.read(CONFIG).node_config("joint_sim", SimParams)
    qd, vd = reference(common.n_samples, common.dt)
    t = common.dt
    state = {"prev": 0.0}

    def pd(i: int, motor: list[float]) -> list[float]:
        if i >= len(qd):
            raise RuntimeError(f"sample {i} of a {len(qd)}-sample trial: another simulator?")
        m = motor[0]
        prev = m if i == 0 else state["prev"]
        state["prev"] = m
        return [KP * (qd[i] - m) + KD * (vd[i] - (m - prev) / t)]

    with tempfile.TemporaryDirectory() as tmp:
        from hilc_experiment.orchestrate import find_executable

        exe = find_executable("joint_sim")
        log = (Path(tmp) / "node.log").open("wb")
        proc = subprocess.Popen(
            [str(exe), "--ros-args", "--params-file", str(CONFIG)],
            stdout=log,
            stderr=subprocess.STDOUT,
        )
        ctx = Context()
        rclpy.init(context=ctx)
        client = LockstepClient(
            common.n_joints, t, record=False, context=ctx, executor=executor, name="bench_client"
        )
        try:
            if not client.wait_for_sim(60.0):
                raise RuntimeError("the joint_sim node was not discovered")
            client.run_trial(pd)  # warm-up
            walls, node_cpu, client_cpu = [], [], []
            for _ in range(repeats):
                n0, c0 = _cpu_seconds(proc.pid), time.process_time()
                trial = client.run_trial(pd)
                walls.append(trial.wall_time)
                node_cpu.append((_cpu_seconds(proc.pid) - n0) / common.n_samples)
                client_cpu.append((time.process_time() - c0) / common.n_samples)
                if trial.done != common.n_samples:
                    raise RuntimeError(f"trial ended after {trial.done} samples")
        finally:
            client.destroy_node()
            rclpy.try_shutdown(context=ctx)
            proc.terminate()
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=10)
            log.close()
    duration = common.n_samples * t
    return {
        "client_executor": executor,
        "samples": common.n_samples,
        "wall_s": statistics.median(walls),
        "rtf": duration / statistics.median(walls),
        "node_cpu_us_per_sample": 1e6 * statistics.median(node_cpu),
        "client_cpu_us_per_sample": 1e6 * statistics.median(client_cpu),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default=str(ROOT / "bench" / "joint_sim.json"))
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--no-node", action="store_true", help="library only")
    args = parser.parse_args(argv)

    load_before = os.getloadavg()
    results: dict[str, Any] = {
        "machine": {
            "cpus": os.cpu_count(),
            "python": platform.python_version(),
            "load_average_1min_before": load_before[0],
        },
        "library": [bench_library(n, args.repeats) for n in (1, 6)],
        "node": [] if args.no_node else [bench_node(max(3, args.repeats // 2), "events")],
    }
    if not args.no_node:
        results["node"].append(bench_node(2, "single_threaded"))
    results["machine"]["load_average_1min_after"] = os.getloadavg()[0]

    print(f"{'what':44s} {'wall [s]':>9s} {'x real time':>12s}")
    for r in results["library"]:
        print(
            f"{'library, ' + str(r['joints']) + ' joint(s), closed loop (step)':44s} "
            f"{r['closed_loop_wall_s']:9.3f} {r['closed_loop_rtf']:12.1f}"
        )
        print(
            f"{'library, ' + str(r['joints']) + ' joint(s), open loop (simulate)':44s} "
            f"{r['open_loop_wall_s']:9.3f} {r['open_loop_rtf']:12.1f}"
        )
    for r in results["node"]:
        print(
            f"{'node lockstep, client ' + r['client_executor'] + ' executor':44s} "
            f"{r['wall_s']:9.3f} {r['rtf']:12.2f}   (CPU per sample: node "
            f"{r['node_cpu_us_per_sample']:.0f} us, client {r['client_cpu_us_per_sample']:.0f} us)"
        )
    print(
        f"load average (1 min) before/after: {load_before[0]:.2f} / "
        f"{results['machine']['load_average_1min_after']:.2f} on {os.cpu_count()} CPUs"
    )
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
