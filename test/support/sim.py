"""The simulator in tests: configurations without disturbances and a closed-loop scenario."""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np
from hilc_core.params import CommonParams
from hilc_core.types import FloatArray
from joint_sim.params import SimParams
from joint_sim.plant import JointSimulator

N = 80.0
#: Encoder counts in rad.
MOTOR_COUNT = 2 * math.pi / 20000
LOAD_COUNT = 2 * math.pi / 144000


def quiet(sim: SimParams, **keep: bool) -> SimParams:
    """``sim`` with every disturbance off except those named in ``keep`` (name=True)."""
    changes: dict[str, Any] = {}
    for name in ("friction", "transmission_error", "motor_disturbance", "spring_rig"):
        changes[name] = replace(getattr(sim, name), enabled=bool(keep.get(name, False)))
    return replace(sim, **changes)


def move(t: float, t0: float, duration: float, distance: float) -> tuple[float, float]:
    """Smooth (cycloidal) point-to-point move: position [rad] and velocity [rad/s]."""
    if t <= t0:
        return 0.0, 0.0
    if t >= t0 + duration:
        return distance, 0.0
    s = (t - t0) / duration
    pos = distance * (s - math.sin(2 * math.pi * s) / (2 * math.pi))
    vel = distance * (1 - math.cos(2 * math.pi * s)) / duration
    return pos, vel


def scenario_reference(n_samples: int, dt: float) -> tuple[list[float], list[float]]:
    """The paper's load profile shape: +0.8 rad over 0.3-2.1 s, -0.8 rad over 2.4-4.2 s.

    Returns the motor-side reference (times N) position [rad] and velocity [rad/s]. The
    cycloid peaks at 0.89 rad/s on the load (71 rad/s at the motor), above the paper's
    0.5 rad/s, so the friction is exercised at least as hard as in the paper.
    """
    pos, vel = [], []
    for k in range(n_samples):
        t = k * dt
        a = move(t, 0.3, 1.8, 0.8)
        b = move(t, 2.4, 1.8, -0.8)
        pos.append(N * (a[0] + b[0]))
        vel.append(N * (a[1] + b[1]))
    return pos, vel


def closed_loop(
    sim: SimParams,
    common: CommonParams | None = None,
    *,
    n_samples: int = 4300,
    kp: float = 1.43,
    kd: float = 0.067,
) -> dict[str, FloatArray]:
    """Run the scenario with a PD loop on the TRUE motor state (no quantization in the loop).

    ``kp = J w^2`` and ``kd = 2 zeta w J`` with ``J = Jm + Jl / N^2``, ``w = 30 rad/s``,
    ``zeta = 0.7``: a bandwidth well below the anti-resonance. Feeding back the true state
    keeps a tiny integration error from flipping an encoder count and being amplified.
    """
    common = common or CommonParams()
    plant = JointSimulator(common, sim)
    r = plant.reset()
    qd, vd = scenario_reference(n_samples, common.dt)
    out = {name: np.empty(n_samples) for name in ("qm", "wm", "ql", "wl", "u")}
    for k in range(n_samples):
        qm, wm = float(r.true_motor[0]), float(r.true_motor_velocity[0])
        u = kp * (qd[k] - qm) + kd * (vd[k] - wm)
        out["qm"][k], out["wm"][k] = qm, wm
        out["ql"][k], out["wl"][k] = float(r.true_load[0]), float(r.true_load_velocity[0])
        out["u"][k] = u
        r = plant.step(np.array([u]))
    return out
