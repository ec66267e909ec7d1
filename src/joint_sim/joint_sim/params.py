"""Configuration of the joint simulator: the ``joint_sim`` section of a hilc parameter file.

Every field is declared with :func:`hilc_core.config.param`, so the same declaration
validates a YAML file (:meth:`hilc_core.config.ParameterFile.node_config`) and lists the
ROS 2 parameters the node declares (:func:`hilc_core.config.parameter_specs`).

Per-joint values are lists with one entry per joint name of the ``/**`` section; a list of
one entry is broadcast to every joint (:meth:`SimParams.for_joints`).

The numbers are those of ``shared/SCENARIO.md``: [P] published, [E] our estimate.

Estimates made here
-------------------
* Transmission error ``theta_t = A sin(2 theta_m + phi)``: ``A = 7e-5 rad`` (load side)
  [E, SCENARIO.md]; ``phi = 0`` [E] so that ``theta_t(0) = 0``: the joint at rest with
  ``theta_m = 0`` then has a relaxed spring with ``theta_l = 0`` as well, and the trial
  starts exactly where the desired trajectory starts.
* Spring rig ``d_fl`` [P shape, E details]: the springs push back "up to about 20 N m over
  about 14 degrees of further rotation" after the payload reaches the ball "near the end
  of the forward move" (+0.8 rad). We take contact 14 degrees before the end of the move,
  ``contact_angle = 0.8 - 14 pi / 180 = 0.5557 rad``, a linear rise
  ``stiffness = 20 N m / (14 pi / 180 rad) = 81.85 N m/rad`` and a cap at
  ``peak_torque = 20 N m``. (500 N/m on lever arms of 0.2 m and 0.28 m gives the same
  order: 500 * 0.2 * 0.28 ~ 28 N m/rad per spring pair.)
* Viscous friction: LuGre's ``sigma2 = 1.114e-3 N m s/rad`` [P] *is* the plant's ``dm``
  [E]; it is counted once, in ``plant.dm``. The friction model here has no ``sigma2``.
* Torque limit 5 N m [E]: well above the roughly 1 N m the paper's trajectory needs at
  the motor (inertia, friction and the 20 N m spring rig divided by N = 80).
* Encoder noise (off by default) [E]: about half a count of each encoder.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

from hilc_core.config import ConfigError, param, per_joint
from hilc_core.params import ModelParams, RealtimeParams

#: The node name, and the name of its section in a parameter file.
NODE_NAME = "joint_sim"

_DEG14 = 14.0 * math.pi / 180.0


@dataclass(frozen=True)
class FrictionParams:
    """LuGre friction on the motor side, the ``F_fric`` of ``d1`` (eqs. 34, 38) [P].

    ``F_fric = sigma0 z + sigma1 z'``, ``z' = v - sigma0 |v| z / g(v)``,
    ``g(v) = Fc + (Fs - Fc) exp(-(v / vs)^2)``, ``v = theta_m'``. The viscous term
    ``sigma2 v`` of the LuGre model is the plant's ``dm`` and is not repeated here.
    """

    enabled: bool = param(True, "LuGre motor-side friction on/off")
    fc: tuple[float, ...] = param(
        [0.1004], "Coulomb friction level Fc [N m], > 0", lo=1e-9, hi=1e3, min_len=1
    )
    fs: tuple[float, ...] = param(
        [0.1075], "static (stiction) friction level Fs [N m], > 0", lo=1e-9, hi=1e3, min_len=1
    )
    vs: tuple[float, ...] = param(
        [3.951], "Stribeck velocity vs [rad/s] (motor side)", lo=1e-9, hi=1e6, min_len=1
    )
    sigma0: tuple[float, ...] = param(
        [40.0], "bristle stiffness sigma0 [N m/rad]", lo=1e-9, hi=1e9, min_len=1
    )
    sigma1: tuple[float, ...] = param(
        [0.0], "bristle damping sigma1 [N m s/rad]", lo=0.0, hi=1e6, min_len=1
    )


@dataclass(frozen=True)
class TransmissionErrorParams:
    """Harmonic-drive transmission error ``theta_t = A sin(2 theta_m + phi)`` (d1, d2)."""

    enabled: bool = param(True, "transmission error on/off")
    amplitude: tuple[float, ...] = param(
        [7.0e-5], "amplitude A [rad], load side [E]", lo=0.0, hi=1.0, min_len=1
    )
    phase: tuple[float, ...] = param(
        [0.0], "phase phi [rad]; 0 makes theta_t(0) = 0 [E]", lo=-10.0, hi=10.0, min_len=1
    )


@dataclass(frozen=True)
class MotorDisturbanceParams:
    """Fictitious motor-side torque ``d_fm = a sin(2 pi f (t - t0))`` for ``t >= t0`` [P]."""

    enabled: bool = param(True, "motor-side fictitious torque on/off")
    amplitude: tuple[float, ...] = param([0.2], "amplitude a [N m]", lo=-1e3, hi=1e3, min_len=1)
    frequency: tuple[float, ...] = param([1.0], "frequency f [Hz]", lo=0.0, hi=1e4, min_len=1)
    start_time: tuple[float, ...] = param(
        [3.0], "start time t0 [s] (zero before)", lo=0.0, hi=1e6, min_len=1
    )


@dataclass(frozen=True)
class SpringRigParams:
    """Load-side spring rig ``d_fl`` (Fig. 3) [P shape, E numbers].

    ``d_fl = 0`` for ``theta_l < contact_angle``, else
    ``-min(stiffness (theta_l - contact_angle), peak_torque)``.
    """

    enabled: bool = param(True, "load-side spring rig on/off")
    contact_angle: tuple[float, ...] = param(
        [round(0.8 - _DEG14, 4)],
        "load angle where the springs engage [rad] (0.8 - 14 deg) [E]",
        lo=-1e3,
        hi=1e3,
        min_len=1,
    )
    stiffness: tuple[float, ...] = param(
        [round(20.0 / _DEG14, 2)],
        "spring-rig stiffness [N m/rad] (20 N m over 14 deg) [E]",
        lo=0.0,
        hi=1e7,
        min_len=1,
    )
    peak_torque: tuple[float, ...] = param(
        [20.0], "largest spring-rig torque [N m] [E]", lo=0.0, hi=1e5, min_len=1
    )


@dataclass(frozen=True)
class NoiseParams:
    """White measurement noise added to the true angles before quantization (off by default)."""

    enabled: bool = param(False, "encoder noise on/off")
    motor_std: tuple[float, ...] = param(
        [1.5e-4], "motor encoder noise std [rad] (about half a count) [E]", lo=0.0, min_len=1
    )
    load_std: tuple[float, ...] = param(
        [2.2e-5], "load encoder noise std [rad] (about half a count) [E]", lo=0.0, min_len=1
    )


@dataclass(frozen=True)
class EncoderParams:
    """Incremental encoders; readings are whole counts converted to rad [P]."""

    motor_counts_per_rev: tuple[int, ...] = param(
        [20000], "motor encoder counts per revolution", lo=1, hi=2**40, min_len=1
    )
    load_counts_per_rev: tuple[int, ...] = param(
        [144000], "load encoder counts per revolution", lo=1, hi=2**40, min_len=1
    )


@dataclass(frozen=True)
class SimParams:
    """The ``joint_sim`` section: the true plant, its disturbances, sensors and the node."""

    mode: str = param(
        "lockstep",
        "lockstep: integrate a sample once its torque arrived; realtime: wall-clock 1 kHz",
        choices=("lockstep", "realtime"),
    )
    seed: int = param(0, "seed of the noise generator", lo=0, hi=2**62)
    substeps: int = param(
        4, "integration substeps per sample (exact linear part, ETD2 nonlinear)", lo=1, hi=4096
    )
    invalid_torque_policy: str = param(
        "hold",
        "on a NaN/inf/wrong-length torque command: hold the last valid torque, or apply zero",
        choices=("hold", "zero"),
    )
    lockstep_timeout: float = param(
        5.0,
        "lockstep: wall time [s] to wait for the torque of a sample before aborting the "
        "trial (0: wait forever)",
        lo=0.0,
        hi=1e6,
    )
    lockstep_resend: float = param(
        1.0,
        "lockstep: wall time [s] after which an unanswered motor encoder sample is published "
        "again, and again at that interval until lockstep_timeout (0: never); the controller "
        "answers a repeated sample with the command it sent, without stepping its state",
        lo=0.0,
        hi=1e6,
    )
    lockstep_subscribers: int = param(
        1,
        "lockstep: encoder subscribers that must be matched before start_trial is accepted "
        "(1: the controller; 2 with a recorder, which also needs the load encoder)",
        lo=1,
        hi=64,
    )
    lockstep_max_speed: float = param(
        0.0,
        "lockstep: at most this many times real time (0: as fast as the controller answers); "
        "a cap lets slower subscribers such as a recorder keep up with KEEP_LAST 100",
        lo=0.0,
        hi=1e6,
    )
    torque_limit: tuple[float, ...] = param(
        [5.0], "motor torque saturation |u| <= limit [N m] [E]", lo=0.0, hi=1e6, min_len=1
    )
    plant: ModelParams = field(default_factory=ModelParams)
    friction: FrictionParams = field(default_factory=FrictionParams)
    transmission_error: TransmissionErrorParams = field(default_factory=TransmissionErrorParams)
    motor_disturbance: MotorDisturbanceParams = field(default_factory=MotorDisturbanceParams)
    spring_rig: SpringRigParams = field(default_factory=SpringRigParams)
    noise: NoiseParams = field(default_factory=NoiseParams)
    encoders: EncoderParams = field(default_factory=EncoderParams)
    realtime: RealtimeParams = field(default_factory=RealtimeParams)

    def for_joints(self, n_joints: int) -> SimParams:
        """A copy whose per-joint lists all have ``n_joints`` entries.

        A list of one entry is repeated for every joint.

        Raises
        ------
        ConfigError
            If a list has neither one nor ``n_joints`` entries; the message names the
            parameter (``joint_sim.friction.fc``), the expected and the given count.
        """
        broadcast: SimParams = _broadcast(self, n_joints, NODE_NAME + ".")
        return broadcast


def _broadcast(config: Any, n_joints: int, prefix: str) -> Any:
    changes: dict[str, Any] = {}
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if isinstance(value, RealtimeParams):
            continue  # the process's, not per joint
        name = prefix + f.name
        if dataclasses.is_dataclass(value):
            changes[f.name] = _broadcast(value, n_joints, name + ".")
        elif isinstance(value, tuple):
            changes[f.name] = per_joint(value, n_joints, name)
    return dataclasses.replace(config, **changes)


__all__ = [
    "NODE_NAME",
    "ConfigError",
    "EncoderParams",
    "FrictionParams",
    "MotorDisturbanceParams",
    "NoiseParams",
    "SimParams",
    "SpringRigParams",
    "TransmissionErrorParams",
]
