"""Run every hilc benchmark, print a table, and write ``bench/results.json``.

``.venv/bin/python bench/run_all.py --out bench/results.json [--quick]`` (``make bench``
runs the full suite, some 17 minutes on a 2-core machine, 10 of them the real-time
section). Each figure is the median over repeated runs (the main job's excepted: one run),
and each comparison is a ratio of figures measured in the same run. ``--quick`` repeats
less, runs the real-time loop for 10 s instead of 60 s and the main job with one learning
iteration instead of ten.

Before each section the suite waits (``--idle-wait``, 120 s at most) until the CPUs are
idle: other processes on a 2-core machine would skew every figure; whether it was idle is
recorded. Every ROS process of the suite keeps DDS on loopback
(:func:`hilc_ros.protocol.network.configure_ros_network`) in a domain of its own: ``--domain-id``,
or the first of a few candidates (from the process id) in which no other node is seen.

Sections (``--only`` selects some):

1. ``learner``: ``bench_learner.run()``, hilc's update (both stages, 4300 samples) for 1
   and 6 joints against a textbook lifted-matrix ILC; ``ratio_6_over_1_joint`` from the
   two timed alternately.
2. ``simulator``: ``bench_simulator.run()``, JointSimulator in closed and open loop, 1 and
   6 joints, against ``solve_ivp`` on the same equations at matched accuracy;
   ``same_run``: 1 and 6 joints timed alternately, with the batched-numpy floor.
3. ``ros_lockstep``: ``bench_ros.run()``, lockstep trials through the joint_sim and
   controller nodes against the raw rclpy round-trip rate.
4. ``realtime``: ``bench_realtime.run()``, joint_sim and the controller in real time
   with each hardening measure alone and all together, against a bare rclpy timer and
   the machine floor (a bare SCHED_FIFO loop); keys in ``bench_realtime.run``'s docstring.
5. ``main_job``:
    ``shortened`` (true with --quick), ``iterations``, ``configured_iterations``;
    ``realtime``: the same record for ``experiment --mode realtime --rt-priority 50``,
    with ``against_lockstep`` (per ``case/setting``: ``final_rms_realtime``,
    ``final_rms_lockstep``, ``ratio``, ``trials`` and the summed ``commands_late``,
    ``commands_missing``, ``samples_lost``);
    ``experiment``: ``argv``, ``ok``, ``error`` (null, or why it failed; ``wall_s`` is then
    the time to the failure), ``wall_s``, ``cpu_s`` (the tree's, from wait4),
    ``peak_rss_kib`` (program -> the largest VmHWM among its processes: ``experiment``
    itself, ``joint_sim``, ``controller``, ``recorder``, ``learner``, ...),
    ``processes`` (program -> how many were seen), ``wait4_max_rss_kib`` (cross-check:
    the largest maxrss of the tree).
6. ``multihost``: ``bench_multihost.run()``, lockstep trials of the whole graph with the
   robot's and the workstation's nodes in two network namespaces (root only; else
   ``skipped``) against all of them in one, in the same run; keys in its docstring.
7. ``drive``: ``bench_drive.run()``, learning on the emulated ros2_control robot against
   lockstep in the same run, with stamp jitter and dropped samples, the safety rules'
   latencies, the command path's delay offline; keys in its docstring.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import subprocess
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

from hilc_experiment.bench import package_versions
from hilc_ros.protocol.network import TEST_DOMAIN_IDS, configure_ros_network, session_domain_id

ROOT = Path(__file__).resolve().parents[1]
SCHEMA = "hilc.bench/1"
SECTIONS = ("learner", "simulator", "ros_lockstep", "realtime", "main_job", "multihost", "drive")
#: Repeats of the learner update (it takes milliseconds).
LEARNER_REPEATS = 20
#: CPU busy fraction under which the machine counts as idle before a section.
IDLE_BUSY = 0.15
#: Domains tried before giving up on finding one without other nodes.
DOMAIN_CANDIDATES = 8


def say(text: str) -> None:
    """A progress line (flushed: the suite runs for minutes)."""
    print(text, flush=True)


# ---------------------------------------------------------------------------- context
def choose_domain(requested: int | None) -> int:
    """``requested``, or the first candidate domain in which no node is running."""
    if requested is not None:
        return requested
    from bench_ros import foreign_nodes

    first = session_domain_id()
    ids = list(TEST_DOMAIN_IDS)
    start = ids.index(first)
    for offset in range(DOMAIN_CANDIDATES):
        domain = ids[(start + offset * 7) % len(ids)]
        names = foreign_nodes(domain)
        if not names:
            return domain
        say(f"domain {domain} is in use ({', '.join(names)}); trying another")
    raise RuntimeError(f"no free ROS domain among {DOMAIN_CANDIDATES} candidates; use --domain-id")


def _cpu_times() -> tuple[int, int]:
    """(busy, total) jiffies of all CPUs since boot (``/proc/stat``)."""
    fields = [int(v) for v in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    idle = fields[3] + fields[4]  # idle + iowait
    total = sum(fields[:8])  # without guest time, which is counted in user already
    return total - idle, total


def wait_for_idle(
    max_wait_s: float, busy_below: float = IDLE_BUSY, run_s: int = 3
) -> dict[str, Any]:
    """Wait until the machine is nearly idle (others' processes would skew every figure).

    Idle: the CPUs were busy less than ``busy_below`` of the time in each of ``run_s``
    consecutive seconds. Gives up after ``max_wait_s`` (the section then runs anyway,
    and the record says so).

    Returns
    -------
    dict
        ``waited_s``, ``idle`` (reached), ``busy`` (the fraction in the last second).
    """
    t0 = time.monotonic()
    quiet = 0
    busy = 1.0
    before = _cpu_times()
    while True:
        time.sleep(1.0)
        after = _cpu_times()
        busy = (after[0] - before[0]) / max(after[1] - before[1], 1)
        before = after
        quiet = quiet + 1 if busy < busy_below else 0
        if quiet >= run_s or time.monotonic() - t0 >= max_wait_s:
            return {"waited_s": time.monotonic() - t0, "idle": quiet >= run_s, "busy": busy}


def _git() -> dict[str, Any]:
    def git(*args: str) -> str:
        return subprocess.run(
            ["git", *args], cwd=ROOT, capture_output=True, text=True, check=False
        ).stdout.strip()

    return {"commit": git("rev-parse", "HEAD"), "dirty": bool(git("status", "--porcelain"))}


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


# ---------------------------------------------------------------------------- sections
def _section(name: str, quick: bool, keep: Path | None) -> dict[str, Any]:
    """Run one section (imports are here: each module is loaded only when needed)."""
    if name == "learner":
        import bench_learner

        result: dict[str, Any] = bench_learner.run(LEARNER_REPEATS)
        return result
    if name == "simulator":
        import bench_simulator

        return bench_simulator.run(quick)
    if name == "ros_lockstep":
        import bench_ros

        return bench_ros.run(quick, say, keep)
    if name == "realtime":
        import bench_realtime

        return bench_realtime.run(quick, say, keep)
    if name == "multihost":
        import bench_multihost

        return bench_multihost.run(quick, say, keep)
    if name == "drive":
        import bench_drive

        return bench_drive.run(quick, say, keep)
    import bench_mainjob

    return bench_mainjob.run(quick, say, keep)


def _worst_accurate_ratio(main_job: dict[str, Any]) -> float:
    """The largest final-RMS ratio real time / lockstep of the accurate model (inf if the
    real-time main job did not complete)."""
    ratios = [
        c["ratio"]
        for key, c in main_job["realtime"].get("against_lockstep", {}).items()
        if key.startswith("accurate/")
    ]
    return max(ratios) if ratios else float("inf")


def goals(sections: dict[str, Any]) -> list[dict[str, Any]]:
    """Every goal of the brief with its measured value (absent sections are skipped)."""
    rows: list[tuple[str, str, Callable[[dict[str, Any]], float], float, str]] = [
        (
            "learner update, 1 joint [ms]",
            "learner",
            lambda s: s["hilc_update_1_joint_ms"]["median"],
            20.0,
            "<=",
        ),
        (
            "learner update, 6 joints [ms]",
            "learner",
            lambda s: s["hilc_update_6_joint_ms"]["median"],
            100.0,
            "<=",
        ),
        (
            "learner update, 6 joints / 1 joint (same run)",
            "learner",
            lambda s: s["ratio_6_over_1_joint"]["of_medians"],
            2.0,
            "<=",
        ),
        (
            "simulator, 1 joint, open loop [x real time]",
            "simulator",
            lambda s: s["joints"]["1"]["open_loop_rtf"],
            20.0,
            ">=",
        ),
        (
            "simulator, 1 joint, closed loop [x real time]",
            "simulator",
            lambda s: s["joints"]["1"]["closed_loop_rtf"],
            20.0,
            ">=",
        ),
        (
            "simulator, 6 joints, closed loop, same run [x real time]",
            "simulator",
            lambda s: s["same_run"]["rtf"]["closed_6"],
            20.0,
            ">=",
        ),
        ("lockstep through ROS [x real time]", "ros_lockstep", lambda s: s["rtf"], 2.5, ">="),
        (
            "late or missing commands (hardening all)",
            "realtime",
            lambda s: s["variants"]["all"]["bad_percent"],
            0.1,
            "<=",
        ),
        (
            "tick period p99.9 (hardening all)",
            "realtime",
            lambda s: s["variants"]["all"]["period_p99_9_ms"],
            1.5,
            "<=",
        ),
        (
            "real-time main job: worst accurate-model final RMS / lockstep",
            "main_job",
            _worst_accurate_ratio,
            1.5,
            "<=",
        ),
        (
            "lockstep rate / raw round-trip rate",
            "ros_lockstep",
            lambda s: s["fraction_of_raw_rate"],
            0.70,
            ">=",
        ),
    ]
    rows += [
        (
            "drive: final load RMS / lockstep's (same run)",
            "drive",
            lambda s: s["learning"]["final_over_lockstep"],
            1.5,
            "<=",
        ),
        (
            "drive, jitter and drops: final load RMS / lockstep's",
            "drive",
            lambda s: s["imperfections"]["final_over_lockstep"],
            1.5,
            "<=",
        ),
        (
            "drive: |trial 0 RMS / lockstep trial 0's - 1|",
            "drive",
            lambda s: abs(s["learning"]["trial0_over_lockstep"] - 1.0),
            0.05,
            "<=",
        ),
        (
            "drive: worst start deviation over the hold [load counts]",
            "drive",
            lambda s: s["learning"]["worst_start_counts"]["load"],
            1.0,
            "<=",
        ),
        (
            "drive: watchdog, last sample to zero torque [ms]",
            "drive",
            lambda s: s["safety"]["watchdog_ms"],
            3.0,
            "<=",
        ),
        (
            "drive: stop to abort [samples]",
            "drive",
            lambda s: s["safety"]["stop_samples"],
            2.0,
            "<=",
        ),
    ]
    rows.append(
        (
            "lockstep rate, two hosts / one host",
            "multihost",
            lambda s: s["two_hosts_fraction"],
            0.90,
            ">=",
        )
    )
    out = []
    for label, section, value_of, limit, comparison in rows:
        if section not in sections or "skipped" in sections[section]:
            continue
        value = float(value_of(sections[section]))
        met = value <= limit if comparison == "<=" else value >= limit
        out.append(
            {
                "name": label,
                "section": section,
                "value": value,
                "limit": limit,
                "comparison": comparison,
                "met": met,
            }
        )
    return out


# ---------------------------------------------------------------------------- the table
def _fmt(value: Any, digits: int = 2) -> str:
    if value is None:
        return "-"
    if isinstance(value, str):
        return value
    if isinstance(value, int):
        return str(value)
    return f"{value:.{digits}f}" if abs(value) < 1e5 else f"{value:.3g}"


def table(results: dict[str, Any]) -> str:
    """The figures as a plain-text table: what, hilc, baseline, ratio, goal, met."""
    s = results["sections"]
    rows: list[tuple[str, Any, Any, Any, str]] = []
    goal = {g["name"]: g for g in results["goals"]}

    def mark(name: str) -> str:
        g = goal.get(name)
        if g is None:
            return ""
        return f"{g['comparison']} {g['limit']:g}: {'met' if g['met'] else 'NOT met'}"

    if "learner" in s:
        le = s["learner"]
        h1, h6 = le["hilc_update_1_joint_ms"]["median"], le["hilc_update_6_joint_ms"]["median"]
        lb = le["lifted_update_1_joint_ms"]["median"]
        name = "learner update, 1 joint [ms]"
        rows.append((name, h1, lb, lb / h1, mark(name)))
        rows.append(
            (
                "learner update, 6 joints [ms] (baseline: 6 x 1)",
                h6,
                le["lifted_6_joint_estimate_ms"],
                le["lifted_6_joint_estimate_ms"] / h6,
                mark("learner update, 6 joints [ms]"),
            )
        )
        name = "learner update, 6 joints / 1 joint (same run)"
        rows.append((name, le["ratio_6_over_1_joint"]["of_medians"], None, None, mark(name)))
    if "simulator" in s:
        for n, e in s["simulator"]["joints"].items():
            ivp = e["solve_ivp"]
            rows.append(
                (
                    f"simulator, {n} joint(s), open loop [x real time]",
                    e["open_loop_rtf"],
                    ivp["rtf"],
                    e["speedup_open_loop_over_solve_ivp"],
                    mark(f"simulator, {n} joint, open loop [x real time]"),
                )
            )
            rows.append(
                (
                    f"simulator, {n} joint(s), closed loop [x real time]",
                    e["closed_loop_rtf"],
                    None,
                    None,
                    mark(f"simulator, {n} joint, closed loop [x real time]"),
                )
            )
            rows.append(
                (
                    f"  error [encoder counts] (solve_ivp {ivp['method']} rtol {ivp['rtol']:g})",
                    e["joint_sim_error"]["max"],
                    ivp["error"]["max"],
                    None,
                    "",
                )
            )
        same = s["simulator"].get("same_run")
        if same is not None:
            rtf = same["rtf"]
            name = "simulator, 6 joints, closed loop, same run [x real time]"
            rows.append(
                (
                    "simulator, same run: 1 joint, closed loop [x real time]",
                    rtf["closed_1"],
                    None,
                    None,
                    "",
                )
            )
            rows.append(
                (name, rtf["closed_6"], None, rtf["closed_1"] / rtf["closed_6"], mark(name))
            )
            rows.append(
                (
                    "simulator, same run: 1 joint, open loop [x real time]",
                    rtf["open_1"],
                    None,
                    None,
                    "",
                )
            )
            rows.append(
                (
                    "simulator, same run: 6 joints, open loop [x real time]",
                    rtf["open_6"],
                    None,
                    rtf["open_1"] / rtf["open_6"],
                    "",
                )
            )
            rows.append(
                (
                    "  batched-numpy floor, 6 joints [x real time]",
                    rtf["floor_6"],
                    None,
                    None,
                    "",
                )
            )
    if "ros_lockstep" in s:
        r = s["ros_lockstep"]
        name = "lockstep through ROS [x real time]"
        rows.append((name, r["rtf"], None, None, mark(name)))
        rows.append(
            (
                "lockstep rate [samples/s] vs raw round trips/s",
                r["samples_per_s"],
                r["raw_round_trip"]["rate_hz"]["median"],
                r["fraction_of_raw_rate"],
                mark("lockstep rate / raw round-trip rate"),
            )
        )
        alone = r.get("sim_node_alone")
        if isinstance(alone, dict) and "rtf" in alone:
            rows.append(("  joint_sim node alone [x real time]", alone["rtf"], None, None, ""))
    if "realtime" in s:
        rt = s["realtime"]
        b, floor = rt["bare_timer"], rt["machine_floor"]
        for variant, v in rt["variants"].items():
            for key, label in (
                ("period_p50_ms", "p50"),
                ("period_p99_ms", "p99"),
                ("period_p99_9_ms", "p99.9"),
                ("period_max_ms", "max"),
            ):
                name = f"real-time ({variant}) controller tick period {label} [ms]"
                goal = mark("tick period p99.9 (hardening all)") if variant == "all" else ""
                rows.append((name, v[key], b[key], None, goal if label == "p99.9" else ""))
            name = f"real-time ({variant}) commands late or missing [% of samples]"
            goal = mark("late or missing commands (hardening all)") if variant == "all" else ""
            rows.append((name, v["bad_percent"], floor["late_percent"], None, goal))
            rows.append(
                (
                    f"real-time ({variant}) controller CPU per tick [us]",
                    v["controller_cpu_us_per_tick"],
                    None,
                    None,
                    "",
                )
            )
            rows.append(
                (
                    f"real-time ({variant}) graph CPU [% of a core]",
                    v["graph_cpu_percent"],
                    None,
                    None,
                    "",
                )
            )
    if "main_job" in s:
        m = s["main_job"]
        e = m["experiment"]
        label = "main job: experiment wall time [s]" + (" (shortened)" if m["shortened"] else "")
        rows.append((label, e["wall_s"], None, None, "" if e["ok"] else "FAILED (see errors)"))
        rt = m.get("realtime")
        if rt is not None:
            rows.append(
                (
                    "main job in real time: wall time [s]",
                    rt["wall_s"],
                    e["wall_s"],
                    rt["wall_s"] / e["wall_s"],
                    "" if rt["ok"] else "FAILED (see errors)",
                )
            )
            worst = mark("real-time main job: worst accurate-model final RMS / lockstep")
            for key, c in rt.get("against_lockstep", {}).items():
                rows.append(
                    (
                        f"  {key} final RMS real time / lockstep",
                        c["final_rms_realtime"],
                        c["final_rms_lockstep"],
                        c["ratio"],
                        worst if key.startswith("accurate/") else "",
                    )
                )
        for name, kib in sorted(e["peak_rss_kib"].items(), key=lambda item: -item[1]):
            count = e["processes"][name]
            rows.append(
                (f"  peak RSS {name} [MiB] ({count} process(es))", kib / 1024, None, None, "")
            )
    if "multihost" in s and "skipped" not in s["multihost"]:
        mh = s["multihost"]["layouts"]
        base = mh["one_host"]["samples_per_s"]
        for layout, label in (
            ("two_hosts", "lockstep rate, two hosts / one host"),
            ("split_loop", "lockstep rate, control loop across hosts / one host"),
        ):
            rate = mh[layout]["samples_per_s"]
            rows.append((f"{label} [samples/s]", rate, base, rate / base, mark(label)))
    head = f"{'figure':56s} {'hilc':>10s} {'baseline':>10s} {'ratio':>8s}  goal"
    lines = [head, "-" * len(head)]
    for label, value, base, ratio, g in rows:
        lines.append(f"{label:56s} {_fmt(value):>10s} {_fmt(base):>10s} {_fmt(ratio):>8s}  {g}")
    return "\n".join(lines)


# ---------------------------------------------------------------------------- main
def _run_section(name: str, args: argparse.Namespace, results: dict[str, Any]) -> None:
    """Run one section into ``results`` (``sections`` or, if it failed, ``errors``)."""
    say(f"[{name}]")
    idle = wait_for_idle(args.idle_wait)
    if not idle["idle"]:
        say(f"  the machine is busy ({100 * idle['busy']:.0f} % CPU); running anyway")
    load_before = os.getloadavg()[0]
    t0 = time.perf_counter()
    try:
        section = _section(name, args.quick, args.keep_dir)
    except Exception as exc:  # a failed section must not lose the others' figures
        results["errors"][name] = f"{type(exc).__name__}: {exc}"
        say(f"  FAILED: {results['errors'][name]}")
        traceback.print_exc()
        return
    if name == "main_job":
        for mode in ("experiment", "realtime"):
            if not section[mode]["ok"]:
                results["errors"][f"main_job.{mode}"] = section[mode]["error"]
                say(f"  the {mode} experiment FAILED: {section[mode]['error']}")
    section["wall_time_s"] = time.perf_counter() - t0
    section["load_average"] = {"before": load_before, "after": os.getloadavg()[0]}
    section["idle_wait"] = idle
    results["sections"][name] = section
    say(f"  done in {section['wall_time_s']:.0f} s")


def _finish(results: dict[str, Any], out: Path, started: float) -> None:
    """Goals, the JSON file (written atomically) and the table."""
    results["machine"]["load_average_end"] = list(os.getloadavg())
    results["wall_time_s"] = time.perf_counter() - started
    results["goals"] = goals(results["sections"])
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp")
    tmp.write_text(json.dumps(results, indent=2) + "\n")
    os.replace(tmp, out)
    print()
    print(table(results))
    machine = results["machine"]
    print(
        f"\n{machine['cpus']} CPUs, load average (1 min) {machine['load_average_start'][0]:.2f} "
        f"at the start, {machine['load_average_end'][0]:.2f} at the end; "
        f"{results['wall_time_s']:.0f} s"
    )
    print(f"wrote {out}")


def main(argv: list[str] | None = None) -> int:
    """CLI; exit code 1 if a section failed, 130 if interrupted (figures so far written)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results.json")
    parser.add_argument("--quick", action="store_true", help="fewer repeats, shorter runs")
    parser.add_argument("--only", nargs="+", choices=SECTIONS, help="run these sections only")
    parser.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID (1..101)")
    parser.add_argument("--keep-dir", type=Path, default=None, help="keep logs and runs here")
    parser.add_argument(
        "--idle-wait",
        type=float,
        default=120.0,
        help="before each section, wait up to this long [s] for the CPUs to be idle",
    )
    args = parser.parse_args(argv)

    configure_ros_network()  # loopback before anything can start DDS
    domain = choose_domain(args.domain_id)
    configure_ros_network(domain_id=domain)
    started = time.perf_counter()
    results: dict[str, Any] = {
        "schema": SCHEMA,
        "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "quick": args.quick,
        "git": _git(),
        "domain_id": domain,
        "machine": {
            "cpus": os.cpu_count(),
            "cpu_model": _cpu_model(),
            "python": platform.python_version(),
            "platform": platform.platform(),
            "load_average_start": list(os.getloadavg()),
        },
        "package_versions": package_versions(),
        "sections": {},
        "errors": {},
    }
    say(f"hilc benchmarks ({'quick' if args.quick else 'full'}), ROS domain {domain}")
    try:
        for name in args.only or SECTIONS:
            _run_section(name, args, results)
    except KeyboardInterrupt:
        # Keep what was measured (the sections stopped their processes in finally).
        results["errors"]["interrupted"] = "KeyboardInterrupt"
        say("interrupted: writing the figures measured so far")
    _finish(results, args.out, started)
    if "interrupted" in results["errors"]:
        return 130
    return 1 if results["errors"] else 0


if __name__ == "__main__":
    raise SystemExit(main())
