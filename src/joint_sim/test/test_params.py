"""Configuration: the defaults are the scenario's numbers; invalid values fail clearly."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest
from hilc_core.config import ConfigError, ParameterFile, parameter_specs
from hilc_core.params import CommonParams, node_config
from joint_sim.params import SimParams

ROOT = Path(__file__).resolve().parents[3]
CONFIG = ROOT / "config" / "hilc.yaml"


def test_shipped_config_loads_and_equals_the_defaults() -> None:
    common, sim = ParameterFile.read(CONFIG).node_config("joint_sim", SimParams)
    assert common.n_samples == 4300
    assert sim == SimParams()


def test_defaults_are_the_scenario_numbers() -> None:
    s = SimParams()
    p = s.plant
    assert (p.gear_ratio, p.jm, p.jl, p.kj, p.dj, p.dm, p.dl) == (
        (80.0,),
        (5.313e-4,),
        (6.8,),
        (3.1e4,),
        (47.0,),
        (1.114e-3,),
        (0.0,),
    )
    f = s.friction
    assert (f.fc, f.fs, f.vs, f.sigma0, f.sigma1) == (
        (0.1004,),
        (0.1075,),
        (3.951,),
        (40.0,),
        (0.0,),
    )
    assert s.transmission_error.amplitude == (7e-5,)
    assert s.transmission_error.phase == (0.0,)
    assert (s.motor_disturbance.amplitude, s.motor_disturbance.frequency) == ((0.2,), (1.0,))
    assert s.motor_disturbance.start_time == (3.0,)
    # 20 N m over 14 degrees after contact, contact 14 degrees before the end of +0.8 rad
    deg14 = math.radians(14.0)
    assert s.spring_rig.contact_angle[0] == pytest.approx(0.8 - deg14, abs=1e-4)
    assert s.spring_rig.stiffness[0] == pytest.approx(20.0 / deg14, abs=0.01)
    assert s.spring_rig.peak_torque == (20.0,)
    assert s.encoders.motor_counts_per_rev == (20000,)
    assert s.encoders.load_counts_per_rev == (144000,)
    assert s.torque_limit == (5.0,)
    assert not s.noise.enabled
    assert s.mode == "lockstep"


def test_every_field_is_declared_with_a_description() -> None:
    specs = parameter_specs(SimParams)
    assert len(specs) > 30
    assert all(spec.doc for spec in specs)
    names = {spec.name for spec in specs}
    assert {
        "plant.kj",
        "friction.sigma0",
        "spring_rig.stiffness",
        "encoders.load_counts_per_rev",
    } <= (names)


def _bad(tmp_path: Path, body: str) -> str:
    path = tmp_path / "bad.yaml"
    path.write_text("joint_sim:\n  ros__parameters:\n" + body)
    with pytest.raises(ConfigError) as info:
        ParameterFile.read(path).node_config("joint_sim", SimParams)
    return str(info.value)


def test_negative_stiffness_names_the_parameter_the_range_and_the_value(tmp_path: Path) -> None:
    message = _bad(tmp_path, "    spring_rig:\n      stiffness: [-5.0]\n")
    assert message.startswith("joint_sim.spring_rig.stiffness[0]:")
    assert "expected a number in [0, " in message
    assert "got -5.0" in message


def test_bad_choice_and_type_and_unknown_key(tmp_path: Path) -> None:
    message = _bad(tmp_path, "    mode: fast\n")
    assert message == "joint_sim.mode: expected one of lockstep, realtime, got 'fast'"
    message = _bad(tmp_path, "    substeps: 0\n")
    assert message.startswith("joint_sim.substeps: expected an integer in [1, ")
    assert message.endswith("got 0")
    message = _bad(tmp_path, "    friction:\n      enabled: 1\n")
    assert message == "joint_sim.friction.enabled: expected true or false, got 1 (int)"
    message = _bad(tmp_path, "    spring_rig:\n      stifness: [5.0]\n")
    assert message.startswith("joint_sim.spring_rig.stifness: unknown parameter")


def test_per_joint_lists_are_broadcast_or_must_match_the_joints() -> None:
    # two joints in the /** section: every per-joint list of it doubled
    base: dict[str, Any] = {"joint_names": ["a", "b"]}
    for spec in parameter_specs(CommonParams):
        if spec.kind.endswith("[]") and spec.name.split(".")[0] in ("model", "feedback"):
            base[spec.name] = list(spec.default) * 2
    common, sim = node_config({**base, "friction": {"fc": [0.1, 0.2]}}, SimParams, "joint_sim")
    assert common.n_joints == 2
    assert sim.friction.fc == (0.1, 0.2)
    assert sim.friction.fs == (0.1075, 0.1075)  # one entry, broadcast
    assert sim.plant.kj == (3.1e4, 3.1e4)
    with pytest.raises(ConfigError) as info:
        node_config({**base, "friction": {"fc": [0.1, 0.2, 0.3]}}, SimParams, "joint_sim")
    assert str(info.value) == ("joint_sim.friction.fc: expected 2 value(s), one per joint, got 3")
