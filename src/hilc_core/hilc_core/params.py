"""Configuration shared by every node: joints, sampling, trajectory, model, feedback.

These are the parameters of the ``/**`` section of a hilc parameter file; see
:mod:`hilc_core.config` for the validation machinery.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any, TypeVar

import numpy as np

from .config import ConfigError, flatten, from_params, param
from .drive import DriveParams

T = TypeVar("T")


@dataclass(frozen=True)
class ModelParams:
    """Linear two-mass joint of eqs. 34-40, one entry per joint.

    All inertias and coefficients are as in the paper: motor side ``jm``, ``dm``; load
    side ``jl``, ``dl``; the harmonic drive's stiffness ``kj`` and damping ``dj`` act on
    the deflection ``theta_m / N - theta_l``.
    """

    gear_ratio: tuple[float, ...] = param([80.0], "gear ratio N [-]", lo=1e-3, hi=1e4, min_len=1)
    jm: tuple[float, ...] = param(
        [5.313e-4], "motor inertia Jm [kg m^2]", lo=1e-9, hi=1e3, min_len=1
    )
    jl: tuple[float, ...] = param([6.8], "load inertia Jl [kg m^2]", lo=1e-9, hi=1e5, min_len=1)
    kj: tuple[float, ...] = param(
        [3.1e4], "joint stiffness kj [N m/rad]", lo=1e-6, hi=1e9, min_len=1
    )
    dj: tuple[float, ...] = param([47.0], "joint damping dj [N m s/rad]", lo=0.0, hi=1e6, min_len=1)
    dm: tuple[float, ...] = param(
        [1.114e-3], "motor viscous damping dm [N m s/rad]", lo=0.0, hi=1e3, min_len=1
    )
    dl: tuple[float, ...] = param(
        [0.0], "load viscous damping dl [N m s/rad]", lo=0.0, hi=1e5, min_len=1
    )

    def __post_init__(self) -> None:
        n = len(self.jm)
        for name in _MODEL_FIELDS:
            if len(getattr(self, name)) != n:
                raise ConfigError(
                    f"{name}: expected {n} value(s), as many as jm, got {len(getattr(self, name))}"
                )

    @property
    def n_joints(self) -> int:
        """Number of joints."""
        return len(self.jm)

    def joint(self, i: int) -> ModelParams:
        """The parameters of joint ``i`` alone."""
        return ModelParams(**{name: (getattr(self, name)[i],) for name in _MODEL_FIELDS})

    def as_arrays(self) -> dict[str, np.ndarray]:
        """Each parameter as an array of shape ``(n_joints,)``."""
        return {name: np.asarray(getattr(self, name), dtype=float) for name in _MODEL_FIELDS}

    def scaled(self, factors: dict[str, float]) -> ModelParams:
        """A copy with parameters multiplied by ``factors`` (name -> factor, all joints).

        Used to build a nominal model that is x % off in a chosen direction, parameter by
        parameter (see :func:`hilc_core.models.perturbed`).
        """
        unknown = set(factors) - set(_MODEL_FIELDS)
        if unknown:
            raise ConfigError(
                f"model error: unknown parameter(s) {sorted(unknown)} "
                f"(expected some of {', '.join(_MODEL_FIELDS)})"
            )
        return ModelParams(
            **{
                name: tuple(v * factors.get(name, 1.0) for v in getattr(self, name))
                for name in _MODEL_FIELDS
            }
        )


_MODEL_FIELDS = ("gear_ratio", "jm", "jl", "kj", "dj", "dm", "dl")
#: The parameters that set the dynamics (the gear ratio is known exactly).
DYNAMIC_PARAMETERS = ("jm", "jl", "kj", "dj", "dm", "dl")


@dataclass(frozen=True)
class FeedbackParams:
    """The motor-side feedback C acting on the motor position error e = qmd_bar - qm [rad].

    ``form: cascade`` (the default, [P]): C(s) = (kv + ki/s)(s + kp), a P position loop
    around a PI velocity loop, u_fb = kv (e' + kp e) + ki (e + kp * integral(e)) [N m].
    ``form: lti``: any transfer function ``num/den`` (in z at ``dt``, or in s with
    ``continuous: true``), the same for every joint; see
    :func:`hilc_core.controller.make_controller`.
    """

    kp: tuple[float, ...] = param([30.0], "position-loop gain kp [1/s]", lo=0.0, hi=1e5, min_len=1)
    kv: tuple[float, ...] = param(
        [0.3], "velocity-loop gain kv [N m s/rad]", lo=0.0, hi=1e5, min_len=1
    )
    ki: tuple[float, ...] = param(
        [1.0], "velocity-loop integral gain ki [N m/rad]", lo=0.0, hi=1e7, min_len=1
    )
    integrator: str = param(
        "backward_euler",
        "Euler discretization of ki/s: backward_euler (T/(1 - z^-1)) or forward_euler "
        "(T z^-1/(1 - z^-1)); the derivative is always the backward difference",
        choices=("backward_euler", "forward_euler"),
    )
    torque_limit: tuple[float, ...] = param(
        [5.0], "controller output limit |u| <= torque_limit [N m] [E]", lo=0.0, min_len=1
    )
    form: str = param(
        "cascade",
        "cascade: C(s) = (kv + ki/s)(s + kp) from kp, kv, ki; lti: the transfer function "
        "num/den below (the same C for every joint)",
        choices=("cascade", "lti"),
    )
    num: tuple[float, ...] = param(
        [], "form lti: numerator of C, descending powers of z (or of s if continuous) [N m/rad]"
    )
    den: tuple[float, ...] = param([], "form lti: denominator of C, descending powers [-]")
    continuous: bool = param(
        False, "form lti: num/den are C(s), discretized at dt by the method below"
    )
    method: str = param(
        "tustin",
        "form lti, continuous: control.c2d method",
        choices=("tustin", "zoh", "foh", "backward_diff", "euler", "bilinear"),
    )


@dataclass(frozen=True)
class TrajectoryParams:
    """Desired load trajectory: fourth-order point-to-point moves with dwells (Fig. 4)."""

    duration: float = param(4.3, "trial length [s]", lo=1e-3, hi=3600.0)
    move_starts: tuple[float, ...] = param(
        [0.30, 2.40], "start time of each move [s]", lo=0.0, min_len=1
    )
    move_distances: tuple[float, ...] = param(
        [0.8, -0.8], "signed distance of each move [rad]", min_len=1
    )
    max_velocity: float = param(0.5, "velocity bound [rad/s]", lo=1e-9)
    max_acceleration: float = param(5.0, "acceleration bound [rad/s^2]", lo=1e-9)
    max_jerk: float = param(100.0, "jerk bound [rad/s^3]", lo=1e-9)
    max_snap: float = param(2000.0, "snap bound [rad/s^4]", lo=1e-9)
    source: str = param(
        "planner",
        "planner: the moves above; csv: the file csv_path (one column per joint [rad], "
        "optional header with joint names and a t column [s])",
        choices=("planner", "csv"),
    )
    csv_path: str = param(
        "",
        "source csv: the trajectory file (relative: to the working dir); its samples, not "
        "duration, set the trial's length",
    )
    pre_actuation: str = param(
        "refuse",
        "a trajectory not at rest at its start: refuse (an error with the reason) or "
        "lead_in (prepend samples at rest for F1's pre-actuation; the trial gets longer)",
        choices=("refuse", "lead_in"),
    )

    def __post_init__(self) -> None:
        if len(self.move_starts) != len(self.move_distances):
            raise ConfigError(
                f"move_distances: expected {len(self.move_starts)} value(s) (one per move "
                f"start), got {len(self.move_distances)}"
            )
        if list(self.move_starts) != sorted(self.move_starts):
            raise ConfigError(
                f"move_starts: expected increasing times, got {list(self.move_starts)}"
            )


@dataclass(frozen=True)
class NominalLTIParams:
    """Nominal P̂mu and P̂lu as transfer functions instead of the physical ``model``.

    Coefficients in descending powers of s (``continuous: true``, ZOH-discretized at dt)
    or of z; the same models for every joint. Used when ``pmu_num`` is not empty.
    """

    pmu_num: tuple[float, ...] = param([], "numerator of P̂mu (torque -> motor angle) [rad/(N m)]")
    pmu_den: tuple[float, ...] = param([], "denominator of P̂mu [-]")
    plu_num: tuple[float, ...] = param([], "numerator of P̂lu (torque -> load angle) [rad/(N m)]")
    plu_den: tuple[float, ...] = param([], "denominator of P̂lu [-]")
    continuous: bool = param(True, "coefficients in s (true, ZOH at dt) or in z (false)")

    @property
    def given(self) -> bool:
        """Whether the transfer functions replace the physical model."""
        return len(self.pmu_num) > 0


#: What the controller can drive (``/**: interface``).
INTERFACES = ("sim", "drive")


@dataclass(frozen=True)
class CommonParams:
    """The ``/**`` section: what every node of the graph agrees on."""

    joint_names: tuple[str, ...] = param(["joint1"], "joint names, one per joint", min_len=1)
    dt: float = param(0.001, "sample time T [s]", lo=1e-5, hi=1.0)
    trajectory: TrajectoryParams = field(default_factory=TrajectoryParams)
    model: ModelParams = field(default_factory=ModelParams)
    feedback: FeedbackParams = field(default_factory=FeedbackParams)
    model_lti: NominalLTIParams = field(default_factory=NominalLTIParams)
    interface: str = param(
        "sim",
        "what the controller drives: sim (joint_sim's protocol: it makes the trials, "
        "lockstep or real time per the nodes' mode) or drive (a robot's drive that knows "
        "nothing of hilc, e.g. ros2_control, as the drive section maps it: the controller "
        "homes the joint and makes the trials on the drive's stream)",
        choices=INTERFACES,
    )
    drive: DriveParams = field(default_factory=DriveParams)

    def __post_init__(self) -> None:
        n = len(self.joint_names)
        if self.interface == "drive":
            # frozen: the checked copy (scales broadcast per joint) replaces the given one
            object.__setattr__(self, "drive", self.drive.check(n))
        if len(set(self.joint_names)) != n:
            raise ConfigError(f"joint_names: expected distinct names, got {list(self.joint_names)}")
        if self.model.n_joints != n:
            raise ConfigError(
                f"model.jm: expected {n} value(s), one per joint name, got {self.model.n_joints}"
            )
        for name in ("kp", "kv", "ki", "torque_limit"):
            if len(getattr(self.feedback, name)) != n:
                raise ConfigError(
                    f"feedback.{name}: expected {n} value(s), one per joint name, "
                    f"got {len(getattr(self.feedback, name))}"
                )

    @property
    def n_joints(self) -> int:
        """Number of joints."""
        return len(self.joint_names)

    @property
    def loop_delay(self) -> int:
        """Samples from an encoder sample to the first interval its command acts over,
        beyond lockstep's: 0 for joint_sim, ``drive.command_delay`` for a drive."""
        return self.drive.command_delay if self.interface == "drive" else 0

    @property
    def n_samples(self) -> int:
        """Samples per trial: ``round(duration / dt)`` for the planner; for a CSV file its
        samples, plus a lead-in if it needs one (:func:`hilc_core.trajectory.trial_length`)."""
        if self.trajectory.source == "csv":
            from .trajectory import trial_length  # the trajectory module needs this one

            return trial_length(self)
        return round(self.trajectory.duration / self.dt)


@dataclass(frozen=True)
class RealtimeParams:
    """How a node's 1 kHz loop is hardened (the ``realtime.*`` parameters of the controller
    and of joint_sim; applied by ``hilc_ros.framework.realtime`` in real-time mode only).

    SCHED_FIFO for the whole process, its DDS threads included, is what changes the loss
    of samples; the other measures cost nothing and stay on where permitted
    (docs/REALTIME.md has the measurements).
    """

    priority: int = param(
        0,
        "SCHED_FIFO priority of the whole process in real-time mode, 1-99 (0: ordinary "
        "scheduling); without the privilege: a warning and ordinary scheduling",
        lo=0,
        hi=99,
    )
    cpus: tuple[int, ...] = param(
        [], "CPU affinity of the process in real-time mode (empty: any CPU)", lo=0, hi=4095
    )
    lock_memory: bool = param(
        True, "mlockall in real-time mode: no page fault on the loop (where permitted)"
    )
    gc_off: bool = param(
        True, "no cyclic garbage collection during a trial (collected between trials)"
    )


_COMMON_KEYS = frozenset(f.name for f in fields(CommonParams))


def node_config(params: Mapping[str, Any], own: type[T], where: str) -> tuple[CommonParams, T]:
    """Validate a node's merged parameters into the shared part and the node's own part.

    The one way a node's configuration is built: from a parameter file
    (:meth:`hilc_core.config.ParameterFile.node`) offline, or from the node's declared ROS
    parameters in a running node. A configuration with per-joint lists (a ``for_joints``
    method, as the simulator's) gets them broadcast to the joints of the ``/**`` section.

    Parameters
    ----------
    params
        Nested or dotted mapping of the ``/**`` and the node's parameters, merged.
    own
        The node's configuration dataclass.
    where
        Prefix of the node's parameters in error messages (its name).

    Raises
    ------
    ConfigError
        Naming the parameter, what was expected and what was given (an unknown parameter
        included: a typo must not fall back to a default silently).
    """
    flat = flatten(params)
    common = {k: v for k, v in flat.items() if k.split(".", 1)[0] in _COMMON_KEYS}
    rest = {k: v for k, v in flat.items() if k.split(".", 1)[0] not in _COMMON_KEYS}
    shared = from_params(CommonParams, common)
    config = from_params(own, rest, where=where)
    for_joints = getattr(config, "for_joints", None)
    if callable(for_joints):
        config = for_joints(shared.n_joints)
    return shared, config


__all__ = [
    "DYNAMIC_PARAMETERS",
    "INTERFACES",
    "CommonParams",
    "FeedbackParams",
    "ModelParams",
    "NominalLTIParams",
    "RealtimeParams",
    "TrajectoryParams",
    "node_config",
]
