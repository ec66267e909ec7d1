"""Configuration of the emulated ros2_control robot: the ``emulated_robot`` section.

The emulated robot (:mod:`joint_sim.robot`) reads three sections of a hilc parameter
file: ``/**`` (:class:`hilc_core.params.CommonParams`: the joint names), ``joint_sim``
(:class:`joint_sim.params.SimParams`: the plant) and ``emulated_robot``
(:class:`RobotParams`: what the drive side looks like on the ROS graph, and its
imperfections). Every field is declared with :func:`hilc_core.config.param`, so the
file is validated with the same messages as every node's.

Per-joint numbers are lists with one entry per joint name; a list of one entry is
broadcast to every joint. Joint names (``motor_names``, ``load_names``) are never
broadcast: two joints cannot share a name.

No ROS import here: the configuration is checked before ROS starts.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from hilc_core.config import ConfigError, param, per_joint
from hilc_core.params import RealtimeParams

from hilc_core import rosargs

#: The name of the section in a parameter file.
SECTION = "emulated_robot"


@dataclass(frozen=True)
class RobotParams:
    """The ``emulated_robot`` section: a ros2_control robot with a joint_state_broadcaster
    and an ``effort_controllers/JointGroupEffortController`` around the simulated plant."""

    motor_names: tuple[str, ...] = param(
        ["joint1_motor"],
        "JointState name of each joint's motor encoder, one per joint name of /**",
        min_len=1,
    )
    load_names: tuple[str, ...] = param(
        ["joint1"],
        "JointState name of each joint's load encoder, one per joint name of /**",
        min_len=1,
    )
    state_topic: str = param(
        "joint_states",
        "topic of joint_state_broadcaster's sensor_msgs/JointState (relative names resolve "
        "in the namespace, as the broadcaster's own: /joint_states in the root namespace)",
    )
    command_controller: str = param(
        "effort_controller",
        "node name of the effort controller; it takes std_msgs/Float64MultiArray on "
        "<namespace>/<name>/commands",
    )
    command_joints: tuple[str, ...] = param(
        [],
        "the effort controller's 'joints' parameter: the motor names its commands hold, in "
        "their order (a subset in any order; empty: motor_names); other joints get 0 N m",
    )
    update_rate: float = param(
        1000.0,
        "controller manager loop rate [Hz], a whole number (ros2_control's update_rate is "
        "an integer); each cycle integrates the plant over 1/update_rate",
        lo=1.0,
        hi=100000.0,
    )
    stamp_jitter: float = param(
        0.0,
        "each JointState stamp is its cycle's time plus uniform(-jitter, +jitter) [s]",
        lo=0.0,
        hi=1.0,
    )
    stamp_source: str = param(
        "grid",
        "grid: the cycle's nominal time (a real-time kernel's controller manager; "
        "stamp_jitter stands for its wake-up lateness); clock: the system clock read at "
        "the cycle (what ros2_control_node writes, this host's lateness included)",
        choices=("grid", "clock"),
    )
    drop_rate: float = param(
        0.0,
        "probability that a cycle's JointState is not published (the plant still runs)",
        lo=0.0,
        hi=1.0,
    )
    command_latency: float = param(
        0.0,
        "a command acts only at a cycle that began at least this long after it arrived [s] "
        "(a slow command path)",
        lo=0.0,
        hi=10.0,
    )
    state_qos_depth: int = param(
        10,
        "KEEP_LAST depth of the JointState publisher and the command subscription "
        "(RELIABLE, VOLATILE: rclcpp's SystemDefaultsQoS)",
        lo=1,
        hi=100000,
    )
    initial_load: tuple[float, ...] = param(
        [0.0],
        "load angle at which each joint starts at rest, spring relaxed [rad]",
        lo=-1e3,
        hi=1e3,
        min_len=1,
    )
    seed: int = param(0, "seed of the stamp jitter and the state drops", lo=0, hi=2**62)
    duration: float = param(
        0.0, "run this long [s], then exit (0: until SIGINT/SIGTERM)", lo=0.0, hi=1e7
    )
    realtime: RealtimeParams = field(default_factory=RealtimeParams)

    def __post_init__(self) -> None:
        if not float(self.update_rate).is_integer():
            raise ConfigError(
                f"update_rate: expected a whole number of Hz (ros2_control's update_rate is "
                f"an integer), got {self.update_rate!r}"
            )
        if not rosargs.NODE_NAME.fullmatch(self.command_controller):
            raise ConfigError(
                "command_controller: expected a node name of letters, digits and _ "
                f"(not starting with a digit), got {self.command_controller!r}"
            )
        if not self.state_topic:
            raise ConfigError("state_topic: expected a topic name, got ''")
        seen: set[str] = set()
        for list_name in ("motor_names", "load_names"):
            names: tuple[str, ...] = getattr(self, list_name)
            for name in names:
                if not name or name in seen:
                    raise ConfigError(
                        f"{list_name}: expected distinct non-empty names, each one JointState "
                        f"entry (motor and load names together), got {name!r} in {list(names)}"
                    )
                seen.add(name)
        if len(set(self.command_joints)) != len(self.command_joints):
            raise ConfigError(
                f"command_joints: expected distinct names, got {list(self.command_joints)}"
            )
        for name in self.command_joints:
            if name not in self.motor_names:
                raise ConfigError(
                    f"command_joints: expected motor names (some of {list(self.motor_names)}), "
                    f"got {name!r}"
                )

    @property
    def controller_joints(self) -> tuple[str, ...]:
        """The effort controller's ``joints``: ``command_joints``, or every motor name."""
        return self.command_joints or self.motor_names

    @property
    def period_ns(self) -> int:
        """The cycle period [ns]."""
        return round(1e9 / self.update_rate)

    def for_joints(self, n_joints: int) -> RobotParams:
        """A copy whose per-joint lists have ``n_joints`` entries.

        ``initial_load`` of one entry is repeated for every joint; the names must be
        given one per joint.

        Raises
        ------
        ConfigError
            If a list has the wrong length; the message names the parameter
            (``emulated_robot.motor_names``), the expected and the given count.
        """
        for name in ("motor_names", "load_names"):
            given = len(getattr(self, name))
            if given != n_joints:
                raise ConfigError(
                    f"{SECTION}.{name}: expected {n_joints} name(s), one per joint name of /**, "
                    f"got {given}"
                )
        initial = per_joint(self.initial_load, n_joints, f"{SECTION}.initial_load")
        return dataclasses.replace(self, initial_load=initial)


__all__ = ["SECTION", "ConfigError", "RobotParams"]
