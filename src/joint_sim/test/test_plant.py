"""The nonlinear simulator: physics, quantization, energy, convergence, determinism."""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np
import pytest
from hilc_core.config import ConfigError
from hilc_core.params import CommonParams, ModelParams
from joint_sim.params import SimParams
from joint_sim.plant import JointSimulator, TrialResult

from joint_sim import physics

COMMON = CommonParams()
SIM = SimParams()
N = SIM.plant.gear_ratio[0]
#: One encoder count [rad].
MOTOR_COUNT = 2 * math.pi / SIM.encoders.motor_counts_per_rev[0]
LOAD_COUNT = 2 * math.pi / SIM.encoders.load_counts_per_rev[0]
FC, FS, VS, SIGMA0 = 0.1004, 0.1075, 3.951, 40.0


def _g(v: float) -> float:
    """LuGre's Stribeck curve, typed in from the scenario (not from the code under test)."""
    return FC + (FS - FC) * math.exp(-((v / VS) ** 2))


# ---------------------------------------------------------------- friction (LuGre)


def test_reference_formulas() -> None:
    assert physics.lugre_g(0.0, FC, FS, VS) == FS
    assert physics.lugre_g(1e3, FC, FS, VS) == pytest.approx(FC)
    for v in (-40.0, -3.951, -0.1, 0.1, 3.951, 40.0):
        assert physics.lugre_steady_state_friction(v, FC, FS, VS) == pytest.approx(
            math.copysign(_g(v), v), rel=1e-15
        )
        # the exact update reaches z_ss = g sign(v) / sigma0 and stays there
        z_ss = math.copysign(_g(v), v) / SIGMA0
        z = physics.lugre_z_update(0.0, v, 10.0, FC, FS, VS, SIGMA0)
        assert z == pytest.approx(z_ss, rel=1e-12)
        assert physics.lugre_z_rate(z_ss, v, FC, FS, VS, SIGMA0) == pytest.approx(0.0, abs=1e-12)
    # at rest the bristles do not move; at low speed they deflect like a spring (z' = v)
    assert physics.lugre_z_update(1e-3, 0.0, 1.0, FC, FS, VS, SIGMA0) == 1e-3
    assert physics.lugre_z_update(0.0, 1e-9, 1e-3, FC, FS, VS, SIGMA0) == pytest.approx(1e-12)
    # the exact update never overshoots z_ss, however large the step (here at 40 rad/s)
    z_ss = _g(40.0) / SIGMA0
    for h in (1e-5, 1e-3, 1.0, 1e6):
        z = physics.lugre_z_update(-z_ss, 40.0, h, FC, FS, VS, SIGMA0)
        assert -z_ss <= z <= z_ss + 1e-18


def _velocity_hold(
    support: Any, speed: float, substeps: int, seconds: float = 1.5
) -> JointSimulator:
    """Hold the motor at ``speed`` [rad/s] with a velocity loop on the true velocity.

    Feedforward dm v + g(v) sign(v) plus a P term 0.05 N m s/rad (loop bandwidth
    0.05 / (Jm + Jl/N^2) = 31 rad/s, far above Stribeck's negative slope 1.3e-3 N m s/rad).
    """
    sim = replace(support.sim.quiet(SIM, friction=True), substeps=substeps)
    plant = JointSimulator(COMMON, sim)
    r = plant.reset()
    ff = 1.114e-3 * speed + math.copysign(_g(speed), speed)
    for _ in range(round(seconds / COMMON.dt)):
        u = ff + 0.05 * (speed - float(r.true_motor_velocity[0]))
        r = plant.step(np.array([u]))
    return plant


@pytest.mark.parametrize("speed", [-40.0, -10.0, -3.951, -1.0, 0.5, 3.951, 10.0, 40.0])
def test_sliding_friction_at_constant_speed_is_the_lugre_steady_state(
    speed: float, support: Any
) -> None:
    plant = _velocity_hold(support, speed, SIM.substeps)
    v = float(plant.state.omega_m[0])
    assert v == pytest.approx(speed, rel=1e-3)
    # at constant speed z settles at z_ss(v) exponentially (rate sigma0 |v| / g >= 180 1/s
    # here, over 1.5 s), so F = sigma0 z_ss = g(v) sign(v); the residual speed ripple of
    # the lightly damped joint is below 1e-6 rad/s and |dg/dv| < 2e-3 N m s/rad
    assert float(plant.friction_torque()[0]) == pytest.approx(math.copysign(_g(v), v), rel=1e-6)


def test_stable_and_converged_at_the_top_motor_speed(support: Any) -> None:
    """0.5 rad/s at the load is 40 rad/s at the motor: a sigma0 |v| / g ~ 1.6e4 1/s."""
    top = 0.5 * N
    a = SIGMA0 * top / _g(top)
    assert a * COMMON.dt > 10  # a plain explicit scheme would be unstable here
    runs = {s: _velocity_hold(support, top, s, seconds=1.0) for s in (1, SIM.substeps, 64)}
    ref = runs[64].state
    for plant in runs.values():  # stable even with one substep per ms (a h = 16)
        st = plant.state
        assert np.all(np.isfinite([st.theta_m, st.omega_m, st.theta_l, st.omega_l, st.z]))
        assert float(st.omega_m[0]) == pytest.approx(top, rel=1e-3)
        assert float(st.z[0]) == pytest.approx(_g(top) / SIGMA0, rel=1e-6)
    # converged: the default is within 1 % of a count of the 64-substep reference after
    # the spin-up and 40 rad of travel
    st = runs[SIM.substeps].state
    assert abs(float(st.theta_m[0] - ref.theta_m[0])) < 0.01 * MOTOR_COUNT
    assert abs(float(st.theta_l[0] - ref.theta_l[0])) < 0.01 * LOAD_COUNT


# ---------------------------------------------------------------- sensors


def test_readings_are_whole_encoder_counts() -> None:
    plant = JointSimulator(COMMON, SIM)
    rng = np.random.default_rng(3)
    u = 0.4 * np.sin(np.linspace(0, 6 * np.pi, 3000))[None, :] + 0.02 * rng.standard_normal(
        (1, 3000)
    )
    res = plant.simulate(u)
    for meas, counts, true, q in (
        (res.motor, res.motor_counts, res.true_motor, 2 * np.pi / 20000),
        (res.load, res.load_counts, res.true_load, 2 * np.pi / 144000),
    ):
        assert np.ptp(counts) > 100  # it moved over many counts
        assert np.array_equal(meas, counts * q)  # count * 2 pi / counts_per_rev exactly
        assert np.max(np.abs(meas / q - np.rint(meas / q))) < 1e-9
        # round to nearest: within half a count of the truth
        assert np.max(np.abs(meas - true)) <= 0.5 * q * (1 + 1e-9)


def test_noise_is_seeded_and_added_before_quantization() -> None:
    sim = replace(SIM, noise=replace(SIM.noise, enabled=True, motor_std=(1e-3,)), seed=7)
    u = np.full((1, 500), 0.2)
    a = JointSimulator(COMMON, sim).simulate(u)
    b = JointSimulator(COMMON, sim).simulate(u)
    c = JointSimulator(COMMON, replace(sim, seed=8)).simulate(u)
    assert np.array_equal(a.motor, b.motor)
    assert not np.array_equal(a.motor, c.motor)
    assert np.allclose(a.motor / MOTOR_COUNT, np.rint(a.motor / MOTOR_COUNT), atol=1e-9)
    err = (a.motor - a.true_motor) / 1e-3
    # the std asked for; rounding adds a uniform error of std q / sqrt(12) = 9.1e-5 rad, so
    # the total is 1.004e-3; 500 samples estimate a std within 3 % (1 sigma)
    assert 0.85 < np.std(err) < 1.15
    assert np.array_equal(a.true_motor, c.true_motor)  # noise never feeds the physics


# ---------------------------------------------------------------- physics


def _energy(res: TrialResult, model: ModelParams) -> np.ndarray:
    """Kinetic plus spring energy [J] of joint 0 at every sample."""
    jm, jl, kj, n = model.jm[0], model.jl[0], model.kj[0], model.gear_ratio[0]
    qm, wm = res.true_motor[0], res.true_motor_velocity[0]
    ql, wl = res.true_load[0], res.true_load_velocity[0]
    return 0.5 * jm * wm**2 + 0.5 * jl * wl**2 + 0.5 * kj * (qm / n - ql) ** 2


def test_energy_is_conserved_without_damping_friction_and_disturbances(support: Any) -> None:
    model = replace(SIM.plant, dj=(0.0,), dm=(0.0,), dl=(0.0,))
    sim = replace(support.sim.quiet(SIM), plant=model)
    u = np.zeros((1, 4300))
    u[0, :50] = 0.5  # a kick, then free motion
    res = JointSimulator(COMMON, sim).simulate(u)
    e = _energy(res, model)[50:]
    assert e[0] > 1e-3
    # the linear part is propagated with its exact matrix exponential: only round-off
    assert np.max(np.abs(e / e[0] - 1.0)) < 1e-6
    # and the kick put in the work of the torque: int u omega_m dt (trapezoid, 1 ms)
    work = np.sum(0.5 * (res.true_motor_velocity[0, :50] + res.true_motor_velocity[0, 1:51]))
    assert e[0] == pytest.approx(0.5 * 1e-3 * work, rel=1e-3)


def test_damping_dissipates_energy(support: Any) -> None:
    sim = support.sim.quiet(SIM)
    u = np.zeros((1, 2000))
    u[0, :50] = 0.5
    res = JointSimulator(COMMON, sim).simulate(u)
    e = _energy(res, SIM.plant)[50:]
    assert np.all(np.diff(e) <= 1e-15)
    assert e[-1] < e[0]


def test_initial_state_is_at_rest_with_a_relaxed_spring() -> None:
    sim = replace(SIM, transmission_error=replace(SIM.transmission_error, phase=(0.3,)))
    plant = JointSimulator(COMMON, sim)
    r = plant.reset()
    theta_t = 7e-5 * math.sin(0.3)
    assert float(r.true_motor[0]) == 0.0
    assert float(r.true_load[0]) == -theta_t
    assert r.t == 0.0
    # no torque: nothing moves (the spring deflection theta_m/N - theta_t - theta_l is 0)
    r = plant.simulate(np.zeros((1, 1000))).final
    assert abs(float(r.true_load[0]) + theta_t) < 1e-15
    assert abs(float(r.true_motor_velocity[0])) < 1e-15


def test_spring_rig_and_motor_disturbance_torques(support: Any) -> None:
    c, k, peak = 0.5557, 81.85, 20.0
    assert physics.spring_rig_torque(c - 1e-9, c, k, peak) == 0.0
    assert physics.spring_rig_torque(c + 0.1, c, k, peak) == pytest.approx(-8.185)
    assert physics.spring_rig_torque(0.8, c, k, peak) == pytest.approx(-peak, abs=0.02)
    assert physics.spring_rig_torque(1.5, c, k, peak) == -peak
    assert physics.motor_disturbance(2.999, 0.2, 1.0, 3.0) == 0.0
    assert physics.motor_disturbance(3.25, 0.2, 1.0, 3.0) == pytest.approx(0.2)
    # the load at rest beyond contact: the joint carries the spring torque (statics)
    sim = replace(support.sim.quiet(SIM, spring_rig=True), torque_limit=(50.0,))
    plant = JointSimulator(COMMON, sim)
    plant.reset()
    theta_l = 0.7
    # hold the motor at N theta_l with a stiff P loop; static balance: u = -d_fl / N
    for _ in range(3000):
        r = plant.reading
        u = 5.0 * (N * theta_l - float(r.true_motor[0])) - 0.2 * float(r.true_motor_velocity[0])
        plant.step(np.array([u]))
    ql = float(plant.state.theta_l[0])
    expected = k * (ql - c) / N
    assert u == pytest.approx(expected, rel=1e-3)


def test_step_and_simulate_agree_bit_for_bit_and_runs_are_deterministic(support: Any) -> None:
    sim = replace(SIM, noise=replace(SIM.noise, enabled=True), seed=11)
    out = support.sim.closed_loop(sim, n_samples=1500)
    again = support.sim.closed_loop(sim, n_samples=1500)
    for key in out:
        assert np.array_equal(out[key], again[key]), key
    u = out["u"][None, :]
    res = JointSimulator(COMMON, sim).simulate(u)
    assert np.array_equal(res.true_motor[0], out["qm"])
    assert np.array_equal(res.true_load_velocity[0], out["wl"])
    res2 = JointSimulator(COMMON, sim).simulate(u)
    for name in ("motor", "load", "true_motor", "true_load", "torque", "motor_counts"):
        assert np.array_equal(getattr(res, name), getattr(res2, name)), name


def test_torque_is_validated_and_saturated() -> None:
    plant = JointSimulator(COMMON, SIM)
    with pytest.raises(ValueError, match=r"torque\[0\]: expected a finite number"):
        plant.step(np.array([np.nan]))
    with pytest.raises(ValueError, match="expected 1 value"):
        plant.step(np.array([0.1, 0.2]))
    with pytest.raises(ValueError, match=r"torques\[0, 2\]: expected a finite number"):
        plant.simulate(np.array([[0.0, 0.0, np.inf]]))
    res = plant.simulate(np.array([[100.0, -100.0, 1.0]]))
    assert res.torque.tolist() == [[5.0, -5.0, 1.0]]


def test_joints_are_independent_and_per_joint_parameters_apply() -> None:
    base = CommonParams()
    model = replace(base.model, **{k: v * 2 for k, v in vars(base.model).items()})
    feedback = replace(
        base.feedback,
        **{k: v * 2 for k, v in vars(base.feedback).items() if isinstance(v, tuple)},
    )
    common = replace(base, joint_names=("a", "b"), model=model, feedback=feedback)
    plant = SIM.plant.scaled({})
    plant = replace(plant, **{k: v * 2 for k, v in vars(plant).items()})
    sim = replace(SIM, plant=replace(plant, jl=(6.8, 3.4)))
    u = 0.3 * np.sin(np.linspace(0, 8, 1200))
    two = JointSimulator(common, sim).simulate(np.vstack([u, -u]))
    one = JointSimulator(COMMON, SIM).simulate(u[None, :])
    assert two.motor.shape == (2, 1200)
    assert np.array_equal(two.true_motor[0], one.true_motor[0])  # joint a = the default
    assert not np.allclose(two.true_motor[1], -one.true_motor[0])  # joint b: other Jl
    with pytest.raises(ConfigError, match=r"joint_sim.friction.fc: expected 2 value"):
        JointSimulator(common, replace(SIM, friction=replace(SIM.friction, fc=(0.1,) * 3)))


# ---------------------------------------------------------------- integration


def test_integration_converges_at_second_order_and_the_default_is_accurate(support: Any) -> None:
    """Halve the substep: the error against a fine reference falls 4x (ETD2 is second order).

    Tolerance of the default: 1 % of one count of each encoder. The readings are rounded to
    whole counts, so an integration error of 1 % of a count changes a reading only where
    the true angle lies within that distance of a count boundary: a perturbation far below
    the quantization itself (RMS 29 % of a count).
    """
    ref = support.sim.closed_loop(replace(SIM, substeps=128))
    errors = {}
    for s in (1, 2, 4, 8, 16):
        run = support.sim.closed_loop(replace(SIM, substeps=s))
        errors[s] = (np.max(np.abs(run["qm"] - ref["qm"])), np.max(np.abs(run["ql"] - ref["ql"])))
    for s in (1, 2, 4, 8):
        for i in (0, 1):
            order = math.log2(errors[s][i] / errors[2 * s][i])
            assert 1.6 < order < 2.6, (s, i, order, errors)
    motor_err, load_err = errors[SIM.substeps]
    assert motor_err < 0.01 * MOTOR_COUNT
    assert load_err < 0.01 * LOAD_COUNT
