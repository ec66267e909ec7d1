"""The benchmark harness's shared pieces: the scripts of ``bench/`` and the main job use them.

Each script of ``bench/`` runs by itself (``.venv/bin/python bench/<name>.py``) or from
``bench/run_all.py``; both record the same provenance.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import os
import platform
from collections.abc import Callable
from pathlib import Path
from typing import Any

from hilc_ros.protocol.network import configure_ros_network, session_domain_id

__all__ = ["PACKAGES", "bench_parser", "package_versions", "run_alone"]

#: The distributions whose versions a result records (besides Python's).
PACKAGES = (
    "numpy",
    "scipy",
    "control",
    "rosbags",
    "matplotlib",
    "pyyaml",
    "ros-jazzy-rclpy",
    "hilc_core",
    "joint_sim",
    "hilc_ros",
    "hilc_experiment",
)


def package_versions() -> dict[str, str]:
    """The installed version of each of :data:`PACKAGES` ("not installed" if absent) and
    of Python (key ``python``)."""
    versions = {}
    for name in PACKAGES:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = "not installed"
    versions["python"] = platform.python_version()
    return versions


def bench_parser(doc: str, out: Path) -> argparse.ArgumentParser:
    """The options every benchmark script takes: ``--quick``, ``--out``, ``--keep-dir``.

    Parameters
    ----------
    doc
        The script's module docstring (its first line describes the script).
    out
        Where the results go by default (a JSON file).
    """
    parser = argparse.ArgumentParser(description=doc.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a short run (fewer repeats)")
    parser.add_argument("--out", type=Path, default=out, help=f"results JSON (default {out})")
    parser.add_argument(
        "--keep-dir", type=Path, default=None, help="keep the logs and runs under this"
    )
    return parser


def run_alone(
    run: Callable[..., dict[str, Any]], quick: bool, out: Path, keep_dir: Path | None
) -> dict[str, Any]:
    """A benchmark script run by itself: its own domain (unless ROS_DOMAIN_ID is set),
    ``run(quick, workdir=keep_dir)``, the results as JSON to ``out``; the results."""
    configure_ros_network(
        domain_id=None if os.environ.get("ROS_DOMAIN_ID") else session_domain_id()
    )
    results = run(quick, workdir=keep_dir)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(results, indent=2) + "\n")
    return results
