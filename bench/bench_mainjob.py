"""Benchmark: the whole main job's wall time and memory, in lockstep and in real time.

``experiment`` (:mod:`hilc_ros.experiment`, what ``make report`` runs: two cases times
three settings, each an initial trial plus the configured iterations through the node
graph, then the analysis, plots and report) runs as a child process; its wall time is
measured. A quick run passes ``--iterations 1`` (two trials per setting instead of
eleven; the trajectory is the paper's).

Memory: while it runs, every process of its tree (the experiment itself and, for each
setting, the four nodes the orchestrator starts) is found through ``/proc`` every
:data:`POLL_S` seconds and its peak RSS read (``VmHWM`` of ``/proc/<pid>/status``: the
process's high-water mark, so the last reading, at most one poll before the process
exits, holds its peak up to then). Reported per program: the largest peak among its
processes (one per setting for a node). The child's ``wait4`` resource usage gives a
cross-check: the largest peak RSS of any process of the tree that was waited for.

Then the same experiment in real time (``--mode realtime --rt-priority 50``): it must
complete with every bag accepted, and each setting's final RMS load error is compared with
the lockstep run's (:func:`compare_modes`; the goal for the accurate model: within 1.5x).

One run each (the experiment takes minutes): these figures are single measurements, not
medians.

Run alone: ``.venv/bin/python bench/bench_mainjob.py [--quick] [--out FILE]``.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from bench_ros import peak_rss_kib, ros_env, work_dir
from bench_simulator import CONFIG, config_data
from hilc_experiment.bench import bench_parser, run_alone

#: Learning iterations of a quick run (the configuration's, 10, otherwise).
QUICK_ITERATIONS = 1
#: SCHED_FIFO priority of joint_sim and the controller in the real-time main job.
REALTIME_PRIORITY = 50
#: Longest wall time of the experiment [s] (a full run takes some minutes).
EXPERIMENT_TIMEOUT_S = 3600.0
#: Grace period after SIGINT before SIGKILL, for the experiment to stop its nodes [s].
STOP_GRACE_S = 30.0
#: Period of the memory readings of the process tree [s].
POLL_S = 0.2


# ---------------------------------------------------------------------------- /proc
def _parents() -> dict[int, int]:
    """pid -> parent pid of every process (those that vanish while read are skipped)."""
    out = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            # The command name (field 2) may hold spaces; the fields after it do not.
            out[int(entry.name)] = int(stat.rsplit(")", 1)[1].split()[1])
    return out


def descendants(root: int) -> list[int]:
    """Every process below ``root`` (children, grandchildren, ...)."""
    children: dict[int, list[int]] = {}
    for pid, parent in _parents().items():
        children.setdefault(parent, []).append(pid)
    found, todo = [], list(children.get(root, []))
    while todo:
        pid = todo.pop()
        found.append(pid)
        todo.extend(children.get(pid, []))
    return found


def program(pid: int) -> str | None:
    """The program a process runs: the script's name for ``python script``, else argv[0]."""
    try:
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except OSError:
        return None
    names = [Path(a.decode(errors="replace")).name for a in argv if a]
    if not names:
        return None
    if names[0].startswith("python") and len(names) > 1 and not names[1].startswith("-"):
        return names[1]
    return names[0]


class TreeMemory:
    """The largest peak RSS per program over the processes of a tree, polled.

    Parameters
    ----------
    root
        The tree's root process (included).
    """

    def __init__(self, root: int) -> None:
        self.root = root
        self.peak_kib: dict[str, int] = {}
        self._pids: dict[str, set[int]] = {}

    def poll(self) -> None:
        """Read the peak RSS of every process of the tree now."""
        for pid in [self.root, *descendants(self.root)]:
            name = program(pid)
            value = peak_rss_kib(pid)
            if name is None or value is None:
                continue
            key = "experiment" if pid == self.root else name
            self.peak_kib[key] = max(value, self.peak_kib.get(key, 0))
            self._pids.setdefault(key, set()).add(pid)

    def processes(self) -> dict[str, int]:
        """Program -> how many of its processes were seen."""
        return {name: len(pids) for name, pids in self._pids.items()}


# ---------------------------------------------------------------------------- the run
def _wait4(pid: int, timeout_s: float, memory: TreeMemory) -> tuple[int, Any]:
    """Wait for child ``pid``, polling its tree's memory; its wait status and usage."""
    deadline = time.monotonic() + timeout_s
    while True:
        done, status, usage = os.wait4(pid, os.WNOHANG)
        if done == pid:
            return status, usage
        memory.poll()
        if time.monotonic() > deadline:
            raise TimeoutError(f"experiment still running after {timeout_s:g} s")
        time.sleep(POLL_S)


def _experiment(
    config: Path, out: Path, iterations: int | None, log: Path, extra: Sequence[str] = ()
) -> dict[str, Any]:
    """Run ``experiment`` as a child process: wall time, success, memory of its tree.

    A failed run (non-zero exit) is reported with the last line of its output, and
    ``wall_s`` is then the time until it failed.
    """
    argv = [str(Path(sys.executable).parent / "experiment"), "--config", str(config)]
    argv += ["--out", str(out), *extra]
    if iterations is not None:
        argv += ["--iterations", str(iterations)]
    env = ros_env(log.parent)
    log.parent.mkdir(parents=True, exist_ok=True)
    with log.open("wb") as sink:
        t0 = time.perf_counter()
        proc = subprocess.Popen(argv, stdout=sink, stderr=subprocess.STDOUT, env=env)
        memory = TreeMemory(proc.pid)
        try:
            status, usage = _wait4(proc.pid, EXPERIMENT_TIMEOUT_S, memory)
        except BaseException:
            # Ctrl-C or the timeout: SIGINT lets the experiment stop its nodes itself.
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(STOP_GRACE_S)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            raise
        wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)  # reaped by wait4, not by Popen
    error = None
    if proc.returncode != 0:
        # Kept in the results (the memory figures stand on their own): the last line of
        # the experiment's output says why it failed.
        lines = log.read_text(errors="replace").splitlines()
        error = f"exit code {proc.returncode}: {lines[-1] if lines else 'no output'}"
    return {
        "argv": argv[1:],
        "ok": error is None,
        "error": error,
        "wall_s": wall,
        "cpu_s": usage.ru_utime + usage.ru_stime,
        "peak_rss_kib": memory.peak_kib,
        "processes": memory.processes(),
        # Linux: the largest maxrss of the child and of every descendant it waited for.
        "wait4_max_rss_kib": int(usage.ru_maxrss),
    }


def run(
    quick: bool = False, say: Callable[[str], None] = print, workdir: Path | None = None
) -> dict[str, Any]:
    """The whole experiment, timed, with the memory of its processes.

    Parameters
    ----------
    quick
        One learning iteration instead of the configuration's.
    say
        Progress messages.
    workdir
        Where the runs and the report go (kept); temporary if None.

    Returns
    -------
    dict
        See the ``main_job`` section of ``bench/run_all.py``'s schema.
    """
    configured = int(config_data()["experiment"]["ros__parameters"]["iterations"])
    iterations = QUICK_ITERATIONS if quick else configured
    shorten = QUICK_ITERATIONS if quick else None
    with work_dir(workdir, "mainjob") as work:
        say(f"    the experiment ({'shortened: ' if quick else ''}{iterations} iterations)")
        experiment = _experiment(CONFIG, work / "report", shorten, work / "experiment.log")
        say(f"    the experiment in real time (SCHED_FIFO {REALTIME_PRIORITY} where permitted)")
        realtime = _experiment(
            CONFIG,
            work / "report_rt",
            shorten,
            work / "experiment_rt.log",
            ["--mode", "realtime", "--rt-priority", str(REALTIME_PRIORITY)],
        )
        if experiment["ok"] and realtime["ok"]:
            realtime["against_lockstep"] = compare_modes(
                work / "report" / "results.json", work / "report_rt" / "results.json"
            )
    return {
        "shortened": quick,
        "iterations": iterations,
        "configured_iterations": configured,
        "experiment": experiment,
        "realtime": realtime,
    }


def compare_modes(lockstep: Path, realtime: Path) -> dict[str, Any]:
    """Per case and setting: the final RMS load error in real time against lockstep, and
    the real-time trials' counts (late, missing commands, lost samples)."""
    a, b = (json.loads(p.read_text()) for p in (lockstep, realtime))
    out: dict[str, Any] = {}
    for case, case_data in b["cases"].items():
        for key, run in case_data["settings"].items():
            rt = max(run["iterations"][-1]["load_rms"])
            ls = max(a["cases"][case]["settings"][key]["iterations"][-1]["load_rms"])
            counts = [m.get("counts", {}) for m in run["iterations"]]
            out[f"{case}/{key}"] = {
                "trials": len(run["iterations"]),
                "final_rms_realtime": rt,
                "final_rms_lockstep": ls,
                "ratio": rt / ls,
                **{
                    name: sum(int(c.get(name, 0)) for c in counts)
                    for name in ("commands_late", "commands_missing", "samples_lost")
                },
            }
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """CLI."""
    args = bench_parser(__doc__, Path("bench/mainjob.json")).parse_args(argv)
    results = run_alone(run, args.quick, args.out, args.keep_dir)
    for mode in ("experiment", "realtime"):
        e = results[mode]
        state = "" if e["ok"] else f" FAILED ({e['error']})"
        print(f"{mode}: {e['wall_s']:.1f} s{state}")
        for name, kib in e["peak_rss_kib"].items():
            count = e["processes"][name]
            print(f"  {name:12s} peak RSS {kib / 1024:.0f} MiB ({count} process(es))")
    for key, c in results["realtime"].get("against_lockstep", {}).items():
        print(
            f"{key:36s} final RMS {c['final_rms_realtime']:.3e} (lockstep "
            f"{c['final_rms_lockstep']:.3e}, x{c['ratio']:.2f}); late {c['commands_late']}, "
            f"missing {c['commands_missing']}, lost {c['samples_lost']}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
