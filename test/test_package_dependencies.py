"""Each package's package.xml declares exactly what its code imports, with keys that resolve.

The imports of a package's modules (every ``import`` and ``from ... import``, module
level or not) are mapped to the keys rosdep knows them by; the package's ``exec_depend``
entries must be that set, no more (a stale dependency) and no less (a missing one).
Keys are ROS packages (the workspace's own or ROS's) or rosdep keys from ROS's
``rosdep/python.yaml``: ``python-control-pip`` and ``python3-rosbags-pip`` install with pip
(as the README says), the others are system packages.
"""

from __future__ import annotations

import ast
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("hilc_core", "hilc_ros", "joint_sim", "hilc_experiment")
#: Python import root -> rosdep key (rosdistro's rosdep/python.yaml, checked 2026-08).
ROSDEP_KEYS = {
    "numpy": "python3-numpy",
    "scipy": "python3-scipy",
    "yaml": "python3-yaml",
    "matplotlib": "python3-matplotlib",
    "control": "python-control-pip",
    "rosbags": "python3-rosbags-pip",
}
#: ROS packages imported under their own name (messages, rclpy, the ament index).
ROS_PACKAGES = {
    "ament_index_python",
    "builtin_interfaces",
    "diagnostic_msgs",
    "lifecycle_msgs",
    "rcl_interfaces",
    "rclpy",
    "sensor_msgs",
    "std_msgs",
    "std_srvs",
    "trajectory_msgs",
}


def _imports(package: str) -> set[str]:
    roots: set[str] = set()
    for path in sorted((ROOT / "src" / package / package).rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                roots.update(alias.name.split(".")[0] for alias in node.names)
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                roots.add(node.module.split(".")[0])
    return roots - set(sys.stdlib_module_names) - {package, "__future__"}


def _declared(package: str) -> list[str]:
    tree = ET.parse(ROOT / "src" / package / "package.xml")
    return [e.text or "" for e in tree.getroot().iter("exec_depend")]


def _key(root: str) -> str:
    if root in PACKAGES or root in ROS_PACKAGES:
        return root
    if root in ROSDEP_KEYS:
        return ROSDEP_KEYS[root]
    raise AssertionError(f"import {root!r} has no known rosdep key: add it to the table")


@pytest.mark.parametrize("package", PACKAGES)
def test_exec_depends_are_what_the_code_imports(package: str) -> None:
    declared = _declared(package)
    assert len(declared) == len(set(declared)), f"{package}: a dependency is listed twice"
    wanted = {_key(root) for root in _imports(package)}
    assert set(declared) == wanted, (
        f"{package}: missing {sorted(wanted - set(declared))}, "
        f"not imported {sorted(set(declared) - wanted)}"
    )


def test_the_numerics_need_no_ros_package() -> None:
    assert not {d for d in _declared("hilc_core") if d in ROS_PACKAGES or d in PACKAGES}


def test_dependency_order_has_no_cycle() -> None:
    """hilc_core <- hilc_ros <- joint_sim <- hilc_experiment (docs/ARCHITECTURE.md)."""
    order = {name: i for i, name in enumerate(PACKAGES)}
    for package in PACKAGES:
        for dep in _declared(package):
            if dep in order:
                assert order[dep] < order[package], f"{package} depends on {dep}"
