"""Benchmark: the joint simulator against ``scipy.integrate.solve_ivp`` on the same equations.

One 4.3 s trial of the paper's scenario (``config/hilc.yaml``) is simulated with
:class:`joint_sim.plant.JointSimulator` for 1 and 6 joints:

* closed loop: :func:`hilc_core.runner.run_trial` with the
  :class:`~hilc_core.controller.FeedbackController` and trial 0's arrays
  (:func:`hilc_core.ilc.feedforward` of the learner's initial state), as the controller
  node would run it;
* open loop: :meth:`JointSimulator.simulate` with the torques the closed loop recorded.

The baseline integrates the *same* continuous model, :class:`ContinuousModel` (eqs. 34-38:
the two-mass joint of :func:`hilc_core.models.state_space`, the LuGre bristle state, the
transmission error and both disturbances, all from :mod:`joint_sim.physics`), with
``solve_ivp`` driven by the same zero-order-hold torques, one ``solve_ivp`` call per
1 ms sample (the input is discontinuous at every sample, so an adaptive solver must not
step over a sample boundary). LSODA and Radau are tried because the bristle state is
stiff (its rate reaches 1.6e4 1/s).

Matching accuracy: both are measured against a fine reference, ``JointSimulator`` at
:data:`REFERENCE_SUBSTEPS` substeps (second order, so its own error is some 1e-3 of the
default's); in a full run an independent reference, Radau at ``rtol = 1e-10``, checks the
first one (they must agree, which also shows that both integrate the same equations).
The error is the largest deviation of the sampled true motor and load angles over the
trial, in counts of the respective encoder. For each method the loosest tolerance of
:data:`RTOLS` whose error is at most joint_sim's (default substeps) is chosen, and the
faster of the two methods is the baseline.

Run alone: ``.venv/bin/python bench/bench_simulator.py [--quick] [--out FILE]``.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import functools
import json
import math
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from hilc_core.config import ParameterFile, from_params, to_params
from hilc_core.controller import FeedbackController
from hilc_core.ilc import Feedforward, ILCParams, feedforward, initial_state, make_learner
from hilc_core.models import state_space
from hilc_core.params import CommonParams
from hilc_core.runner import run_trial
from hilc_core.types import FloatArray
from hilc_ros.protocol.network import configure_ros_network
from joint_sim.params import SimParams
from joint_sim.physics import (
    lugre_friction,
    lugre_z_rate,
    motor_disturbance,
    spring_rig_torque,
    transmission_error,
)
from joint_sim.plant import JointSimulator
from scipy.integrate import solve_ivp

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config" / "hilc.yaml"
#: Substeps of the fine joint_sim reference (the error falls as substeps^-2).
REFERENCE_SUBSTEPS = 128
#: Tolerances tried for solve_ivp, loosest first (the first that matches is kept).
RTOLS = (1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9, 1e-10)
#: Absolute tolerance per state, as multiples of rtol: [theta_m, omega_m, theta_l,
#: omega_l, z]. Scaled to the states' sizes (motor angle tens of rad, load angle 1 rad,
#: bristle deflection g/sigma0 = 2.5e-3 rad) so that no state is held to a looser
#: relative accuracy than rtol.
ATOL_SCALE = (1e-2, 1e-1, 1e-3, 1e-2, 1e-5)
#: The independent reference (full runs only: it takes some 15 s per joint).
CHECK_METHOD, CHECK_RTOL = "Radau", 1e-10
#: Substep counts of the convergence table (the default is among them).
CONVERGENCE_SUBSTEPS = (1, 2, 4, 8, 16)


# ---------------------------------------------------------------------------- scenario
@functools.cache
def _read_once(path: Path) -> dict[str, Any]:
    return ParameterFile.read(path).to_mapping()


def config_data(path: Path = CONFIG) -> dict[str, Any]:
    """The parameter file as a mapping (a deep copy, safe to edit).

    The file is read once per process: every section of a suite run then uses the same
    configuration, the one matching the modules this process imported at its start.
    """
    return copy.deepcopy(_read_once(path))


def with_joints(data: dict[str, Any], n_joints: int) -> dict[str, Any]:
    """A copy of a parameter mapping for ``n_joints`` identical joints.

    The ``/**`` section is completed with its defaults and its model and feedback lists
    get one entry per joint (CommonParams wants them complete); the simulator's
    single-entry lists are broadcast by SimParams.
    """
    out = copy.deepcopy(data)
    section = out["/**"]["ros__parameters"]
    shared = to_params(from_params(CommonParams, section))
    shared["joint_names"] = [f"joint{i + 1}" for i in range(n_joints)]
    for group in ("model", "feedback"):
        for key, value in shared[group].items():
            if isinstance(value, list) and len(value) == 1:
                shared[group][key] = value * n_joints
    out["/**"]["ros__parameters"] = shared
    return out


@dataclass(frozen=True)
class Scenario:
    """The paper's trial for some number of joints: configuration, arrays, controller."""

    common: CommonParams
    sim: SimParams
    ilc: ILCParams
    feedforward: Feedforward

    def controller(self) -> FeedbackController:
        """A fresh feedback controller C(z) of the configuration."""
        return FeedbackController.from_params(self.common.feedback, self.common.dt)

    def simulator(self, substeps: int | None = None) -> JointSimulator:
        """A fresh simulator, optionally with another substep count."""
        sim = self.sim if substeps is None else dataclasses.replace(self.sim, substeps=substeps)
        return JointSimulator(self.common, sim)


def scenario(data: dict[str, Any]) -> Scenario:
    """The configuration of ``data`` with trial 0's arrays (the learner's initial state)."""
    common, sim = ParameterFile(data).node_config("joint_sim", SimParams)
    ilc = from_params(ILCParams, ParameterFile(data).node("learner").get("ilc", {}))
    learner = make_learner(common, ilc)
    return Scenario(common, sim, ilc, feedforward(learner, initial_state(learner)))


# ---------------------------------------------------------------------------- statistics
def summary(values: list[float]) -> dict[str, Any]:
    """Median, extremes and every value of repeated measurements."""
    return {
        "median": statistics.median(values),
        "min": min(values),
        "max": max(values),
        "n": len(values),
        "values": values,
    }


def timed(fn: Callable[[], Any], repeats: int, warmup: bool = True) -> tuple[list[float], Any]:
    """Wall times [s] of ``repeats`` calls of ``fn`` (after one untimed call); last result."""
    result = fn() if warmup else None
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t0)
    return times, result


# ---------------------------------------------------------------------------- the baseline
class ContinuousModel:
    """The simulator's continuous nonlinear model as an ODE right-hand side for solve_ivp.

    State per joint ``[theta_m, omega_m, theta_l, omega_l, z]`` (joint after joint). The
    nonlinear torques are those of :mod:`joint_sim.physics` (module docstring of
    :mod:`joint_sim.plant`)::

        d1 = d_fm(t) - F_fric(z, omega_m) + (kj theta_t + dj theta_t') / N
        d2 = d_fl(theta_l) - (kj theta_t + dj theta_t')
        x' = A x + b_u (u + d1) + b_d2 d2,   z' = omega_m - sigma0 |omega_m| z / g(omega_m)

    with ``A``, ``b_u``, ``b_d2`` of :func:`hilc_core.models.state_space`.

    Parameters
    ----------
    sim
        The simulator configuration, every per-joint list complete.
    n_joints
        Number of joints.
    """

    def __init__(self, sim: SimParams, n_joints: int) -> None:
        self.n_joints = n_joints
        n5 = 5 * n_joints
        self._A = np.zeros((n5, n5))
        self._Bm = np.zeros((n5, n_joints))
        self._Bl = np.zeros((n5, n_joints))
        self._Bz = np.zeros((n5, n_joints))
        for j in range(n_joints):
            linear = state_space(sim.plant, j)
            A4, B4 = np.asarray(linear.A), np.asarray(linear.B)
            s = 5 * j
            self._A[s : s + 4, s : s + 4] = A4
            self._Bm[s : s + 4, j] = B4[:, 0]
            self._Bl[s : s + 4, j] = B4[:, 1]
            self._Bz[s + 4, j] = 1.0
        self._sim = sim
        p, fr, te = sim.plant, sim.friction, sim.transmission_error
        md, sr = sim.motor_disturbance, sim.spring_rig
        # One tuple of plain floats per joint: the RHS runs some 1e5 times per trial.
        self._joints = [
            (
                1.0 / p.gear_ratio[j],
                p.kj[j],
                p.dj[j],
                (te.amplitude[j], te.phase[j]) if te.enabled else None,
                (fr.fc[j], fr.fs[j], fr.vs[j], fr.sigma0[j], fr.sigma1[j]) if fr.enabled else None,
                (md.amplitude[j], md.frequency[j], md.start_time[j]) if md.enabled else None,
                (sr.contact_angle[j], sr.stiffness[j], sr.peak_torque[j]) if sr.enabled else None,
            )
            for j in range(n_joints)
        ]

    def initial_state(self) -> FloatArray:
        """At rest as :meth:`JointSimulator.reset` puts it (relaxed spring, z = 0)."""
        x = np.zeros(5 * self.n_joints)
        te = self._sim.transmission_error
        for j in range(self.n_joints):
            if te.enabled:
                x[5 * j + 2] = -te.amplitude[j] * math.sin(te.phase[j])
        return x

    def rhs(self, t: float, x: FloatArray, u: FloatArray) -> FloatArray:
        """``dx/dt`` at time ``t`` [s], state ``x``, held torques ``u`` [N m]."""
        n = self.n_joints
        fm = np.empty(n)
        fl = np.empty(n)
        rz = np.empty(n)
        xs = x.tolist()
        for j, (inv_n, kj, dj, te, fr, md, sr) in enumerate(self._joints):
            qm, wm, ql, _wl, z = xs[5 * j : 5 * j + 5]
            d1 = d2 = zr = 0.0
            if te is not None:
                theta_t, rate_t = transmission_error(qm, wm, *te)
                tq = kj * theta_t + dj * rate_t
                d1 += tq * inv_n
                d2 -= tq
            if fr is not None:
                fc, fs, vs, s0, s1 = fr
                d1 -= lugre_friction(z, wm, fc, fs, vs, s0, s1)
                zr = lugre_z_rate(z, wm, fc, fs, vs, s0)
            if md is not None:
                d1 += motor_disturbance(t, *md)
            if sr is not None:
                d2 += spring_rig_torque(ql, *sr)
            fm[j] = d1
            fl[j] = d2
            rz[j] = zr
        out: FloatArray = self._A @ x + self._Bm @ (u + fm) + self._Bl @ fl + self._Bz @ rz
        return out

    def simulate(
        self, torques: FloatArray, dt: float, method: str, rtol: float
    ) -> tuple[FloatArray, int]:
        """Integrate a ZOH torque sequence, one solve_ivp call per sample.

        Parameters
        ----------
        torques
            (n_joints, n_samples) [N m], applied over ``[t_k, t_k+1)``.
        dt
            T [s].
        method
            solve_ivp method (``LSODA``, ``Radau``, ...).
        rtol
            Relative tolerance; the absolute one is ``rtol * ATOL_SCALE`` per state.

        Returns
        -------
        tuple[ndarray, int]
            The states at t_0 .. t_{N-1} (before each torque), (n_samples, 5 n_joints),
            and the number of RHS evaluations.
        """
        n_samples = torques.shape[1]
        atol = rtol * np.tile(ATOL_SCALE, self.n_joints)
        x = self.initial_state()
        out = np.empty((n_samples, x.size))
        columns = np.ascontiguousarray(torques.T)
        nfev = 0
        for k in range(n_samples):
            out[k] = x
            t0 = k * dt
            sol = solve_ivp(
                self.rhs,
                (t0, t0 + dt),
                x,
                method=method,
                rtol=rtol,
                atol=atol,
                args=(columns[k],),
            )
            if not sol.success:
                raise RuntimeError(f"solve_ivp {method} failed at sample {k}: {sol.message}")
            x = sol.y[:, -1]
            nfev += int(sol.nfev)
        return out, nfev


# ---------------------------------------------------------------------------- accuracy
@dataclass(frozen=True)
class Angles:
    """Sampled true angles of a trial [rad], (n_joints, n_samples)."""

    motor: FloatArray
    load: FloatArray

    @classmethod
    def of_states(cls, states: FloatArray) -> Angles:
        """From :meth:`ContinuousModel.simulate`'s (n_samples, 5 n_joints) states."""
        return cls(np.ascontiguousarray(states[:, 0::5].T), np.ascontiguousarray(states[:, 2::5].T))


def error_counts(a: Angles, ref: Angles, sim: SimParams) -> dict[str, float]:
    """Largest deviation of ``a`` from ``ref`` over the trial, in encoder counts.

    ``max`` is the larger of the motor and the load figure (the matching criterion).
    """
    motor_count = 2 * np.pi / np.array(sim.encoders.motor_counts_per_rev, dtype=float)[:, None]
    load_count = 2 * np.pi / np.array(sim.encoders.load_counts_per_rev, dtype=float)[:, None]
    motor = float(np.max(np.abs(a.motor - ref.motor) / motor_count))
    load = float(np.max(np.abs(a.load - ref.load) / load_count))
    return {"motor_counts": motor, "load_counts": load, "max": max(motor, load)}


def _joint_sim_angles(sc: Scenario, torques: FloatArray, substeps: int) -> Angles:
    result = sc.simulator(substeps).simulate(torques)
    return Angles(result.true_motor, result.true_load)


# ---------------------------------------------------------------------------- the run
def _match(
    model: ContinuousModel,
    sc: Scenario,
    torques: FloatArray,
    ref: Angles,
    target: float,
    method: str,
) -> dict[str, Any]:
    """The loosest tolerance of RTOLS at which ``method`` is as accurate as ``target``."""
    tried = []
    for rtol in RTOLS:
        t0 = time.perf_counter()
        states, nfev = model.simulate(torques, sc.common.dt, method, rtol)
        wall = time.perf_counter() - t0
        err = error_counts(Angles.of_states(states), ref, sc.sim)
        tried.append({"rtol": rtol, "wall_s": wall, "nfev": nfev, "error": err})
        if err["max"] <= target:
            return {"method": method, "rtol": rtol, "matched": True, "tried": tried}
    return {"method": method, "rtol": RTOLS[-1], "matched": False, "tried": tried}


#: numpy calls per substep of the leanest batched (one array over the joints) form of
#: the ETD2 step we could write: the end-of-substep inputs 19 (sin and cos in one call 1,
#: times omega 1, the Stribeck curve at the midpoint and end speeds 6, the exact bristle
#: update 8, r_z 1, spring rig 2), the start inputs 11 (2 + 7 + 2), the write-back 1 and
#: two matrix-vector products (predictor with every pre-activation, corrector with the
#: next substep's), the joints' matrices block-diagonal.
FLOOR_CALLS_PER_SUBSTEP = 31
FLOOR_MATMULS_PER_SUBSTEP = 2
#: numpy calls per sample outside the substeps (torque in, the motor disturbance at the
#: substep times, the state out).
FLOOR_CALLS_PER_SAMPLE = 8


def batched_numpy_floor(n_joints: int, substeps: int, n_samples: int) -> float:
    """Wall time [s] of a trial's numpy calls alone in a batched simulator: a lower bound.

    Runs exactly the calls a batched step needs (:data:`FLOOR_CALLS_PER_SUBSTEP`,
    :data:`FLOOR_MATMULS_PER_SUBSTEP`, :data:`FLOOR_CALLS_PER_SAMPLE`) on arrays of the
    joints' size, preallocated and written in place, with no Python arithmetic, no
    quantization and no readings: any batched-numpy simulator of this scheme costs at
    least this. (Each numpy call costs about 0.3-0.5 us whatever the size of a 6-element
    array; the scalar kernel's float operation about 0.02 us, so six joints of floats
    cost about what the batched calls do.)
    """
    a = np.linspace(0.1, 1.0, 2 * n_joints)
    b = np.linspace(1.0, 2.0, 2 * n_joints)
    out = np.empty(2 * n_joints)
    rows_in, rows_out = 20 * n_joints, 15 * n_joints
    m = np.linspace(0.0, 1.0, rows_in * rows_out).reshape(rows_out, rows_in)
    v = np.linspace(0.0, 1.0, rows_in)
    y = np.empty(rows_out)
    multiply, matmul = np.multiply, np.matmul
    calls = range(FLOOR_CALLS_PER_SUBSTEP)
    mats = range(FLOOR_MATMULS_PER_SUBSTEP)
    per_sample = range(FLOOR_CALLS_PER_SAMPLE)
    steps = range(substeps)
    t0 = time.perf_counter()
    for _ in range(n_samples):
        for _ in per_sample:
            multiply(a, b, out=out)
        for _ in steps:
            for _ in calls:
                multiply(a, b, out=out)
            for _ in mats:
                matmul(m, v, out=y)
    return time.perf_counter() - t0


def same_run(data: dict[str, Any], repeats: int) -> dict[str, Any]:
    """1 and 6 joints timed alternately (closed loop, open loop), with their ratios.

    Alternating puts the machine's drift on both alike, so the ratios compare figures
    of the same moments; the batched-numpy floor is timed in the same rounds.
    """
    scenarios = {n: scenario(with_joints(data, n)) for n in (1, 6)}
    duration = scenarios[1].common.n_samples * scenarios[1].common.dt
    plants = {n: sc.simulator() for n, sc in scenarios.items()}
    controllers = {n: sc.controller() for n, sc in scenarios.items()}

    def closed(n: int) -> Any:
        sc = scenarios[n]
        return run_trial(plants[n], controllers[n], sc.feedforward, seed=sc.sim.seed)

    torques = {n: closed(n).data.torque for n in scenarios}  # also the warm-up
    times: dict[str, list[float]] = {}
    for _ in range(repeats):
        for n in scenarios:
            for kind, fn in (
                ("closed", lambda n=n: closed(n)),
                ("open", lambda n=n: plants[n].simulate(torques[n])),
            ):
                t0 = time.perf_counter()
                fn()
                times.setdefault(f"{kind}_{n}", []).append(time.perf_counter() - t0)
        sc6 = scenarios[6]
        times.setdefault("floor_6", []).append(
            batched_numpy_floor(6, sc6.sim.substeps, sc6.common.n_samples)
        )
    rtf = {k: duration / statistics.median(v) for k, v in times.items()}
    return {
        "repeats": repeats,
        "wall_s": {k: summary(v) for k, v in times.items()},
        "rtf": rtf,
        "closed_loop_ratio_1_over_6": rtf["closed_1"] / rtf["closed_6"],
        "open_loop_ratio_1_over_6": rtf["open_1"] / rtf["open_6"],
        "batched_numpy_floor_6_rtf": rtf["floor_6"],
        "goal_closed_loop_6_rtf_min": 20.0,
        "closed_loop_6_met": rtf["closed_6"] >= 20.0,
    }


def run(quick: bool = False) -> dict[str, Any]:
    """Measure the simulator and the solve_ivp baseline for 1 and 6 joints.

    Parameters
    ----------
    quick
        Fewer repeats, and no independent (Radau 1e-10) check of the reference.

    Returns
    -------
    dict
        See the ``simulator`` section of ``bench/run_all.py``'s schema.
    """
    sim_repeats = 3 if quick else 7
    ivp_repeats = 1 if quick else 3
    data = config_data()
    results: dict[str, Any] = {
        "trial_s": None,
        "reference": {"substeps": REFERENCE_SUBSTEPS},
        "joints": {},
    }
    chosen: dict[str, Any] | None = None
    single_ref: Angles | None = None
    single_torques = np.zeros(0)
    for n_joints in (1, 6):
        sc = scenario(with_joints(data, n_joints))
        duration = sc.common.n_samples * sc.common.dt
        results["trial_s"] = duration
        plant, controller = sc.simulator(), sc.controller()
        closed, record = timed(
            lambda plant=plant, controller=controller, sc=sc: run_trial(
                plant, controller, sc.feedforward, seed=sc.sim.seed
            ),
            sim_repeats,
        )
        torques = record.data.torque
        opened, _ = timed(lambda plant=plant, torques=torques: plant.simulate(torques), sim_repeats)
        entry: dict[str, Any] = {
            "closed_loop_s": summary(closed),
            "open_loop_s": summary(opened),
            "closed_loop_rtf": duration / statistics.median(closed),
            "open_loop_rtf": duration / statistics.median(opened),
        }
        if single_ref is not None and np.array_equal(
            torques, np.tile(single_torques, (n_joints, 1))
        ):
            # Identical joints driven by identical torques are independent copies of the
            # one-joint trial: its reference holds for each (saves the costly fine run).
            ref = Angles(
                np.tile(single_ref.motor, (n_joints, 1)), np.tile(single_ref.load, (n_joints, 1))
            )
        else:
            ref = _joint_sim_angles(sc, torques, REFERENCE_SUBSTEPS)
        own = _joint_sim_angles(sc, torques, sc.sim.substeps)
        js_error = error_counts(own, ref, sc.sim)
        entry["joint_sim_error"] = {"substeps": sc.sim.substeps, **js_error}
        model = ContinuousModel(sc.sim, n_joints)
        if n_joints == 1:
            single_ref, single_torques = ref, torques
            results["convergence"] = [
                {
                    "substeps": s,
                    **error_counts(_joint_sim_angles(sc, torques, s), ref, sc.sim),
                }
                for s in CONVERGENCE_SUBSTEPS
            ]
            if not quick:
                t0 = time.perf_counter()
                states, _ = model.simulate(torques, sc.common.dt, CHECK_METHOD, CHECK_RTOL)
                results["reference"]["independent_check"] = {
                    "method": CHECK_METHOD,
                    "rtol": CHECK_RTOL,
                    "wall_s": time.perf_counter() - t0,
                    "difference": error_counts(Angles.of_states(states), ref, sc.sim),
                }
            matches = [
                _match(model, sc, torques, ref, js_error["max"], m) for m in ("LSODA", "Radau")
            ]
            results["tolerance_search"] = matches
            usable = [m for m in matches if m["matched"]] or matches
            chosen = min(usable, key=lambda m: m["tried"][-1]["wall_s"])
        assert chosen is not None
        method, rtol = chosen["method"], chosen["rtol"]
        ivp_times, ivp_out = timed(
            lambda model=model, torques=torques, sc=sc, method=method, rtol=rtol: model.simulate(
                torques, sc.common.dt, method, rtol
            ),
            ivp_repeats,
            warmup=False,
        )
        states, nfev = ivp_out
        entry["solve_ivp"] = {
            "method": method,
            "rtol": rtol,
            "atol_scale": list(ATOL_SCALE),
            "nfev": nfev,
            "wall_s": summary(ivp_times),
            "rtf": duration / statistics.median(ivp_times),
            "error": error_counts(Angles.of_states(states), ref, sc.sim),
        }
        entry["speedup_open_loop_over_solve_ivp"] = statistics.median(
            ivp_times
        ) / statistics.median(opened)
        results["joints"][str(n_joints)] = entry
    results["same_run"] = same_run(data, sim_repeats)
    one = results["joints"]["1"]
    results["goals"] = {
        "open_loop_rtf_1_joint_min": 20.0,
        "met": one["open_loop_rtf"] >= 20.0,
        "closed_loop_met": one["closed_loop_rtf"] >= 20.0,
    }
    return results


def main() -> int:
    """CLI."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--out", type=Path, default=Path("bench/simulator.json"))
    args = parser.parse_args()
    configure_ros_network()  # nothing here starts DDS; kept for the suite's rule
    results = run(args.quick)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2) + "\n")
    for n, e in results["joints"].items():
        ivp = e["solve_ivp"]
        print(
            f"{n} joint(s): closed loop {e['closed_loop_rtf']:.1f}x, open loop "
            f"{e['open_loop_rtf']:.1f}x real time; solve_ivp {ivp['method']} rtol "
            f"{ivp['rtol']:g} {ivp['rtf']:.2f}x ({e['speedup_open_loop_over_solve_ivp']:.1f}x "
            f"slower); errors [counts] joint_sim {e['joint_sim_error']['max']:.3g}, "
            f"solve_ivp {ivp['error']['max']:.3g}"
        )
    same = results["same_run"]
    rtf = same["rtf"]
    print(
        f"same run, alternating: closed loop 1 joint {rtf['closed_1']:.1f}x, 6 joints "
        f"{rtf['closed_6']:.1f}x (goal >= 20); open loop {rtf['open_1']:.1f}x, "
        f"{rtf['open_6']:.1f}x; batched-numpy floor, 6 joints {rtf['floor_6']:.1f}x"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
