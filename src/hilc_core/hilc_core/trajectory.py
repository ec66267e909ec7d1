"""Fourth-order (snap-limited) point-to-point trajectories, sampled exactly.

A move of signed distance ``x`` is the symmetric fifteen-segment profile of Lambrechts,
Boerlage and Steinbuch [1]_: the snap (fourth derivative of position) takes only the
values ``+d``, ``0`` and ``-d``, and the segment durations are set by four time
parameters,

======  ==============================================================
t_d     constant-snap segment (8 of them)
t_j     constant-jerk segment (4 of them)
t_a     constant-acceleration segment (2 of them)
t_v     constant-velocity segment (1)
======  ==============================================================

in the order (snap signs for a positive move)::

    +d  0  -d  0  -d  0  +d  0  -d  0  +d  0  +d  0  -d
    td  tj td  ta td  tj td  tv td  tj td  ta td  tj td

so that the move lasts ``8 t_d + 4 t_j + 2 t_a + t_v`` and reaches

* peak jerk          ``J = d t_d``,
* peak acceleration  ``A = d t_d (t_d + t_j)``,
* peak velocity      ``V = A (2 t_d + t_j + t_a)``,
* distance           ``X = V (4 t_d + 2 t_j + t_a + t_v)``.

:func:`plan_move` chooses the four parameters one after the other, each as large as the
bounds on velocity, acceleration, jerk, snap and distance allow (the later ones still
zero), which is the algorithm of [1]_. In discrete time (sample time ``T``)
each parameter is rounded *up* to a whole number of samples and the snap level is then
reduced, so that the bounds still hold with the longer segment; after the last one
(``t_v``) the snap level is set so that the distance is reached exactly.

Every switching instant is then a multiple of ``T`` and the snap is constant between
samples, so :func:`compose` evaluates position, velocity, acceleration and jerk at the
samples by exact polynomial integration of the piecewise-constant snap: no numerical
integration, no drift. :func:`plan` composes the moves of a
:class:`~hilc_core.params.TrajectoryParams` (start times, signed distances, dwells in
between) into the desired load trajectory of one trial.

References
----------
.. [1] P. Lambrechts, M. Boerlage and M. Steinbuch, "Trajectory planning and feedforward
   design for electromechanical motion systems", Control Engineering Practice 13(2),
   pp. 145-157, 2005. doi:10.1016/j.conengprac.2004.02.010
"""

from __future__ import annotations

import functools
import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.polynomial import polynomial as npp
from numpy.typing import ArrayLike, NDArray
from scipy import interpolate

from .config import ConfigError
from .inversion import UNIT_CIRCLE_TOL, RationalFilter
from .params import CommonParams, TrajectoryParams
from .qfilter import ZeroPhaseLowPass
from .types import FloatArray

#: Snap sign of each of the fifteen segments of a positive move.
SNAP_PATTERN: tuple[int, ...] = (1, 0, -1, 0, -1, 0, 1, 0, -1, 0, 1, 0, 1, 0, -1)
#: Which time parameter (0: t_d, 1: t_j, 2: t_a, 3: t_v) sets each segment's duration.
SEGMENT_PARAMETER: tuple[int, ...] = (0, 1, 0, 2, 0, 1, 0, 3, 0, 1, 0, 2, 0, 1, 0)

# A computed duration within this many samples (relative, at least 1e-9 samples) above a
# whole number of samples is rounding error, not a reason for one more sample: 0.05 s is
# 50 samples of 1 ms even when it is computed as 0.05000000000000001 s.
_ROUNDING_TOLERANCE = 1e-9
# The final snap level (set for the exact distance) may exceed the previous one by this
# relative amount (floating-point roundoff) before t_v is given one more sample.
_SNAP_TOLERANCE = 1e-13


@dataclass(frozen=True)
class Limits:
    """Bounds on the derivatives of a move (all positive).

    Attributes
    ----------
    velocity : float
        Velocity bound v [rad/s].
    acceleration : float
        Acceleration bound a [rad/s^2].
    jerk : float
        Jerk bound j [rad/s^3].
    snap : float
        Snap bound d [rad/s^4] (the derivative of jerk).
    """

    velocity: float
    acceleration: float
    jerk: float
    snap: float

    def __post_init__(self) -> None:
        for name in ("velocity", "acceleration", "jerk", "snap"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ConfigError(f"limits.{name}: expected a finite value > 0, got {value!r}")

    @classmethod
    def from_params(cls, params: TrajectoryParams) -> Limits:
        """The bounds of a trajectory configuration (``max_velocity`` ... ``max_snap``)."""
        return cls(
            velocity=params.max_velocity,
            acceleration=params.max_acceleration,
            jerk=params.max_jerk,
            snap=params.max_snap,
        )


@dataclass(frozen=True)
class MoveTiming:
    """Timing of one fourth-order move, after [1]_ (see the module docstring).

    Attributes
    ----------
    t_snap : float
        Duration t_d of each of the 8 constant-snap segments [s].
    t_jerk : float
        Duration t_j of each of the 4 constant-jerk segments [s].
    t_acc : float
        Duration t_a of each of the 2 constant-acceleration segments [s].
    t_vel : float
        Duration t_v of the constant-velocity segment [s].
    snap : float
        Snap level d' >= 0 actually used [rad/s^4]: the bound d in continuous time, at
        most d in discrete time.
    distance : float
        Signed distance of the move [rad]; the snap of the first segment has its sign.
    """

    t_snap: float
    t_jerk: float
    t_acc: float
    t_vel: float
    snap: float
    distance: float

    @property
    def duration(self) -> float:
        """Length of the move, ``8 t_d + 4 t_j + 2 t_a + t_v`` [s]."""
        return 8.0 * self.t_snap + 4.0 * self.t_jerk + 2.0 * self.t_acc + self.t_vel

    @property
    def peak_jerk(self) -> float:
        """Largest |jerk| of the move, ``d' t_d`` [rad/s^3]."""
        return _gains(self.times)[0] * self.snap

    @property
    def peak_acceleration(self) -> float:
        """Largest |acceleration|, ``d' t_d (t_d + t_j)`` [rad/s^2]."""
        return _gains(self.times)[1] * self.snap

    @property
    def peak_velocity(self) -> float:
        """Largest |velocity|, ``d' t_d (t_d + t_j)(2 t_d + t_j + t_a)`` [rad/s]."""
        return _gains(self.times)[2] * self.snap

    @property
    def times(self) -> tuple[float, float, float, float]:
        """``(t_d, t_j, t_a, t_v)`` [s]."""
        return (self.t_snap, self.t_jerk, self.t_acc, self.t_vel)

    def segments(self) -> tuple[FloatArray, FloatArray]:
        """Durations [s] and signed snap values [rad/s^4] of the fifteen segments."""
        times = self.times
        durations = np.array([times[i] for i in SEGMENT_PARAMETER], dtype=float)
        snaps = math.copysign(self.snap, self.distance) * np.array(SNAP_PATTERN, dtype=float)
        return durations, snaps


@dataclass(frozen=True, eq=False)
class Trajectory:
    """A sampled trajectory: 1-D arrays over the samples ``t_k = k T``, ``k = 0..n-1``.

    The snap at sample k holds on ``[t_k, t_{k+1})``; position, velocity, acceleration
    and jerk are the exact values at ``t_k``. The arrays are read-only.

    Attributes
    ----------
    t : ndarray
        Sample instants [s].
    position, velocity, acceleration, jerk, snap : ndarray
        Desired load position [rad] and its derivatives [rad/s, rad/s^2, rad/s^3,
        rad/s^4].
    dt : float
        Sample time T [s].
    moves : tuple of MoveTiming
        Timing of each move.
    move_starts : tuple of float
        Start of each move, on the sample grid [s].
    """

    t: FloatArray
    position: FloatArray
    velocity: FloatArray
    acceleration: FloatArray
    jerk: FloatArray
    snap: FloatArray
    dt: float
    moves: tuple[MoveTiming, ...] = ()
    move_starts: tuple[float, ...] = ()

    @property
    def n_samples(self) -> int:
        """Number of samples."""
        return int(self.t.shape[-1])

    @property
    def move_ends(self) -> tuple[float, ...]:
        """End of each move [s]."""
        return tuple(s + m.duration for s, m in zip(self.move_starts, self.moves, strict=True))

    def derivatives(self) -> FloatArray:
        """Position and its four derivatives stacked, shape ``(5, n_samples)``."""
        return np.stack([self.position, self.velocity, self.acceleration, self.jerk, self.snap])


def _linear(value: float | None) -> FloatArray:
    """A time parameter as a polynomial in the unknown u: the constant, or u itself."""
    return np.array([0.0, 1.0]) if value is None else np.array([value, 0.0])


def _gain_polynomials(
    times: Sequence[float | None],
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Peak jerk, acceleration, velocity and the distance per unit snap, as polynomials.

    ``times`` are ``(t_d, t_j, t_a, t_v)``; the one given as None is the unknown u. The
    results are ascending coefficient arrays in u, all coefficients non-negative.
    """
    td, tj, ta, tv = (_linear(t) for t in times)
    g_jerk = td
    g_acc = np.asarray(npp.polymul(g_jerk, td + tj), dtype=np.float64)
    g_vel = np.asarray(npp.polymul(g_acc, 2.0 * td + tj + ta), dtype=np.float64)
    g_dist = np.asarray(npp.polymul(g_vel, 4.0 * td + 2.0 * tj + ta + tv), dtype=np.float64)
    return g_jerk, g_acc, g_vel, g_dist


def _gains(times: Sequence[float]) -> tuple[float, float, float, float]:
    """Peak jerk, acceleration, velocity and distance per unit snap [s, s^2, s^3, s^4]."""
    td, tj, ta, tv = times
    g_jerk = td
    g_acc = g_jerk * (td + tj)
    g_vel = g_acc * (2.0 * td + tj + ta)
    return g_jerk, g_acc, g_vel, g_vel * (4.0 * td + 2.0 * tj + ta + tv)


def _largest_feasible(g: FloatArray, target: float) -> float:
    """Largest u >= 0 with ``g(u) <= target``, for g with non-negative coefficients.

    Such a g is increasing and convex on u >= 0, so Newton's method started above the
    root decreases monotonically onto it. Returns inf when g does not depend on u.
    """
    higher = [(k, float(c)) for k, c in enumerate(g) if k > 0 and c > 0.0]
    if not higher:
        return math.inf  # a bound already met by the earlier parameters
    c0 = float(g[0])
    if c0 >= target:
        return 0.0
    # g(u0) >= c0 + c_k u0^k = target for every such k: u0 is at or above the root.
    u = min(float(((target - c0) / c) ** (1.0 / k)) for k, c in higher)
    dg = npp.polyder(g)
    for _ in range(200):
        excess = float(npp.polyval(u, g)) - target
        if excess <= 0.0:
            break
        u_next = u - excess / float(npp.polyval(u, dg))
        if not u_next < u:
            break
        u = u_next
    return u


def _ceil_samples(duration: float, dt: float) -> int:
    """``duration`` rounded up to whole samples, ignoring rounding error (see above)."""
    r = duration / dt
    return max(math.ceil(r - _ROUNDING_TOLERANCE * max(1.0, r)), 0)


def plan_move(distance: float, limits: Limits, dt: float = 0.0) -> MoveTiming:
    """Time parameters of a fourth-order move, after [1]_.

    For t_d, t_j, t_a, t_v in turn, the parameter is made as large as the bounds allow
    with the later parameters zero and the snap at its current level (initially the
    bound d): the profile may not exceed the jerk, acceleration or velocity bound, nor
    the distance. In discrete time the parameter is then rounded up to a whole number of
    samples and the snap level reduced to the largest value for which every bound still
    holds; after t_v it is set to ``|distance| / X`` per unit snap, so that the distance
    is reached exactly (it is no larger than before, because t_v was rounded up).

    Parameters
    ----------
    distance : float
        Signed distance [rad]; 0 gives an empty move.
    limits : Limits
        Bounds on velocity, acceleration, jerk and snap.
    dt : float, optional
        Sample time T [s]; 0 (the default) plans in continuous time, without rounding.

    Returns
    -------
    MoveTiming
        The time parameters [s], the snap level [rad/s^4] and the distance [rad].

    Raises
    ------
    ConfigError
        If the distance is not finite or the sample time is negative or not finite.

    Notes
    -----
    In continuous time this is the published algorithm. In discrete time it differs from
    the authors' reference implementation (``make4.m``, P. Lambrechts, 2004) in details
    that do not arise in the default scenario:

    * each parameter is the largest that *all* bounds allow at the current (already
      reduced) snap level, and the snap level is then reduced to the minimum over all
      bounds; ``make4`` instead tests the bounds one after the other (distance, then
      velocity, acceleration, jerk) and reduces the snap level from the one bound that
      set the parameter. The two agree in the great majority of cases; where they do
      not, this rule gives a move that is shorter, never longer, and it cannot exceed a
      bound that rounding up has made the binding one;
    * t_v is computed with the peak velocity actually reached, ``V = d' g_V``, rather
      than the bound v, so that the final snap level never exceeds the previous one;
    * durations within 1e-9 (relative) above a whole number of samples count as that
      number (rounding error, e.g. 0.05 s = 50.00000000000001 ms), where ``make4``
      rounds them up to one more sample;
    * the snap level is kept in double precision, so the distance is exact to roundoff;
      ``make4`` quantizes it to a number of decimals and adds position-correction
      increments for fixed-point motion controllers, which has no use here.
    """
    if not math.isfinite(distance):
        raise ConfigError(f"distance: expected a finite value [rad], got {distance!r}")
    if not (math.isfinite(dt) and dt >= 0.0):
        raise ConfigError(f"dt: expected a finite value >= 0 [s] (0: continuous), got {dt!r}")
    x = abs(distance)
    if x == 0.0:
        return MoveTiming(0.0, 0.0, 0.0, 0.0, 0.0, distance)
    bounds = (limits.jerk, limits.acceleration, limits.velocity, x)
    d = limits.snap
    times = [0.0, 0.0, 0.0, 0.0]
    for i in range(4):
        unknown: list[float | None] = [*times[:i], None, *times[i + 1 :]]
        u = min(
            _largest_feasible(g, b / d)
            for g, b in zip(_gain_polynomials(unknown), bounds, strict=True)
        )
        if dt == 0.0:
            # Continuous time: only clean up roundoff (a bound tight at u = 0).
            times[i] = 0.0 if i > 0 and u <= 1e-12 * times[0] else u
            continue
        n = _ceil_samples(u, dt)
        if i == 0:
            n = max(n, 1)
        times[i] = n * dt
        if i < 3:
            d = min(d, *(b / g for g, b in zip(_gains(times), bounds, strict=True)))
            continue
        # t_v: the snap level that reaches the distance exactly.
        d_exact = x / _gains(times)[3]
        while d_exact > d * (1.0 + _SNAP_TOLERANCE):  # t_v was rounded down
            n += 1
            times[3] = n * dt
            d_exact = x / _gains(times)[3]
        d = d_exact
    return MoveTiming(times[0], times[1], times[2], times[3], d, distance)


def _segment_samples(move: MoveTiming, dt: float) -> NDArray[np.int64]:
    """Length of each of the fifteen segments in samples; checks they are whole."""
    exact = np.array([move.times[i] for i in SEGMENT_PARAMETER]) / dt
    counts = np.rint(exact).astype(np.int64)
    if np.any(np.abs(exact - counts) > 1e-6):
        raise ConfigError(
            f"move timing: expected segment durations that are multiples of the sample "
            f"time {dt} s (plan_move with that sample time), got "
            f"t_d, t_j, t_a, t_v = {move.times} s"
        )
    return counts


def _sample_move(
    move: MoveTiming, start: int, n_samples: int, dt: float
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """Position, velocity, acceleration, jerk, snap of one move starting at sample ``start``."""
    T = dt
    counts = _segment_samples(move, T)
    _, snaps = move.segments()
    first = np.concatenate([[0], np.cumsum(counts)[:-1]])
    length = int(counts.sum())
    # State (position, velocity, acceleration, jerk) at the start of each segment.
    state = np.zeros((len(counts), 4))
    p = v = a = j = 0.0
    for k, (n, s) in enumerate(zip(counts, snaps, strict=True)):
        state[k] = (p, v, a, j)
        tau = float(n) * T
        p += tau * (v + tau * (a / 2.0 + tau * (j / 6.0 + tau * s / 24.0)))
        v += tau * (a + tau * (j / 2.0 + tau * s / 6.0))
        a += tau * (j + tau * s / 2.0)
        j += tau * s
    m = np.arange(n_samples) - start
    out = np.zeros((5, n_samples))
    inside = (m >= 0) & (m < length)
    seg = np.searchsorted(first, m[inside], side="right") - 1
    tau_k = (m[inside] - first[seg]) * T
    s_k = snaps[seg]
    p0, v0, a0, j0 = state[seg].T
    out[0, inside] = p0 + tau_k * (v0 + tau_k * (a0 / 2 + tau_k * (j0 / 6 + tau_k * s_k / 24)))
    out[1, inside] = v0 + tau_k * (a0 + tau_k * (j0 / 2 + tau_k * s_k / 6))
    out[2, inside] = a0 + tau_k * (j0 + tau_k * s_k / 2)
    out[3, inside] = j0 + tau_k * s_k
    out[4, inside] = s_k
    out[0, m >= length] = move.distance
    return out[0], out[1], out[2], out[3], out[4]


def compose(
    moves: Sequence[MoveTiming],
    start_samples: Sequence[int],
    n_samples: int,
    dt: float,
) -> Trajectory:
    """Moves with dwells in between, sampled exactly at ``t_k = k T``, ``k = 0..n-1``.

    The position starts at 0 rad; each move adds its distance, starting at sample
    ``start_samples[i]``. Between moves (and before the first, after the last) the
    trajectory is at rest.

    Parameters
    ----------
    moves : sequence of MoveTiming
        Timing of each move, planned with this ``dt``.
    start_samples : sequence of int
        Sample index at which each move starts, increasing.
    n_samples : int
        Number of samples of the trajectory.
    dt : float
        Sample time T [s].

    Returns
    -------
    Trajectory

    Raises
    ------
    ConfigError
        If a move starts before sample 0, moves overlap (a move starts before the previous
        one has ended), or a move has not ended by the last sample ``(n - 1) T``.
    """
    if not (math.isfinite(dt) and dt > 0.0):
        raise ConfigError(f"dt: expected a finite value > 0 [s], got {dt!r}")
    if n_samples < 1:
        raise ConfigError(f"n_samples: expected at least 1 sample, got {n_samples}")
    if len(moves) != len(start_samples):
        raise ConfigError(
            f"start_samples: expected {len(moves)} value(s), one per move, got {len(start_samples)}"
        )
    T = dt
    last = (n_samples - 1) * T
    previous_end = 0
    for i, (move, start) in enumerate(zip(moves, start_samples, strict=True)):
        end = start + int(_segment_samples(move, T).sum())
        what = f"move {i + 1} ({move.distance:+.6g} rad, {move.duration:.6g} s long)"
        if start < 0:
            raise ConfigError(
                f"trajectory.move_starts: expected {what} to start at or after 0 s, "
                f"got {start * T:.6g} s"
            )
        if i > 0 and start < previous_end:
            raise ConfigError(
                f"trajectory.move_starts: moves overlap: expected {what} to start at or "
                f"after {previous_end * T:.6g} s, when move {i} ends, got {start * T:.6g} s"
            )
        if end > n_samples - 1:
            raise ConfigError(
                f"trajectory: {what} starts at {start * T:.6g} s and ends at {end * T:.6g} s; "
                f"expected it to end by the last sample at {last:.6g} s of a trial of "
                f"{n_samples} samples ({n_samples * T:.6g} s): shorten the move or "
                f"lengthen the trial"
            )
        previous_end = end
    signals = np.zeros((5, n_samples))
    for move, start in zip(moves, start_samples, strict=True):
        signals += np.stack(_sample_move(move, start, n_samples, T))
    t = np.asarray(np.arange(n_samples) * T, dtype=np.float64)
    for array in (t, signals):
        array.setflags(write=False)
    return Trajectory(
        t=t,
        position=signals[0],
        velocity=signals[1],
        acceleration=signals[2],
        jerk=signals[3],
        snap=signals[4],
        dt=T,
        moves=tuple(moves),
        move_starts=tuple(s * T for s in start_samples),
    )


def plan(params: TrajectoryParams, dt: float) -> Trajectory:
    """The desired load trajectory of one trial (Fig. 4 of the reproduced paper).

    Each move of ``params`` is planned with :func:`plan_move` in discrete time and
    starts at the sample nearest its configured start time; the trial has
    ``n = round(duration / T)`` samples at ``t_k = k T``.

    Parameters
    ----------
    params : TrajectoryParams
        Trial length [s], move start times [s] and signed distances [rad], bounds.
    dt : float
        Sample time T [s].

    Returns
    -------
    Trajectory
        Position [rad] and its derivatives at the samples.

    Raises
    ------
    ConfigError
        If the sample time is not positive, moves overlap, or a move does not end
        before the trial ends (see :func:`compose`).

    Examples
    --------
    With the defaults each 0.8 rad move lasts 1.8 s (t_d = 50 ms, t_v = 1.4 s, every
    bound reached):

    >>> traj = plan(TrajectoryParams(), 0.001)
    >>> [round(e, 9) for e in traj.move_ends]
    [2.1, 4.2]
    """
    if not (math.isfinite(dt) and dt > 0.0):
        raise ConfigError(f"dt: expected a finite value > 0 [s], got {dt!r}")
    limits = Limits.from_params(params)
    n_samples = round(params.duration / dt)
    moves = [plan_move(x, limits, dt) for x in params.move_distances]
    starts = [round(s / dt) for s in params.move_starts]
    return compose(moves, starts, n_samples, dt)


def desired_load(params: TrajectoryParams, dt: float, n_joints: int) -> FloatArray:
    """The desired load position of every joint, shape ``(n_joints, n_samples)`` [rad].

    Every joint follows the same profile, :func:`plan` ``(params, dt).position``.
    """
    if n_joints < 1:
        raise ConfigError(f"n_joints: expected at least 1 joint, got {n_joints}")
    position = plan(params, dt).position
    return np.tile(position, (n_joints, 1))


# ---------------------------------------------------------------- user trajectories

#: Fewest samples a user's trajectory may have.
MIN_SAMPLES = 10
#: A pre-actuation larger than this fraction of the motor reference's range (or of 1 rad
#: for a reference at rest) counts: the reference does not start at rest.
PRE_ACTUATION_TOLERANCE = 1e-9
#: Remaining anticausal response, relative, that sets the length of a lead-in.
_LEAD_IN_FORGET = 1e-12
#: The part of the motor reference above Q's cutoff, as a fraction of its range, above
#: which :func:`prepare_reference` warns.
AMPLIFICATION_WARNING = 1e-3


class TrajectoryWarning(UserWarning):
    """A desired trajectory the learner accepts but cannot fully serve (see the message)."""


def reference_array(q_ld: ArrayLike, n_joints: int, what: str = "trajectory") -> FloatArray:
    """Validate a user's desired load trajectory into shape ``(n_joints, n_samples)`` [rad].

    Parameters
    ----------
    q_ld
        Desired load angles at the sample times ``t_k = k dt`` [rad]: shape
        ``(n_joints, n_samples)``, or ``(n_samples,)`` for every joint alike.
    n_joints
        Number of joints.
    what
        Its name in error messages.

    Raises
    ------
    ConfigError
        For a wrong shape, fewer than :data:`MIN_SAMPLES` samples, or a non-finite value
        (the message gives the joint and the first such sample).
    """
    x = np.array(q_ld, dtype=float)
    if x.ndim == 1:
        x = np.tile(x, (n_joints, 1))
    if x.ndim != 2 or x.shape[0] != n_joints:
        raise ConfigError(
            f"{what}: expected shape ({n_joints}, n_samples) (joints, samples) or "
            f"(n_samples,), got {x.shape}"
        )
    if x.shape[1] < MIN_SAMPLES:
        raise ConfigError(f"{what}: expected at least {MIN_SAMPLES} samples, got {x.shape[1]}")
    bad = np.argwhere(~np.isfinite(x))
    if len(bad):
        j, k = (int(v) for v in bad[0])
        raise ConfigError(
            f"{what}: expected finite angles, got {x[j, k]!r} at joint {j}, sample {k} "
            f"({len(bad)} non-finite value(s))"
        )
    x.setflags(write=False)
    return x


def resample(
    t: ArrayLike, positions: ArrayLike, dt: float, velocities: ArrayLike | None = None
) -> FloatArray:
    """Waypoints at arbitrary times resampled at ``t_k = t_0 + k dt`` [rad].

    A cubic Hermite spline through positions and velocities where velocities are given
    (a trajectory_msgs/JointTrajectory usually carries them), else a C2 cubic spline
    through the positions; the last sample is the last at or before the last waypoint.

    Parameters
    ----------
    t
        Waypoint times [s], strictly increasing, shape ``(m,)``, ``m >= 2``.
    positions
        Waypoint angles [rad], shape ``(n_joints, m)`` or ``(m,)``.
    dt
        Sample time [s].
    velocities
        Waypoint velocities [rad/s], the shape of ``positions``, or None.

    Returns
    -------
    ndarray
        Shape ``(n_joints, n_samples)`` (``(1, n)`` for 1-D positions).

    Raises
    ------
    ConfigError
        If the times are not strictly increasing and finite, or shapes disagree.
    """
    times = np.asarray(t, dtype=float)
    pos = np.atleast_2d(np.asarray(positions, dtype=float))
    if times.ndim != 1 or len(times) < 2 or not np.isfinite(times).all():
        raise ConfigError(f"trajectory times: expected at least 2 finite times, got {times!r}")
    if np.any(np.diff(times) <= 0.0):
        k = int(np.flatnonzero(np.diff(times) <= 0.0)[0])
        raise ConfigError(
            f"trajectory times: expected strictly increasing times, got {times[k]!r} then "
            f"{times[k + 1]!r} at waypoints {k} and {k + 1}"
        )
    if pos.shape[-1] != len(times):
        raise ConfigError(
            f"trajectory positions: expected {len(times)} waypoint(s) per joint, as many as "
            f"times, got shape {pos.shape}"
        )
    n = math.floor((times[-1] - times[0]) / dt * (1.0 + 1e-12)) + 1
    grid = times[0] + np.arange(n) * dt
    if velocities is None:
        spline: interpolate.CubicSpline | interpolate.CubicHermiteSpline = interpolate.CubicSpline(
            times, pos, axis=-1
        )
    else:
        vel = np.atleast_2d(np.asarray(velocities, dtype=float))
        if vel.shape != pos.shape:
            raise ConfigError(
                f"trajectory velocities: expected shape {pos.shape}, as positions, got {vel.shape}"
            )
        spline = interpolate.CubicHermiteSpline(times, pos, vel, axis=-1)
    return np.asarray(spline(np.minimum(grid, times[-1])), dtype=float)


def load_csv(path: str | Path, dt: float, joint_names: Sequence[str] | None = None) -> FloatArray:
    """A desired load trajectory from a CSV file, shape ``(n_joints, n_samples)`` [rad].

    One row per sample, one column per joint (angles [rad]). An optional header names the
    columns: a column named ``t`` or ``time`` holds sample times [s] (then the rows are
    resampled at ``dt`` by :func:`resample`), and with ``joint_names`` the joints' columns
    are picked by name. Without a time column the rows are taken at ``t_k = k dt``.

    Raises
    ------
    ConfigError
        If the file is missing or unreadable, a named joint has no column, or the values
        are not numbers.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(f"trajectory.csv_path: cannot read {str(path)!r}: {exc}") from exc
    rows = [line for line in text.splitlines() if line.strip() and not line.startswith("#")]
    if not rows:
        raise ConfigError(f"trajectory.csv_path: {str(path)!r} holds no rows")
    first = [cell.strip() for cell in rows[0].split(",")]
    header = None if all(_looks_number(c) for c in first) else first
    body = rows[1:] if header is not None else rows
    try:
        table = np.array([[float(c) for c in row.split(",")] for row in body], dtype=float)
    except ValueError as exc:
        raise ConfigError(f"trajectory.csv_path: {str(path)!r}: expected numbers: {exc}") from exc
    if table.ndim != 2 or table.shape[0] < 2:
        raise ConfigError(
            f"trajectory.csv_path: {str(path)!r}: expected rows of equal length, at least 2"
        )
    columns = list(range(table.shape[1]))
    time_column = None
    if header is not None:
        if len(header) != table.shape[1]:
            raise ConfigError(
                f"trajectory.csv_path: {str(path)!r}: expected {len(header)} values per row, "
                f"as many as header names, got {table.shape[1]}"
            )
        names = [h.lower() for h in header]
        time_column = next((i for i, h in enumerate(names) if h in ("t", "time")), None)
        columns = [i for i in columns if i != time_column]
        if joint_names is not None and any(h in header for h in joint_names):
            missing = [j for j in joint_names if j not in header]
            if missing:
                raise ConfigError(
                    f"trajectory.csv_path: {str(path)!r}: expected a column per joint "
                    f"{list(joint_names)}, got none for {missing} (header {header})"
                )
            columns = [header.index(j) for j in joint_names]
    positions = table[:, columns].T
    if time_column is None:
        return positions
    return resample(table[:, time_column], positions, dt)


def _looks_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


@dataclass(frozen=True, eq=False)
class Reference:
    """A desired load trajectory checked against the models that will invert it.

    Attributes
    ----------
    q_ld
        Desired load angles [rad], ``(n_joints, n_samples)``, lead-in included.
    lead_in
        Samples at rest prepended to the user's trajectory (0: none): the user's ``t = 0``
        is sample ``lead_in`` of the trial.
    pre_actuation
        Per joint, the largest motor motion [rad] F1 asks for before the user's first
        sample (0 for a trajectory that starts at rest).
    high_frequency
        Per joint, the largest part of the motor reference ``F1 q_ld`` above Q's band, as a
        fraction of its range (what the learning cannot correct).
    """

    q_ld: FloatArray
    lead_in: int
    pre_actuation: FloatArray
    high_frequency: FloatArray


def prepare_reference(
    q_ld: FloatArray,
    f1: Sequence[RationalFilter],
    q: ZeroPhaseLowPass | None = None,
    pre_actuation: str = "refuse",
) -> Reference:
    """Check a desired load trajectory against F1 = P̂mu P̂lu^-1 (eq. 5) and Q.

    Start at rest. F1 is acausal (P̂lu has zeros outside the unit circle, its stable
    inverse runs backward in time), so a trajectory that is not at rest at its first
    sample needs motor motion *before* it: the pre-actuation. A trial starts at rest
    and cannot give it; cut off, it becomes a jump of the motor reference at t = 0. The
    rule: the pre-actuation (the largest deviation of ``F1 q_ld`` from its rest value over
    the samples before the first, computed with the trajectory held before it) must be
    below :data:`PRE_ACTUATION_TOLERANCE` times the motor reference's range. Otherwise
    ``pre_actuation="refuse"`` raises, with how much and how long, and
    ``pre_actuation="lead_in"`` prepends as many samples at rest as the anticausal part
    needs (until it has decayed to 1e-12): the trial becomes longer by
    :attr:`Reference.lead_in` samples.

    End at rest. A trajectory still moving at its last sample gets a
    :class:`TrajectoryWarning` (its last step above the same tolerance): past the end the
    learner holds the last value and the controller applies no feedforward.

    Amplification. Above Q's cutoff the learning cannot correct the error (Q removes it
    from every update), and F1 amplifies the trajectory there as P̂lu^-1 grows. A
    :class:`TrajectoryWarning` is issued when the part of ``F1 q_ld`` above Q's band,
    ``(1 - Q) F1 q_ld``, exceeds :data:`AMPLIFICATION_WARNING` of its range.

    Parameters
    ----------
    q_ld
        Validated desired load angles [rad] (:func:`reference_array`).
    f1
        F1 per joint.
    q
        The learner's Q filter (None: no amplification check).
    pre_actuation
        ``"refuse"`` or ``"lead_in"``.

    Raises
    ------
    ConfigError
        A trajectory that needs pre-actuation, with ``pre_actuation="refuse"``.
    """
    if pre_actuation not in ("refuse", "lead_in"):
        raise ConfigError(
            f"trajectory.pre_actuation: expected refuse or lead_in, got {pre_actuation!r}"
        )
    n_joints = q_ld.shape[0]
    needed = [_lead_in_samples(f) for f in f1]
    m = max([*needed, 1])
    pre = np.zeros(n_joints)
    ranges = np.zeros(n_joints)
    for j, f in enumerate(f1):
        held = np.concatenate([np.full(m, q_ld[j, 0]), q_ld[j]])
        y = f.apply(held, "hold")
        ranges[j] = max(float(np.ptp(y)), 1.0 if np.ptp(q_ld[j]) == 0.0 else 0.0)
        pre[j] = float(np.max(np.abs(y[: m + 1] - y[0])))
    bad = np.flatnonzero(pre > PRE_ACTUATION_TOLERANCE * np.maximum(ranges, 1e-300))
    lead_in = 0
    if len(bad):
        j = int(bad[0])
        if pre_actuation == "refuse":
            raise ConfigError(
                f"trajectory: expected a desired trajectory that starts at rest, got joint "
                f"{j} moving at its first sample: F1 = P̂mu P̂lu^-1 needs {pre[j]:.3g} rad of "
                f"motor motion over the {m} samples before it, which a trial starting at "
                f"rest cannot give (the motor reference would jump at t = 0); start the "
                f"trajectory at rest, or set pre_actuation to lead_in to prepend {m} "
                f"samples at rest"
            )
        lead_in = m
        q_ld = np.concatenate([np.repeat(q_ld[:, :1], m, axis=1), q_ld], axis=1)
    # End at rest: past its end the learner holds the last value and the controller
    # commands no feedforward; a joint still moving there is stopped by feedback alone.
    end_step = np.abs(q_ld[:, -1] - q_ld[:, -2])
    moving = np.flatnonzero(end_step > PRE_ACTUATION_TOLERANCE * np.maximum(ranges, 1e-300))
    if len(moving):
        j = int(moving[0])
        warnings.warn(
            f"trajectory: joint {j} does not end at rest (its last step is {end_step[j]:.3g} "
            f"rad): after the trial the learner holds the last value and the controller "
            f"applies no feedforward, so the joint is stopped by the feedback alone; end the "
            f"trajectory at rest",
            TrajectoryWarning,
            stacklevel=3,
        )
    high = np.zeros(n_joints)
    if q is not None:
        for j, f in enumerate(f1):
            y = f.apply(q_ld[j], "hold")
            span = max(float(np.ptp(y)), 1e-300)
            high[j] = float(np.max(np.abs(y - q.apply(y)))) / span
        loud = np.flatnonzero(high > AMPLIFICATION_WARNING)
        if len(loud):
            j = int(loud[0])
            warnings.warn(
                f"trajectory: joint {j}'s motor reference F1 q_ld = P̂mu P̂lu^-1 q_ld has "
                f"{100 * high[j]:.3g} % of its range above Q's cutoff ({q.cutoff_hz:.4g} Hz), "
                f"where P̂lu^-1 amplifies it and the learning cannot correct it (Q removes "
                f"it from every update); smooth the trajectory or raise the cutoff",
                TrajectoryWarning,
                stacklevel=3,
            )
    out = np.array(q_ld, dtype=float)
    out.setflags(write=False)
    return Reference(out, lead_in, pre, high)


def desired_trajectory(common: CommonParams) -> FloatArray:
    """The configured desired load trajectory [rad], ``(n_joints, n)``, before any lead-in.

    The planner's moves (``trajectory.source: planner``) or the CSV file
    (``trajectory.source: csv``, :func:`load_csv`).
    """
    traj = common.trajectory
    if traj.source == "csv":
        if not traj.csv_path:
            raise ConfigError("trajectory.csv_path: expected a file with source csv, got ''")
        return load_csv(traj.csv_path, common.dt, common.joint_names)
    return desired_load(traj, common.dt, common.n_joints)


@functools.lru_cache(maxsize=8)
def trial_reference(common: CommonParams) -> FloatArray:
    """The desired load trajectory of a trial [rad], ``(n_joints, n)``, lead-in included.

    What the learner builds its ``q_ld`` from (:func:`prepare_reference` of the
    configured trajectory), from the configuration alone: the controller checks the load
    error of a trial against it, and every node sizes its arrays with its length
    (:func:`trial_length`). Read-only.
    """
    from .models import nominal_models  # models needs params, which imports this lazily

    models = nominal_models(common)
    f1 = [RationalFilter.of_model(m.pmu) * RationalFilter.of_model(m.plu).inverse() for m in models]
    q_ld = reference_array(desired_trajectory(common), common.n_joints)
    return prepare_reference(q_ld, f1, None, common.trajectory.pre_actuation).q_ld


def trial_length(common: CommonParams) -> int:
    """Samples of a trial of a CSV trajectory: its samples plus the lead-in F1 needs.

    The same number every node computes from the same configuration (the controller, the
    simulator and the recorder size their arrays with it, the learner builds the
    trajectory with it).
    """
    return int(trial_reference(common).shape[1])


def _lead_in_samples(f: RationalFilter) -> int:
    """Samples before the trial over which F1's anticausal part is above 1e-12 (relative)."""
    radius = np.abs(f.den_roots)
    outside = radius[radius > 1.0 + UNIT_CIRCLE_TOL]
    advance = max(0, f.shift)
    if len(outside) == 0:
        return advance
    slowest = float(np.max(1.0 / outside))
    return math.ceil(math.log(_LEAD_IN_FORGET) / math.log(slowest)) + len(outside) + advance


__all__ = [
    "AMPLIFICATION_WARNING",
    "MIN_SAMPLES",
    "PRE_ACTUATION_TOLERANCE",
    "SEGMENT_PARAMETER",
    "SNAP_PATTERN",
    "Limits",
    "MoveTiming",
    "Reference",
    "Trajectory",
    "TrajectoryWarning",
    "compose",
    "desired_load",
    "desired_trajectory",
    "load_csv",
    "plan",
    "plan_move",
    "prepare_reference",
    "reference_array",
    "resample",
    "trial_length",
    "trial_reference",
]
