"""The colcon-built workspace has the layout `ros2 run <pkg> <exe>` relies on, and runs.

The four ament_python packages are built once, with the colcon of this venv, into a
temporary directory. Then, in a shell that sourced the install space's ``setup.sh``, every
console script declared in a package's ``setup.cfg`` is looked up the way ``ros2 run`` does
(``ament_index_python.get_package_prefix(pkg)`` + ``lib/<pkg>/<exe>``) and run with
``--help``, and ``run_trials`` runs two trials with the installed parameter file, starting
the nodes it finds through the ament index. A console script whose module does not exist
yet fails here, by design.
"""

from __future__ import annotations

import configparser
import os
import signal
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src"
VENV_BIN = Path(sys.executable).parent
#: Variables through which an already-sourced workspace could leak into the test.
WORKSPACE_VARS = (
    "AMENT_PREFIX_PATH",
    "COLCON_PREFIX_PATH",
    "COLCON_CURRENT_PREFIX",
    "CMAKE_PREFIX_PATH",
    "PYTHONPATH",
)
BUILD_TIMEOUT_S = 120
RUN_TIMEOUT_S = 60


def _packages() -> dict[str, Path]:
    """Package name (from package.xml) -> source directory, for every package in src/."""
    packages = {}
    for manifest in sorted(SRC.glob("*/package.xml")):
        name = ET.parse(manifest).getroot().findtext("name")
        assert name, f"{manifest} has no <name>"
        packages[name.strip()] = manifest.parent
    return packages


def _declared_console_scripts(setup_cfg: Path) -> list[str]:
    """Names of the console scripts in ``[options.entry_points]`` of a setup.cfg."""
    parser = configparser.ConfigParser()
    parser.read(setup_cfg)
    if not parser.has_option("options.entry_points", "console_scripts"):
        return []
    specs = parser.get("options.entry_points", "console_scripts").strip().splitlines()
    return [spec.split("=", 1)[0].strip() for spec in specs if spec.strip()]


PACKAGES = _packages()
SCRIPTS = [
    (pkg, exe)
    for pkg, path in PACKAGES.items()
    for exe in _declared_console_scripts(path / "setup.cfg")
]
#: The project's one parameter file, and the package that installs it.
CONFIG = ROOT / "config" / "hilc.yaml"
CONFIG_PACKAGE = "hilc_ros"


def _clean_env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in WORKSPACE_VARS}
    env.update(extra)
    return env


def _run(
    argv: list[str], *, env: dict[str, str], timeout: float, cwd: Path | None = None
) -> subprocess.CompletedProcess[str]:
    """Run ``argv`` in a session of its own, killed with all its children on timeout."""
    proc = subprocess.Popen(
        argv,
        cwd=cwd,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        stdout, stderr = proc.communicate(timeout=timeout)
    finally:
        if proc.returncode is None:  # timed out (or interrupted): not reaped yet, so the
            os.killpg(proc.pid, signal.SIGKILL)  # group ID is still ours to kill
            proc.communicate()
    return subprocess.CompletedProcess(argv, proc.returncode, stdout, stderr)


@pytest.fixture(scope="module")
def install(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The install space of a fresh colcon build of src/ (default isolated layout)."""
    base = tmp_path_factory.mktemp("colcon")
    command = [
        str(VENV_BIN / "colcon"),
        "--log-base",
        str(base / "log"),
        "build",
        "--base-paths",
        str(SRC),
        "--build-base",
        str(base / "build"),
        "--install-base",
        str(base / "install"),
        "--event-handlers",
        "console_direct-",
    ]
    # Run from the temp dir with a private COLCON_HOME: nothing lands in the repository
    # and no user-level colcon defaults (e.g. --symlink-install) change the build.
    result = _run(
        command,
        cwd=base,
        env=_clean_env(COLCON_HOME=str(base / "colcon_home")),
        timeout=BUILD_TIMEOUT_S,
    )
    assert result.returncode == 0, f"colcon build failed:\n{result.stdout}\n{result.stderr}"
    install = base / "install"
    assert (install / "setup.sh").is_file(), sorted(p.name for p in install.iterdir())
    return install


def _sourced(
    install: Path, *argv: str, timeout: float = RUN_TIMEOUT_S, cwd: Path | None = None
) -> subprocess.CompletedProcess[str]:
    """Run ``argv`` in a POSIX shell that sourced the install space's setup.sh."""
    script = '. "$HILC_INSTALL/setup.sh" || exit 97; exec "$@"'
    return _run(
        ["/bin/sh", "-c", script, "sh", *argv],
        env=_clean_env(HILC_INSTALL=str(install)),
        timeout=timeout,
        cwd=cwd,
    )


def _package_prefix(install: Path, pkg: str) -> Path:
    """``get_package_prefix(pkg)`` as ``ros2 run`` computes it in the sourced environment."""
    code = (
        "import sys; from ament_index_python import get_package_prefix as g; print(g(sys.argv[1]))"
    )
    result = _sourced(install, sys.executable, "-c", code, pkg)
    assert result.returncode == 0, f"get_package_prefix({pkg!r}) failed:\n{result.stderr}"
    return Path(result.stdout.strip())


def test_console_scripts_are_discovered() -> None:
    assert set(PACKAGES) == {"hilc_core", "hilc_ros", "joint_sim", "hilc_experiment"}
    assert SCRIPTS, "no console script declared in any setup.cfg"
    assert ("joint_sim", "joint_sim") in SCRIPTS
    assert ("hilc_ros", "controller") in SCRIPTS
    assert ("hilc_experiment", "run_trials") in SCRIPTS


@pytest.mark.parametrize("pkg", sorted(PACKAGES))
def test_built_entry_points_match_setup_cfg(install: Path, pkg: str) -> None:
    """What setuptools installed is what the AST discovery above found."""
    found = sorted(install.glob(f"{pkg}/lib/python*/site-packages/*.egg-info/entry_points.txt"))
    assert len(found) <= 1, found
    installed: list[str] = []
    if found:
        parser = configparser.ConfigParser(delimiters=("=",))
        parser.optionxform = str  # type: ignore[assignment,method-assign]
        parser.read(found[0])
        if parser.has_section("console_scripts"):
            installed = list(parser["console_scripts"])
    declared = [exe for p, exe in SCRIPTS if p == pkg]
    assert sorted(installed) == sorted(declared)


@pytest.mark.parametrize("pkg", sorted(PACKAGES))
def test_package_is_indexed_with_its_manifest(install: Path, pkg: str) -> None:
    assert _package_prefix(install, pkg) == install / pkg
    installed = install / pkg / "share" / pkg / "package.xml"
    assert installed.is_file()
    assert installed.read_bytes() == (PACKAGES[pkg] / "package.xml").read_bytes()


@pytest.mark.parametrize("pkg", sorted(PACKAGES))
def test_sourced_python_imports_the_installed_package(install: Path, pkg: str) -> None:
    """The install space wins over the venv's editable installs of the same packages."""
    code = "import importlib, sys; print(importlib.import_module(sys.argv[1]).__file__)"
    result = _sourced(install, sys.executable, "-c", code, pkg)
    assert result.returncode == 0, result.stderr
    assert Path(result.stdout.strip()).is_relative_to(install / pkg), result.stdout


def test_one_copy_of_the_parameter_files_installed_by_one_package_no_symlinks(
    install: Path,
) -> None:
    assert not [p for p in SRC.rglob("*") if p.is_symlink()], "symlinks in src/"
    installed = sorted(install.glob("*/share/*/config/*.yaml"))
    sources = sorted(CONFIG.parent.glob("*.yaml"))
    share = install / CONFIG_PACKAGE / "share" / CONFIG_PACKAGE / "config"
    assert installed == [share / source.name for source in sources]
    for source, copy in zip(sources, installed, strict=True):
        assert copy.read_bytes() == source.read_bytes(), copy


def test_run_trials_runs_in_the_workspace(install: Path, tmp_path: Path) -> None:
    """Two lockstep trials with the installed parameter file (no --config), every node
    started from the install space, found through the ament index."""
    prefix = _package_prefix(install, "hilc_experiment")
    run_dir = tmp_path / "run"
    result = _sourced(
        install,
        str(prefix / "lib" / "hilc_experiment" / "run_trials"),
        "--setting", "refilc_l",
        "--iterations", "1",
        "--run-dir", str(run_dir),
        "--timeout", "60",
        timeout=300,
        cwd=tmp_path,
    )  # fmt: skip
    assert result.returncode == 0, result.stdout + result.stderr
    assert "refilc_l: 2 trials" in result.stdout
    for node, pkg in (
        ("joint_sim", "joint_sim"),
        ("controller", "hilc_ros"),
        ("learner", "hilc_ros"),
    ):
        first = (run_dir / "logs" / f"{node}.log").read_text().splitlines()[0]
        assert str(install / pkg / "lib" / pkg / node) in first, first
    params = (run_dir / "params.yaml").read_text()
    assert str(install / CONFIG_PACKAGE / "share" / CONFIG_PACKAGE / "config") in params


@pytest.mark.parametrize(("pkg", "exe"), SCRIPTS, ids=[f"{p}/{e}" for p, e in SCRIPTS])
def test_ros2_run_finds_and_runs(install: Path, pkg: str, exe: str) -> None:
    prefix = _package_prefix(install, pkg)
    path = prefix / "lib" / pkg / exe
    assert path.is_file(), f"ros2 run {pkg} {exe}: no {path}"
    assert os.access(path, os.X_OK), f"{path} is not executable"
    assert not (prefix / "bin" / exe).exists(), "setup.cfg's script_dir was not applied"
    shebang = path.read_text().splitlines()[0]
    assert shebang.startswith("#!"), shebang
    assert Path(shebang[2:].split()[0]).parent == VENV_BIN, f"{shebang} is not this venv"

    result = _sourced(install, str(path), "--help")
    output = result.stdout + result.stderr
    returncode = result.returncode
    assert returncode == 0, f"ros2 run {pkg} {exe} --help exited {returncode}:\n{output}"
    assert "usage" in output.lower(), output
    assert exe in output, output
