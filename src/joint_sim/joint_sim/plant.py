"""The nonlinear elastic-joint simulator (eqs. 34-40 with the disturbances d1, d2).

One :class:`JointSimulator` simulates ``n`` independent joints, each with its own
parameters, sampled at ``T = CommonParams.dt`` with a zero-order-hold torque.
The ROS node (:mod:`joint_sim.node`) and the offline tests and runners drive the same class.

Integration scheme
------------------
Per joint, the state is ``x = [theta_m, omega_m, theta_l, omega_l, z]`` (z: the LuGre
bristle state). With ``F_fric = sigma0 z + sigma1 z'`` and ``z' = omega_m - a z``,
``a = sigma0 |omega_m| / g(omega_m)``, the plant of eqs. 34-38 is

    x' = A x + B_m (u + f_m) + B_l f_l + B_z r_z

where ``A`` is the linear part of eqs. 34-35 plus LuGre's presliding terms (the bristle
spring ``-sigma0 z`` and ``-sigma1 omega_m`` on the motor, ``z' = omega_m``;
:func:`plant_matrices`) and the nonlinear inputs are

    f_m = d_fm(t) + (kj theta_t + dj theta_t') / N + sigma1 a z     (the rest of d1)
    f_l = d_fl(theta_l) - (kj theta_t + dj theta_t')               (d2)
    r_z = -a z                                                     (bristle relaxation)

Each sample period (ZOH torque ``u``) is split into ``substeps`` substeps of
``h = T / substeps``. On each, the linear part is integrated exactly and the nonlinear
inputs by the second-order exponential Runge-Kutta scheme ETD2RK (Cox and Matthews, 2002):

1. ``w0 = (f_m, f_l, r_z)(x0, t)``; predictor ``x* = Phi x0 + Gamma0 (u + w0)``;
2. the bristles: ``z1`` = the exact solution of ``z' = v - a(v) z`` with ``v`` held at the
   predicted midpoint ``(omega_m0 + omega_m*) / 2`` (exponential midpoint rule);
3. ``w1 = w(x*, z1, t + h)``; corrector ``x1 = x* + (Gamma1 / h) (w1 - w0)`` (exact for
   inputs linear in time over the substep), ``z`` is set to ``z1``.

``Phi``, ``Gamma0``, ``Gamma1`` come from one matrix exponential per joint
(:func:`joint_sim.integration.discretize`). Putting the presliding spring (a 274 rad/s motor
mode) into the exact part halves the error of treating it explicitly; the stiff part,
``a`` up to 1.6e4 1/s at the trajectory's top motor speed of 40 rad/s, is handled by the
exact bristle update (:func:`joint_sim.physics.lugre_z_update`), stable for any substep.

Measured on the paper's scenario in closed loop (``test_plant.py``): the error against a
128-substep reference falls 4x per halving of ``h`` (second order); the default 4
substeps are within 0.7 % of a motor count and 0.1 % of a load count.

The loop runs on plain Python floats, one joint at a time (numpy calls on arrays of a few
elements cost about a microsecond each, more than the arithmetic they would replace).
Runs are deterministic: the same configuration, seed and torques give bit-identical
outputs. Encoder readings are ``round(theta * counts_per_rev / 2 pi)`` counts (nearest,
ties to even) times ``2 pi / counts_per_rev``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from hilc_core.config import ConfigError
from hilc_core.models import state_space
from hilc_core.params import CommonParams
from hilc_core.types import FloatArray, IntArray

from .integration import discretize
from .params import SimParams

#: State of one joint: (theta_m, omega_m, theta_l, omega_l, z).
_JointState = tuple[float, float, float, float, float]
_Kernel = Callable[[float, float, float, float, float, float, float], _JointState]


@dataclass(frozen=True, slots=True)
class Reading:
    """What the sensors (and, in simulation only, the ground truth) show at one sample.

    Attributes
    ----------
    t
        Simulation time t_k = k T [s].
    motor, load
        Encoder readings [rad], whole counts times ``2 pi / counts_per_rev``, (n_joints,).
    true_motor, true_load
        True angles theta_m, theta_l [rad], (n_joints,).
    true_motor_velocity, true_load_velocity
        True velocities [rad/s], (n_joints,).
    """

    t: float
    motor: FloatArray
    load: FloatArray
    true_motor: FloatArray
    true_load: FloatArray
    true_motor_velocity: FloatArray
    true_load_velocity: FloatArray


@dataclass(frozen=True, slots=True)
class PlantState:
    """The full simulation state at one instant; arrays (n_joints,).

    Attributes
    ----------
    t
        Simulation time [s].
    theta_m, omega_m
        Motor angle [rad] and velocity [rad/s].
    theta_l, omega_l
        Load angle [rad] and velocity [rad/s].
    z
        LuGre bristle state [rad].
    """

    t: float
    theta_m: FloatArray
    omega_m: FloatArray
    theta_l: FloatArray
    omega_l: FloatArray
    z: FloatArray


@dataclass(frozen=True)
class TrialResult:
    """An open-loop trial: the readings seen before each torque was applied.

    Attributes
    ----------
    t
        Sample times t_0 .. t_{N-1} [s], (n_samples,).
    motor, load
        Encoder readings [rad], (n_joints, n_samples).
    motor_counts, load_counts
        Encoder readings [counts], (n_joints, n_samples) int64.
    true_motor, true_load
        True angles [rad], (n_joints, n_samples).
    true_motor_velocity, true_load_velocity
        True velocities [rad/s], (n_joints, n_samples).
    torque
        Torque applied over [t_k, t_k+1) after saturation [N m], (n_joints, n_samples).
    final
        The reading at t_N, after the last torque.
    """

    t: FloatArray
    motor: FloatArray
    load: FloatArray
    motor_counts: IntArray
    load_counts: IntArray
    true_motor: FloatArray
    true_load: FloatArray
    true_motor_velocity: FloatArray
    true_load_velocity: FloatArray
    torque: FloatArray
    final: Reading


def plant_matrices(sim: SimParams, j: int) -> tuple[FloatArray, FloatArray]:
    """The linear part the integrator propagates exactly, with the bristle state appended.

    State ``[theta_m, omega_m, theta_l, omega_l, z]``; inputs ``[f_m, f_l, r_z]``: a motor
    torque [N m], a load torque [N m] and a bristle rate [rad/s]. Besides eqs. 34-35 the
    linear part holds LuGre's presliding terms, ``-sigma0 z - sigma1 omega_m`` in the motor
    torque and ``z' = omega_m``; the nonlinear remainder is ``r_z = -a z``
    (``a = sigma0 |omega_m| / g(omega_m)``) and ``+sigma1 a z`` in ``f_m``. Without
    friction ``sigma0 = sigma1 = 0`` and ``z`` stays 0.

    Returns
    -------
    tuple[ndarray, ndarray]
        ``A`` (5, 5) and ``B`` (5, 3).
    """
    plant = sim.plant
    linear = state_space(plant, j)  # the one joint model of eqs. 34-40: inputs [u, d2]
    A4, B4 = np.asarray(linear.A), np.asarray(linear.B)
    fr = sim.friction
    s0, s1 = (fr.sigma0[j], fr.sigma1[j]) if fr.enabled else (0.0, 0.0)
    jm = plant.jm[j]
    A = np.zeros((5, 5))
    A[:4, :4] = A4
    A[1, 1] -= s1 / jm
    A[1, 4] = -s0 / jm
    A[4, 1] = 1.0
    B = np.zeros((5, 3))
    B[:4, 0] = B4[:, 0]  # u, and d1, which enters like u (eq. 34)
    B[:4, 1] = B4[:, 1]  # d2
    B[4, 2] = 1.0
    return A, B


def _make_kernel(sim: SimParams, j: int, dt: float) -> _Kernel:
    """Build the one-sample integrator of joint ``j`` (constants bound in a closure).

    See the module docstring for the scheme. The nonlinear inputs (eqs. 34-38) are
    evaluated inline, twice per substep, on plain floats.
    """
    plant = sim.plant
    substeps = sim.substeps
    h = dt / substeps
    A, B = plant_matrices(sim, j)
    d = discretize(A, B, h)
    P, G, H = d.phi.tolist(), d.gamma0.tolist(), d.gamma1_over_h.tolist()
    # rows 0-3 only: z is advanced by its own exact update, not by the linear flow
    (p00, p01, p02, p03, p04), (p10, p11, p12, p13, p14) = P[0], P[1]
    (p20, p21, p22, p23, p24), (p30, p31, p32, p33, p34) = P[2], P[3]
    (g0m, g0l, g0r), (g1m, g1l, g1r), (g2m, g2l, g2r), (g3m, g3l, g3r) = G[:4]
    (h0m, h0l, h0r), (h1m, h1l, h1r), (h2m, h2l, h2r), (h3m, h3l, h3r) = H[:4]

    inv_n = 1.0 / plant.gear_ratio[j]
    kj, dj = plant.kj[j], plant.dj[j]

    te = sim.transmission_error
    te_on = te.enabled and te.amplitude[j] != 0.0
    te_k = kj * te.amplitude[j]  # kj A [N m]
    te_d = 2.0 * dj * te.amplitude[j]  # 2 dj A [N m s]
    te_phase = te.phase[j]

    fr = sim.friction
    fr_on = fr.enabled
    fc, dfs = fr.fc[j], fr.fs[j] - fr.fc[j]
    inv_vs = 1.0 / fr.vs[j]
    s0, s1 = fr.sigma0[j], fr.sigma1[j]

    md = sim.motor_disturbance
    md_on = md.enabled and md.amplitude[j] != 0.0
    md_amp, md_w, md_t0 = md.amplitude[j], 2.0 * math.pi * md.frequency[j], md.start_time[j]

    sr = sim.spring_rig
    sr_on = sr.enabled
    sr_c, sr_k, sr_peak = sr.contact_angle[j], sr.stiffness[j], sr.peak_torque[j]

    sin, cos, exp, expm1 = math.sin, math.cos, math.exp, math.expm1
    steps = range(substeps)

    def advance(
        qm: float, wm: float, ql: float, wl: float, z: float, u: float, t0: float
    ) -> _JointState:
        """Integrate one sample period from time t0 [s] with the torque u [N m] held."""
        for i in steps:
            t = t0 + i * h
            # -- nonlinear inputs at the substep start: f_m, f_l [N m], r_z [rad/s]
            fm0 = fl0 = r0 = 0.0
            if te_on:  # kj theta_t + dj theta_t' enters d1 (/N) and d2 (-)
                arg = 2.0 * qm + te_phase
                tq = te_k * sin(arg) + te_d * cos(arg) * wm
                fm0 = tq * inv_n
                fl0 = -tq
            if fr_on:  # bristle relaxation -a z, a = sigma0 |v| / g(v)
                rr = wm * inv_vs
                r0 = -s0 * abs(wm) * z / (fc + dfs * exp(-rr * rr))
                fm0 -= s1 * r0
            if md_on and t >= md_t0:
                fm0 += md_amp * sin(md_w * (t - md_t0))
            if sr_on and ql >= sr_c:
                fl0 -= min(sr_k * (ql - sr_c), sr_peak)
            w0 = u + fm0
            # -- predictor: inputs held at their start values
            pqm = p00 * qm + p01 * wm + p02 * ql + p03 * wl + p04 * z
            pqm += g0m * w0 + g0l * fl0 + g0r * r0
            pwm = p10 * qm + p11 * wm + p12 * ql + p13 * wl + p14 * z
            pwm += g1m * w0 + g1l * fl0 + g1r * r0
            pql = p20 * qm + p21 * wm + p22 * ql + p23 * wl + p24 * z
            pql += g2m * w0 + g2l * fl0 + g2r * r0
            pwl = p30 * qm + p31 * wm + p32 * ql + p33 * wl + p34 * z
            pwl += g3m * w0 + g3l * fl0 + g3r * r0
            # -- nonlinear inputs at the substep end, at the predicted state
            fm1 = fl1 = r1 = 0.0
            if te_on:
                arg = 2.0 * pqm + te_phase
                tq = te_k * sin(arg) + te_d * cos(arg) * pwm
                fm1 = tq * inv_n
                fl1 = -tq
            if fr_on:
                # bristles: exact update with omega_m held at the predicted midpoint
                v = 0.5 * (wm + pwm)
                rr = v * inv_vs
                am = s0 * abs(v) / (fc + dfs * exp(-rr * rr))
                x = -am * h
                z += h * (v - am * z) * (expm1(x) / x if x != 0.0 else 1.0)
                rr = pwm * inv_vs
                r1 = -s0 * abs(pwm) * z / (fc + dfs * exp(-rr * rr))
                fm1 -= s1 * r1
            if md_on and t + h >= md_t0:
                fm1 += md_amp * sin(md_w * (t + h - md_t0))
            if sr_on and pql >= sr_c:
                fl1 -= min(sr_k * (pql - sr_c), sr_peak)
            # -- corrector: inputs linear in time over the substep
            em = fm1 - fm0
            el = fl1 - fl0
            er = r1 - r0
            qm = pqm + h0m * em + h0l * el + h0r * er
            wm = pwm + h1m * em + h1l * el + h1r * er
            ql = pql + h2m * em + h2l * el + h2r * er
            wl = pwl + h3m * em + h3l * el + h3r * er
        return qm, wm, ql, wl, z

    return advance


class JointSimulator:
    """Nonlinear simulator of ``n`` independent elastic joints with quantized encoders.

    Parameters
    ----------
    common
        Shared configuration: joint names (their number sets ``n_joints``) and the sample
        time T [s]. Its ``model`` (the *nominal* model) is not used: the plant's true
        parameters are ``sim.plant``.
    sim
        Simulator configuration. Single-entry per-joint lists are broadcast.

    Raises
    ------
    ConfigError
        If a per-joint list has the wrong length.

    Notes
    -----
    The state starts at rest (:meth:`reset`). :meth:`step` applies a torque over
    ``[t_k, t_k+1)`` and returns the reading at ``t_k+1``.
    """

    def __init__(self, common: CommonParams, sim: SimParams) -> None:
        self.common = common
        self.n_joints = common.n_joints
        self.sim = sim.for_joints(self.n_joints)
        self.dt = common.dt
        s = self.sim
        self._kernels = [_make_kernel(s, j, self.dt) for j in range(self.n_joints)]
        self._limit = [float(v) for v in s.torque_limit]
        two_pi = 2.0 * math.pi
        self._qm_count = [two_pi / c for c in s.encoders.motor_counts_per_rev]
        self._ql_count = [two_pi / c for c in s.encoders.load_counts_per_rev]
        self._qm_per_rad = [c / two_pi for c in s.encoders.motor_counts_per_rev]
        self._ql_per_rad = [c / two_pi for c in s.encoders.load_counts_per_rev]
        self._noise_on = s.noise.enabled
        self._noise_std = np.array(list(s.noise.motor_std) + list(s.noise.load_std))
        self._rng = np.random.default_rng(s.seed)
        self._states: list[_JointState] = []
        self._k = 0
        self._reading: Reading
        self.reset(seed=s.seed)

    # ------------------------------------------------------------------ state
    @property
    def t(self) -> float:
        """Current simulation time t_k = k T [s]."""
        return self._k * self.dt

    @property
    def sample_index(self) -> int:
        """Current sample index k (samples since the last :meth:`reset`)."""
        return self._k

    @property
    def reading(self) -> Reading:
        """The reading at the current time (the last one returned)."""
        return self._reading

    @property
    def state(self) -> PlantState:
        """The true state at the current time."""
        cols = list(zip(*self._states, strict=True))
        return PlantState(
            self.t,
            np.array(cols[0]),
            np.array(cols[1]),
            np.array(cols[2]),
            np.array(cols[3]),
            np.array(cols[4]),
        )

    def friction_torque(self) -> FloatArray:
        """The LuGre friction torque ``sigma0 z + sigma1 z'`` at the current state [N m]."""
        fr = self.sim.friction
        out = np.zeros(self.n_joints)
        if not fr.enabled:
            return out
        for j, (_qm, wm, _ql, _wl, z) in enumerate(self._states):
            r = wm / fr.vs[j]
            g = fr.fc[j] + (fr.fs[j] - fr.fc[j]) * math.exp(-r * r)
            zdot = wm - fr.sigma0[j] * abs(wm) * z / g
            out[j] = fr.sigma0[j] * z + fr.sigma1[j] * zdot
        return out

    def transmission_error(self) -> FloatArray:
        """``theta_t = A sin(2 theta_m + phi)`` at the current state [rad] (0 if disabled)."""
        te = self.sim.transmission_error
        if not te.enabled:
            return np.zeros(self.n_joints)
        return np.array(
            [
                te.amplitude[j] * math.sin(2.0 * s[0] + te.phase[j])
                for j, s in enumerate(self._states)
            ]
        )

    # ------------------------------------------------------------------ API
    def reset(
        self, seed: int | None = None, *, load_angle: Sequence[float] | None = None
    ) -> Reading:
        """Put every joint at rest and the time at 0; return the reading at t_0.

        At rest: ``theta_m = 0``, ``theta_l = -theta_t(0)`` (the spring is relaxed),
        velocities 0, ``z = 0``. With ``load_angle``: ``theta_m = N load_angle``,
        ``theta_l = theta_m / N - theta_t(theta_m)`` (relaxed there too).

        Parameters
        ----------
        seed
            Reseed the noise generator; None keeps its sequence going, so that trials
            after a reset see fresh (but reproducible) noise.
        load_angle
            The load angle of each joint at rest [rad], (n_joints,); None: 0 as above.

        Raises
        ------
        ValueError
            If ``load_angle`` is not ``n_joints`` finite numbers.
        """
        if load_angle is not None:
            angles = [float(a) for a in load_angle]
            if len(angles) != self.n_joints or not all(math.isfinite(a) for a in angles):
                raise ValueError(
                    f"load_angle: expected {self.n_joints} finite number(s) [rad], got "
                    f"{list(load_angle)!r}"
                )
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        te = self.sim.transmission_error
        self._states = []
        for j in range(self.n_joints):
            if load_angle is None:
                theta_t0 = te.amplitude[j] * math.sin(te.phase[j]) if te.enabled else 0.0
                self._states.append((0.0, 0.0, -theta_t0, 0.0, 0.0))
                continue
            n = self.sim.plant.gear_ratio[j]
            qm = n * angles[j]
            theta_t = te.amplitude[j] * math.sin(2.0 * qm + te.phase[j]) if te.enabled else 0.0
            self._states.append((qm, 0.0, qm / n - theta_t, 0.0, 0.0))
        self._k = 0
        self._reading = self._to_reading(self._read_flat())
        return self._reading

    def check_torque(self, torque: object) -> list[float]:
        """Validate a torque command and saturate it; return plain floats [N m].

        Raises
        ------
        ValueError
            If ``torque`` is not ``n_joints`` finite numbers.
        """
        if (
            isinstance(torque, np.ndarray)
            and torque.dtype == np.float64
            and torque.shape == (self.n_joints,)
        ):
            out: list[float] = torque.tolist()
        elif isinstance(torque, list) and len(torque) == self.n_joints:
            try:
                out = [float(v) for v in torque]
            except (TypeError, ValueError):
                raise ValueError(
                    f"torque: expected {self.n_joints} number(s) [N m], got {torque!r}"
                ) from None
        else:
            try:
                values = np.asarray(torque, dtype=float)
            except (TypeError, ValueError):
                raise ValueError(
                    f"torque: expected {self.n_joints} number(s) [N m], got {torque!r}"
                ) from None
            if values.shape != (self.n_joints,):
                raise ValueError(
                    f"torque: expected {self.n_joints} value(s), one per joint, got shape "
                    f"{values.shape}"
                )
            out = values.tolist()
        for j, v in enumerate(out):
            if not math.isfinite(v):
                raise ValueError(f"torque[{j}]: expected a finite number [N m], got {v!r}")
            lim = self._limit[j]
            if v > lim:
                out[j] = lim
            elif v < -lim:
                out[j] = -lim
        return out

    def step(self, torque: FloatArray | Sequence[float]) -> Reading:
        """Apply ``torque`` [N m] (n_joints,) over ``[t_k, t_k+1)``; return the reading at t_k+1.

        The torque is held constant (ZOH) and saturated at ``torque_limit``.

        Raises
        ------
        ValueError
            If the torque is not ``n_joints`` finite numbers.
        """
        self._advance(self.check_torque(torque))
        self._reading = self._to_reading(self._read_flat())
        return self._reading

    def simulate(
        self,
        torques: FloatArray,
        *,
        reset: bool = True,
        seed: int | None = None,
    ) -> TrialResult:
        """Open-loop trial: apply ``torques[:, k]`` over ``[t_k, t_k+1)`` for every k.

        Gives exactly (bit for bit) what :meth:`step` gives for the same torques.

        Parameters
        ----------
        torques
            (n_joints, n_samples) [N m].
        reset
            Start from rest at t = 0 (:meth:`reset`); otherwise from the current state.
        seed
            Passed to :meth:`reset`.

        Returns
        -------
        TrialResult
            Readings at t_0 .. t_{N-1}, each the one seen before its torque is applied,
            and the final reading at t_N.

        Raises
        ------
        ValueError
            If ``torques`` has the wrong shape or a value that is not finite.
        """
        u = np.asarray(torques, dtype=float)
        n = self.n_joints
        if u.ndim != 2 or u.shape[0] != n:
            raise ValueError(f"torques: expected shape ({n}, n_samples), got {u.shape}")
        bad = np.argwhere(~np.isfinite(u))
        if bad.size:
            j, k = (int(i) for i in bad[0])
            raise ValueError(f"torques[{j}, {k}]: expected a finite number [N m], got {u[j, k]}")
        limit = np.array(self._limit)[:, None]
        u = np.clip(u, -limit, limit)
        if reset:
            self.reset(seed)
        n_samples = u.shape[1]
        start = self._reading
        rows = [self._flat_of(start)]
        for column in u.T.tolist():
            self._advance(column)
            rows.append(self._read_flat())
        data = np.array(rows).reshape(n_samples + 1, 6, n).transpose(1, 2, 0)
        self._reading = self._to_reading(rows[-1])
        k0 = self._k - n_samples
        t = np.arange(k0, k0 + n_samples) * self.dt
        motor, load = data[0, :, :-1], data[1, :, :-1]
        return TrialResult(
            t=t,
            motor=motor,
            load=load,
            motor_counts=np.rint(motor * np.array(self._qm_per_rad)[:, None]).astype(np.int64),
            load_counts=np.rint(load * np.array(self._ql_per_rad)[:, None]).astype(np.int64),
            true_motor=data[2, :, :-1],
            true_load=data[3, :, :-1],
            true_motor_velocity=data[4, :, :-1],
            true_load_velocity=data[5, :, :-1],
            torque=u,
            final=self._reading,
        )

    def counts(self, reading: Reading) -> tuple[IntArray, IntArray]:
        """The encoder readings of ``reading`` in whole counts: (motor, load), int64."""
        return (
            np.rint(reading.motor * np.array(self._qm_per_rad)).astype(np.int64),
            np.rint(reading.load * np.array(self._ql_per_rad)).astype(np.int64),
        )

    # ------------------------------------------------------------------ internals
    def _advance(self, torque: list[float]) -> None:
        t0 = self._k * self.dt
        states = self._states
        for j, kernel in enumerate(self._kernels):
            qm, wm, ql, wl, z = states[j]
            states[j] = kernel(qm, wm, ql, wl, z, torque[j], t0)
        self._k += 1

    def _read_flat(self) -> list[float]:
        """The reading at the current state as 6 n floats: motor, load [rad, quantized],
        true motor, true load [rad], true velocities [rad/s]; draws the noise if enabled."""
        states = self._states
        n = self.n_joints
        qm = [s[0] for s in states]
        ql = [s[2] for s in states]
        mq, lq = qm, ql
        if self._noise_on:
            e = (self._rng.standard_normal(2 * n) * self._noise_std).tolist()
            mq = [qm[j] + e[j] for j in range(n)]
            lq = [ql[j] + e[n + j] for j in range(n)]
        # whole counts (round to nearest), converted back to rad
        qc, qr, lc, lr = self._qm_count, self._qm_per_rad, self._ql_count, self._ql_per_rad
        flat = [round(mq[j] * qr[j]) * qc[j] for j in range(n)]
        flat += [round(lq[j] * lr[j]) * lc[j] for j in range(n)]
        flat += qm
        flat += ql
        flat += [s[1] for s in states]
        flat += [s[3] for s in states]
        return flat

    @staticmethod
    def _flat_of(r: Reading) -> list[float]:
        out: list[float] = []
        for a in (
            r.motor,
            r.load,
            r.true_motor,
            r.true_load,
            r.true_motor_velocity,
            r.true_load_velocity,
        ):
            out += a.tolist()
        return out

    def _to_reading(self, flat: list[float]) -> Reading:
        n = self.n_joints
        a = np.array(flat)
        return Reading(
            self._k * self.dt,
            a[0:n],
            a[n : 2 * n],
            a[2 * n : 3 * n],
            a[3 * n : 4 * n],
            a[4 * n : 5 * n],
            a[5 * n :],
        )


__all__ = [
    "ConfigError",
    "JointSimulator",
    "PlantState",
    "Reading",
    "TrialResult",
    "plant_matrices",
]
