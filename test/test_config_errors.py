"""Configuration faults for every executable: exit code 2, one line naming the cause.

Every console script of the four packages (the setup.cfg files) meets a malformed, an
empty and a missing parameter file, a misspelt and an out-of-range parameter (in the
file, and with ``-p`` for the nodes), malformed ROS arguments and bad command-line
values. Each must exit with code 2 and write exactly one line to stderr that names the
cause (what was expected, what was received), no traceback, and leave nothing behind (no
run directory).

The whole matrix runs each console script's ``main`` in this process (these failures
happen before anything touches ROS, so nothing is left to the test process); every
executable also runs as a real process, with a file fault and, for the nodes, ``-p``
faults that only the started node can see. On this 2-core machine a process costs its
imports (seconds under load), so the processes are few and run two at a time.
"""

from __future__ import annotations

import configparser
import importlib
import os
import subprocess
import sys
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import pytest
from hilc_core.config import ParameterFile
from hilc_experiment.orchestrate import find_executable

ROOT = Path(__file__).resolve().parents[1]
NODES = ("joint_sim", "controller", "recorder", "learner", "emulated_robot")
#: The tools and the arguments that make each read a parameter file.
TOOLS: dict[str, tuple[str, ...]] = {
    "run_trials": ("--iterations", "0", "--run-dir", "{run}", "--config", "{config}"),
    "experiment": ("--out", "{run}", "--config", "{config}"),
    "identify": ("record", "--run-dir", "{run}", "--config", "{config}"),
    "learner_replay": ("--config", "{config}", "--state-dir", "{run}", "{run}/trial_000"),
}
#: The section whose misspelt or out-of-range parameter each executable must refuse:
#: the nodes their own; the graph's tools every node's (the recorder's here, the
#: controller's below); the replay its learner's.
SECTION = {
    "joint_sim": "joint_sim",
    "controller": "controller",
    "recorder": "recorder",
    "learner": "learner",
    "emulated_robot": "emulated_robot",
    "run_trials": "recorder",
    "experiment": "recorder",
    "identify": "recorder",
    "learner_replay": "learner",
}
#: (section, a misspelt parameter, an out-of-range value of a real one, words of its message)
FAULTS = {
    "joint_sim": ("lockstep_timout", {"lockstep_timeout": -1.0}, "lockstep_timeout"),
    "controller": ("watchdog_timout", {"watchdog_timeout": 0.0}, "watchdog_timeout"),
    "recorder": ("completion_timout", {"completion_timeout": -1.0}, "completion_timeout"),
    "learner": ("state_dri", {"ilc.q_order": 0}, "ilc.q_order"),
    "emulated_robot": ("drop_rat", {"drop_rate": 2.0}, "drop_rate"),
}


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONUNBUFFERED"] = "1"
    env.pop("AMENT_PREFIX_PATH", None)  # the venv's scripts, not a sourced workspace's
    return env


def _exe(name: str) -> str:
    if name in NODES:
        return str(find_executable(name))
    return str(Path(sys.executable).parent / name)


def _run(argv: Sequence[str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        list(argv), capture_output=True, text=True, timeout=90, env=_env(), check=False
    )


def _command(name: str, config: Path, run: Path, ros: Sequence[str] = ()) -> list[str]:
    if name in NODES:
        return [_exe(name), "--ros-args", "--params-file", str(config), *ros]
    args = [a.format(run=run, config=config) for a in TOOLS[name]]
    return [_exe(name), *args]


def _files(tmp_path: Path, short_config: Any) -> dict[str, tuple[Path, str]]:
    """Every faulty parameter file, per executable: name -> (path, words of the message)."""
    good = short_config(tmp_path / "good")
    malformed = tmp_path / "malformed.yaml"
    malformed.write_text("/**:\n  ros__parameters:\n    dt: [0.001\n")
    empty = tmp_path / "empty.yaml"
    empty.write_text("")
    cases = {
        "malformed": (malformed, "not valid YAML"),
        "empty": (empty, "the parameter file is empty"),
        "missing": (tmp_path / "missing.yaml", "cannot read parameter file"),
    }
    file = ParameterFile.read(good)
    for section, (typo, bad, named) in FAULTS.items():
        misspelt = tmp_path / f"misspelt_{section}.yaml"
        file.updated({section: {typo: 1.0}}).write(misspelt)
        cases[f"misspelt_{section}"] = (misspelt, f"{section}.{typo}: unknown parameter")
        out_of_range = tmp_path / f"range_{section}.yaml"
        file.updated({section: bad}).write(out_of_range)
        cases[f"range_{section}"] = (out_of_range, f"{section}.{named}: expected")
    return cases


def _check_one_line(out: subprocess.CompletedProcess[str], *words: str) -> str:
    lines = [line for line in out.stderr.splitlines() if line.strip()]
    assert out.returncode == 2, f"exit code {out.returncode}:\n{out.stdout}\n{out.stderr}"
    assert "Traceback" not in out.stderr + out.stdout, out.stderr
    assert len(lines) == 1, f"expected one line on stderr, got {len(lines)}:\n{out.stderr}"
    for w in words:
        assert w in lines[0], f"{w!r} not in {lines[0]!r}"
    return lines[0]


def _entry_points() -> dict[str, str]:
    """Console script -> ``module:function``, from every package's setup.cfg."""
    out = {}
    for cfg in sorted((ROOT / "src").glob("*/setup.cfg")):
        parser = configparser.ConfigParser()
        parser.read(cfg)
        scripts = parser.get("options.entry_points", "console_scripts", fallback="")
        for line in scripts.splitlines():
            if line.strip():
                name, _, target = line.partition("=")
                out[name.strip()] = target.strip()
    return out


def _main_of(name: str) -> Callable[[Sequence[str]], int]:
    module, _, function = _entry_points()[name].partition(":")
    main: Callable[[Sequence[str]], int] = getattr(importlib.import_module(module), function)
    return main


def _in_process(name: str, argv: Sequence[str], capsys: pytest.CaptureFixture[str]) -> Any:
    """Run console script ``name``'s main with ``argv``; (exit code, stdout, stderr)."""
    try:
        code = _main_of(name)(list(argv))
    except SystemExit as exc:  # argparse's
        code = exc.code if isinstance(exc.code, int) else 1
    out = capsys.readouterr()
    return subprocess.CompletedProcess(argv, code, out.out, out.err)


def test_every_console_script_is_covered() -> None:
    """The executables tested here are every console script the packages declare."""
    assert set(_entry_points()) == set(NODES) | set(TOOLS)


def _file_jobs(tmp_path: Path, short_config: Any) -> list[tuple[str, str, Path, str, list[str]]]:
    """(executable, fault, its run directory, words of the message, command line)."""
    cases = _files(tmp_path, short_config)
    jobs = []
    for name in (*NODES, *TOOLS):
        for case, (path, words) in cases.items():
            section = case.split("_", 1)[-1]
            if case.startswith(("misspelt", "range")) and section != SECTION[name]:
                continue
            run = tmp_path / f"run_{name}_{case}"
            jobs.append((name, case, run, words, _command(name, path, run)))
    # the tools of the whole graph refuse a fault in any node's section, not only one
    path, words = cases["misspelt_controller"]
    for name in ("run_trials", "experiment", "identify"):
        run = tmp_path / f"run_{name}_controller"
        jobs.append((name, "misspelt_controller", run, words, _command(name, path, run)))
    return jobs


def test_faulty_parameter_files_for_every_executable(
    tmp_path: Path, short_config: Any, capsys: pytest.CaptureFixture[str]
) -> None:
    """Malformed, empty, missing, misspelt and out-of-range: exit 2, one line, no trace."""
    for name, case, run, words, argv in _file_jobs(tmp_path, short_config):
        out = _in_process(name, argv[1:], capsys)
        line = _check_one_line(out, words)
        assert line.startswith(f"{name}: invalid configuration: "), f"{name}/{case}: {line}"
        assert not run.exists(), f"{name}/{case} left {run}"


def test_bad_ros_arguments_for_every_node(
    tmp_path: Path, short_config: Any, capsys: pytest.CaptureFixture[str]
) -> None:
    """``-p`` malformed, of mixed types or an empty list, a relative namespace, a bare
    ``-p``: what rcl would refuse with a traceback of its own."""
    config = short_config(tmp_path / "cfg")
    cases = [
        (["-p", "dt:=[0.001"], "-p 'dt:=[0.001': the value is not valid YAML"),
        (["-p", "joint_names:=[1, a]"], "expected a list of one type"),
        (["-p", "realtime.cpus:=[]"], "ROS cannot type an empty list"),
        (["-r", "__ns:=rig1"], "expected an absolute namespace"),
        (["-r", "__node:=a/b"], "expected a node name"),
        (["-p"], "-p: expected a value"),
    ]
    for node in NODES:
        for args, words in cases:
            out = _in_process(node, _command(node, config, tmp_path, args)[1:], capsys)
            line = _check_one_line(out, words)
            assert line.startswith(f"{node}: invalid configuration: "), (node, args, line)


def _tool_cases(config: str, run: str) -> list[tuple[list[str], str]]:
    return [
        (
            ["experiment", "--workers", "0", "--config", config],
            "--workers: expected an integer >= 1, got '0'",
        ),
        (
            ["run_trials", "--run-dir", run, "--timeout", "-5"],
            "--timeout: expected a number of seconds > 0, got '-5'",
        ),
        (
            ["run_trials", "--run-dir", run, "--iterations", "-1"],
            "--iterations: expected an integer >= 0, got '-1'",
        ),
        (
            ["run_trials", "--run-dir", run, "--rt-priority", "100"],
            "--rt-priority: expected an integer in [0, 99], got '100'",
        ),
        (
            ["identify", "record", "--run-dir", run, "--timeout", "nan"],
            "--timeout: expected a number of seconds > 0, got 'nan'",
        ),
        (["learner_replay", "--config", config, "--bogus", "x"], "unrecognized arguments: --bogus"),
        (["controller", "--bogus"], "unrecognized arguments: --bogus"),
    ]


def test_bad_command_line_values_of_the_tools(
    tmp_path: Path, short_config: Any, capsys: pytest.CaptureFixture[str]
) -> None:
    """``--workers 0``, ``--timeout -5``, ``--iterations -1``, ``--rt-priority 100``, an
    unknown option: one line, naming the argument, what it expects and what it got."""
    run = tmp_path / "run"
    for argv, words in _tool_cases(str(short_config(tmp_path / "cfg")), str(run)):
        out = _in_process(argv[0], argv[1:], capsys)
        line = _check_one_line(out, words)
        assert line.startswith(f"{argv[0]}"), line
    assert not run.exists()


#: A node's process test starts ROS three times (the -p faults need a started node): some
#: 30-50 s on this 2-core machine under load; a tool's fails before ROS in one process.
_PROCESS_CASES = [pytest.param(n, marks=pytest.mark.slow) for n in NODES] + list(TOOLS)


@pytest.mark.parametrize("name", _PROCESS_CASES)
def test_every_executable_as_a_process(name: str, tmp_path: Path, short_config: Any) -> None:
    """The real console script, as a user starts it: a misspelt parameter in its section
    of the file; a node also ``-p`` misspelt and out of range, which only the started
    node sees (rcl reads ``-p`` values)."""
    cases = _files(tmp_path, short_config)
    run = tmp_path / "run"
    path, words = cases[f"misspelt_{SECTION[name]}"]
    jobs = [(_command(name, path, run), words)]
    if name in NODES:
        config = short_config(tmp_path / "cfg")
        typo, bad, named = FAULTS[name]
        ((key, value),) = bad.items()
        jobs += [
            (_command(name, config, run, ["-p", f"{typo}:=1.0"]), f"{name}.{typo}: unknown"),
            # node-qualified: rcl lets the file's node section win over a global -p
            (_command(name, config, run, ["-p", f"{name}:{key}:={value}"]), f"{named}: expected"),
        ]
    with ThreadPoolExecutor(max_workers=2) as pool:
        results = list(pool.map(lambda job: _run(job[0]), jobs))
    for (argv, words), out in zip(jobs, results, strict=True):
        line = _check_one_line(out, words)
        assert line.startswith(f"{name}: invalid configuration: "), (argv, line)
    assert not run.exists()
