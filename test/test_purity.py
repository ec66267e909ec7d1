"""hilc_core, and joint_sim apart from its ROS modules, never import ROS, rosbags or plotting.

The numerics and the simulator library are pure: they run without ROS, and nothing in
them draws (the report does).
"""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FORBIDDEN = ("rclpy", "rosbags", "rosidl_runtime_py", "sensor_msgs", "std_msgs")
#: Imported by no pure module's source. (python-control itself imports matplotlib, so the
#: transitive check cannot forbid it: drawing stays out of hilc_core's own code.)
NOT_IMPORTED = (*FORBIDDEN, "matplotlib")
#: joint_sim's modules that are ROS adapters: the node and its lockstep client.
ROS_MODULES = ("node.py", "client.py", "robot.py")


def _pure_modules() -> list[Path]:
    core = sorted((ROOT / "src/hilc_core/hilc_core").rglob("*.py"))
    sim = [
        p
        for p in sorted((ROOT / "src/joint_sim/joint_sim").rglob("*.py"))
        if p.name not in ROS_MODULES
    ]
    return core + sim


def _imported_roots(path: Path) -> set[str]:
    roots: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            roots.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            roots.add(node.module.split(".")[0])
    return roots


def test_there_are_pure_modules_to_check() -> None:
    names = {p.name for p in _pure_modules()}
    assert {"config.py", "ilc.py", "plant.py", "params.py"} <= names


@pytest.mark.parametrize("path", _pure_modules(), ids=lambda p: str(p.relative_to(ROOT)))
def test_no_ros_import_in_source(path: Path) -> None:
    bad = _imported_roots(path) & set(NOT_IMPORTED)
    assert not bad, f"{path.relative_to(ROOT)} imports {sorted(bad)}"


def test_importing_pure_packages_loads_no_ros() -> None:
    """Transitive check: importing every pure module pulls in no ROS module either."""
    modules = []
    for path in _pure_modules():
        package_dir = ROOT / "src" / path.relative_to(ROOT / "src").parts[0]
        parts = list(path.relative_to(package_dir).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        modules.append(".".join(parts))
    code = (
        "import importlib, sys\n"
        f"for m in {modules!r}: importlib.import_module(m)\n"
        f"bad = sorted(m for m in sys.modules if m.split('.')[0] in {FORBIDDEN!r})\n"
        "print(','.join(bad))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120
    )
    assert out.stdout.strip() == "", f"pure modules pulled in: {out.stdout.strip()}"
