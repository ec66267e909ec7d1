"""The whole parameter file, read once and validated at once: one typed object per node.

:class:`HilcConfig` is what the tools hand down: the shared ``/**`` part, each node's own
configuration, and the ``experiment`` section (the main job's, not a node's). Loading it
validates every section, so a bad value anywhere stops a run before any node starts, with
a message that names the parameter. :meth:`HilcConfig.updated` gives the configuration
of a run (the case's nominal model, the setting, the run's directories), checked again;
:meth:`HilcConfig.write` writes the file the nodes start with.
"""

from __future__ import annotations

import contextlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hilc_core.config import ConfigError, ParameterFile, from_params, param
from hilc_core.identification import IdentificationParams
from hilc_core.params import DYNAMIC_PARAMETERS, CommonParams
from hilc_ros.controller import ControllerParams
from hilc_ros.framework.parameters import offline_config
from hilc_ros.learner import LearnerParams
from hilc_ros.protocol import names
from hilc_ros.recorder import RecorderParams
from joint_sim.params import SimParams
from joint_sim.robot_params import SECTION as ROBOT
from joint_sim.robot_params import RobotParams

from hilc_core import rosargs

#: The section of the parameter file that configures the main job.
EXPERIMENT = "experiment"
#: The section that configures the identification trial (``identify``).
IDENTIFICATION = "identification"
#: The project's parameter file, as the hilc_ros package installs it.
CONFIG_PACKAGE, CONFIG_FILE = "hilc_ros", Path("config") / "hilc.yaml"


def default_config_path() -> Path:
    """The project's parameter file: installed with hilc_ros, or in the source tree.

    In a ROS workspace, ``share/hilc_ros/config/hilc.yaml`` of the ament index; in a
    development checkout (editable install), ``config/hilc.yaml`` at its top.

    Raises
    ------
    ConfigError
        If neither exists.
    """
    import os

    import hilc_ros

    candidates = []
    if os.environ.get("AMENT_PREFIX_PATH"):
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

        with contextlib.suppress(PackageNotFoundError):
            candidates.append(Path(get_package_share_directory(CONFIG_PACKAGE)) / CONFIG_FILE)
    candidates.append(Path(hilc_ros.__file__).resolve().parents[3] / CONFIG_FILE)
    for path in candidates:
        if path.is_file():
            return path
    raise ConfigError(
        "no default parameter file: looked in "
        + ", ".join(str(c) for c in candidates)
        + "; pass --config FILE"
    )


@dataclass(frozen=True)
class ModelErrorParams:
    """The nominal model of the uncertain case: each dynamic parameter times (1 + s m).

    The paper does not say in which direction its 15 % went. The default lowers the
    nominal anti-resonance and resonance (Jm, Jl up; kj, dj down): an error that scales
    every parameter alike would move no resonance (SCENARIO.md).
    """

    magnitude: float = param(0.15, "relative model error m", lo=0.0, hi=0.9)
    jm: float = param(1.0, "sign/weight s of the error on Jm", lo=-1.0, hi=1.0)
    jl: float = param(1.0, "sign/weight s of the error on Jl", lo=-1.0, hi=1.0)
    kj: float = param(-1.0, "sign/weight s of the error on kj", lo=-1.0, hi=1.0)
    dj: float = param(-1.0, "sign/weight s of the error on dj", lo=-1.0, hi=1.0)
    dm: float = param(1.0, "sign/weight s of the error on dm", lo=-1.0, hi=1.0)
    dl: float = param(1.0, "sign/weight s of the error on dl", lo=-1.0, hi=1.0)

    def direction(self) -> dict[str, float]:
        """Parameter name -> weight."""
        return {name: getattr(self, name) for name in DYNAMIC_PARAMETERS}


@dataclass(frozen=True)
class ExperimentParams:
    """The ``experiment`` section of the parameter file."""

    iterations: int = param(10, "learning iterations after the initial run", lo=0, hi=1000)
    settings: tuple[str, ...] = param(
        ["refilc_l", "refilc_l+trqilc_m", "refilc_l+trqilc_l"],
        "settings compared (hilc_core.ilc.SETTINGS keys)",
        min_len=1,
    )
    trial_timeout: float = param(120.0, "wall time allowed per trial through ROS [s]", lo=1.0)
    identified: bool = param(
        True,
        "add the 'identified' case: the nominal model identified from joint_sim through the "
        "node graph first (the identification section), then the settings with it",
    )
    model_error: ModelErrorParams = field(default_factory=ModelErrorParams)


@dataclass(frozen=True)
class HilcConfig:
    """Every section of a hilc parameter file, typed and validated.

    Attributes
    ----------
    file
        The parameter file itself.
    common
        The ``/**`` section.
    sim, controller, recorder, learner
        Each node's own section (the simulator's per-joint lists broadcast).
    experiment
        The main job's section.
    identification
        The identification trial's section.
    robot
        The emulated ros2_control robot's section (``emulated_robot``: the drive side of a
        ``--mode drive`` run; joint_sim's plant behind it).
    """

    file: ParameterFile
    common: CommonParams
    sim: SimParams
    controller: ControllerParams
    recorder: RecorderParams
    learner: LearnerParams
    experiment: ExperimentParams
    identification: IdentificationParams
    robot: RobotParams

    @classmethod
    def load(cls, path: str | Path) -> HilcConfig:
        """Read and validate a parameter file.

        Raises
        ------
        ConfigError
            If the file cannot be read or any section has an invalid or unknown value.
        """
        return cls.of(ParameterFile.read(path))

    @classmethod
    def of(cls, file: ParameterFile) -> HilcConfig:
        """Validate every section of ``file``.

        Raises
        ------
        ConfigError
            Naming the section's parameter, what was expected and what was given.
        """
        try:
            return cls._of(file)
        except ConfigError as exc:
            if str(exc).startswith(file.source):
                raise
            raise ConfigError(f"{file.source}: {exc}") from None

    @classmethod
    def _of(cls, file: ParameterFile) -> HilcConfig:
        unknown = [
            s
            for s in file.sections
            if s.removeprefix("/**/").lstrip("/")
            not in (*names.NODES, EXPERIMENT, IDENTIFICATION, ROBOT, "**")
        ]
        if unknown:
            raise ConfigError(
                f"{file.source}: unknown section {unknown[0]!r} (expected /**, "
                f"{', '.join(names.NODES)} (or /**/<node>), {EXPERIMENT}, {IDENTIFICATION} "
                f"or {ROBOT})"
            )
        # What the nodes will refuse is refused here, before any starts: what rcl cannot
        # read, and each node's section as the node validates it (framework parameters
        # included).
        rosargs.check_params_file(file)
        for section in file.sections:
            if "run_token" in file.section(section):
                # rcl lets a node's section of the file win over the orchestrator's -p: the
                # node would refuse everything its run sends it
                raise ConfigError(
                    f"{section}.run_token: expected no run_token in a tool's parameter file "
                    "(each run draws its own and gives it to its nodes)"
                )
        common, sim = offline_config(file.node(names.JOINT_SIM), SimParams, names.JOINT_SIM)
        _, controller = offline_config(
            file.node(names.CONTROLLER), ControllerParams, names.CONTROLLER
        )
        _, recorder = offline_config(file.node(names.RECORDER), RecorderParams, names.RECORDER)
        _, learner = offline_config(file.node(names.LEARNER), LearnerParams, names.LEARNER)
        experiment = from_params(ExperimentParams, file.section(EXPERIMENT), where=EXPERIMENT)
        identification = from_params(
            IdentificationParams, file.section(IDENTIFICATION), where=IDENTIFICATION
        )
        robot = from_params(RobotParams, file.section(ROBOT), where=ROBOT)
        if ROBOT in file.sections:  # else the defaults, for a one-joint drive run only
            robot = robot.for_joints(common.n_joints)
        return cls(
            file, common, sim, controller, recorder, learner, experiment, identification, robot
        )

    def updated(self, changes: Mapping[str, Mapping[str, Any]]) -> HilcConfig:
        """A copy with ``changes`` (section -> nested or dotted parameters), validated.

        Raises
        ------
        ConfigError
            If a changed value is invalid.
        """
        return HilcConfig.of(self.file.updated(changes))

    def write(self, path: str | Path, header: str = "") -> Path:
        """Write the parameter file the nodes start with (``header`` as comments at the top).

        Each node's section is written as ``/**/<node>``, after ``/**``: rcl gives a plain
        ``<node>`` section only to the node in the root namespace, and the nodes of a rig
        started in a namespace (``__ns:=/rig1``) must get theirs too.
        """
        data = {"/**": {"ros__parameters": self.file.section("/**")}}
        for node in names.NODES:
            # the node's own sections merged as rcl would, without the /** part
            keys = (f"/**/{node}", node, f"/{node}")
            own = {k: {"ros__parameters": self.file.section(k)} for k in keys}
            data[f"/**/{node}"] = {"ros__parameters": ParameterFile(own).node(node)}
        for section in self.file.sections:
            if section.removeprefix("/**/").lstrip("/") not in (*names.NODES, "**"):
                data[section] = {"ros__parameters": self.file.section(section)}
        return ParameterFile(data, self.file.source).write(path, header)


__all__ = [
    "EXPERIMENT",
    "IDENTIFICATION",
    "ExperimentParams",
    "HilcConfig",
    "ModelErrorParams",
    "default_config_path",
]
