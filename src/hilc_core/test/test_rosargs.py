"""hilc_core.rosargs: the ROS command line as rcl reads it, refused in one line."""

from __future__ import annotations

import re

import pytest
from hilc_core.config import ConfigError
from hilc_core.rosargs import ParamRule, param_rule, remap_rule, rules, split


def test_split_keeps_every_ros_block_and_the_own_options_around_them() -> None:
    argv = ["--out", "x", "--ros-args", "-p", "a:=1", "--", "--verbose", "--ros-args", "-r", "b:=c"]
    own, ros = split(argv)
    assert own == ["--out", "x", "--verbose"]
    assert ros == ["--ros-args", "-p", "a:=1", "--", "--ros-args", "-r", "b:=c"]


def test_rules_pair_the_value_flags_and_pass_the_rest_alone() -> None:
    ros = ["--ros-args", "--log-level", "debug", "-p", "dt:=0.001", "-r", "__ns:=/rig1", "--"]
    assert rules(ros) == [
        ("--log-level", None),
        ("debug", None),
        ("-p", "dt:=0.001"),
        ("-r", "__ns:=/rig1"),
    ]
    with pytest.raises(ConfigError, match="-p: expected a value after it, got none"):
        rules(["--ros-args", "-p"])
    with pytest.raises(ConfigError, match="--params-file: expected a value"):
        rules(["--ros-args", "--params-file", "-p", "a:=1"])


def test_a_param_rule_is_yaml_with_an_optional_node() -> None:
    assert param_rule("dt:=0.001") == ParamRule("", "dt", 0.001)
    assert param_rule("joint_sim:plant.kj:=[1.0, 2.0]") == ParamRule(
        "joint_sim", "plant.kj", [1.0, 2.0]
    )
    assert param_rule("name:=joint1") == ParamRule("", "name", "joint1")
    for rule, words in (
        ("dt=0.001", "expected [node:]name:=value"),
        ("1dt:=0.001", "expected [node:]name:=value"),
        ("dt:=", "expected a value after ':='"),
        ("dt:=[0.001", "the value is not valid YAML"),
        ("kp:=[1, 2.5]", "expected a list of one type"),
        ("cpus:=[]", "ROS cannot type an empty list"),
    ):
        with pytest.raises(ConfigError, match=re.escape(words)):
            param_rule(rule)


def test_a_remap_rule_takes_what_rcl_takes() -> None:
    assert remap_rule("__ns:=/rig1") == ("__ns", "/rig1")
    assert remap_rule("joint_states:=/robot/joint_states") == (
        "joint_states",
        "/robot/joint_states",
    )
    for rule, words in (
        ("__ns=/rig1", "expected from:=to"),
        ("__ns:=rig1", "expected an absolute namespace"),
        ("__node:=a/b", "expected a node name"),
    ):
        with pytest.raises(ConfigError, match=words):
            remap_rule(rule)
