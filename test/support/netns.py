"""Hosts as network namespaces (root only): a lab of "hosts" on a bridge of their own.

:class:`Lab` makes one network namespace per host and one more for an Ethernet bridge,
joins each host to the bridge with a veth pair and gives it an address of the lab's
subnet. Nothing is added to the root namespace: every link is created inside the lab's
namespaces (``ip -n``), so the hosts reach each other and nothing else, and a frame that
shows up on the machine's real interface cannot come from them. Fast DDS treats each
namespace as a host of its own (shared memory is not used between them).

Discovery between the hosts: the project's LOCALHOST range plus ``ROS_STATIC_PEERS``, the
other hosts' addresses (unicast; no multicast route needed, and a process sends discovery
to nothing but the listed peers). This is the deployment guide's recipe
(docs/DEPLOYMENT.md).

Clean-up, always: :meth:`Lab.close` (a fixture's finalizer) and an ``atexit`` hook delete
the namespaces; :func:`remove_stale` deletes namespaces of earlier lab processes that
died without it. Fast DDS's shared-memory files in ``/dev/shm`` are shared across
namespaces and a killed participant leaves its files behind: the lab records the
``/dev/shm`` files its processes map and removes those left once they have exited,
never anyone else's.
"""

from __future__ import annotations

import atexit
import contextlib
import os
import secrets
import subprocess
import threading
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

from hilc_ros.protocol.network import DISCOVERY_VARS

#: Prefix of every namespace a lab makes: ``hilc-<creator pid>-<random>-<host>``.
PREFIX = "hilc-"
NETNS_DIR = Path("/run/netns")
SHM_DIR = Path("/dev/shm")
#: Fast DDS's shared-memory segments and port lock files (nothing else is ever removed).
FASTDDS_SHM = f"{SHM_DIR}/fastrtps_"
_SHM_POLL_S = 0.5


class LabError(RuntimeError):
    """A namespace, link or address could not be made."""


def _ip(*args: str) -> None:
    result = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30)
    if result.returncode != 0:
        raise LabError(f"ip {' '.join(args)}: exit {result.returncode}: {result.stderr.strip()}")


def not_permitted() -> str | None:
    """Why this process cannot make network namespaces (None: it can).

    Tries for real: a probe namespace is added and deleted.
    """
    if os.geteuid() != 0:
        return "network namespaces need root (ip netns add)"
    probe = f"{PREFIX}{os.getpid()}-probe"
    try:
        _ip("netns", "add", probe)
    except FileNotFoundError:
        return "no ip command (iproute2)"
    except LabError as exc:
        return f"ip netns is not permitted here: {exc}"
    try:
        _ip("-n", probe, "link", "add", "hilc-probe0", "type", "bridge")
    except LabError as exc:
        return f"cannot make a bridge inside a namespace: {exc}"
    finally:
        subprocess.run(["ip", "netns", "del", probe], capture_output=True, timeout=30)
    return None


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale(before: float | None = None) -> list[str]:
    """Delete the lab namespaces of processes that no longer run; their names.

    A namespace counts as stale when its creator (the pid in its name) is gone and it was
    made before ``before`` (a time.time(); default now): a lab of a live process, such
    as a concurrent test session, is never touched.
    """
    before = time.time() if before is None else before
    removed = []
    for path in sorted(NETNS_DIR.glob(f"{PREFIX}*")):
        parts = path.name[len(PREFIX) :].split("-")
        if not parts[0].isdigit() or _pid_alive(int(parts[0])):
            continue
        try:
            if path.stat().st_mtime >= before:
                continue
        except OSError:
            continue
        subprocess.run(["ip", "netns", "del", path.name], capture_output=True, timeout=30)
        removed.append(path.name)
    return removed


def _tree(pid: int) -> list[int]:
    """``pid`` and its descendants (the nodes ``run_trials`` starts, say)."""
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        for task in Path(f"/proc/{p}/task").glob("*"):
            try:
                todo.extend(int(c) for c in (task / "children").read_text().split())
            except OSError:
                continue
    return out


def _shm_files(pid: int) -> set[str]:
    """The Fast DDS files in /dev/shm that process ``pid`` maps or holds open."""
    found: set[str] = set()
    try:
        for line in Path(f"/proc/{pid}/maps").read_text().splitlines():
            parts = line.split(maxsplit=5)
            path = parts[5] if len(parts) == 6 else ""
            if path.startswith(FASTDDS_SHM):
                found.add(path.split(" (deleted)")[0])
        for fd in Path(f"/proc/{pid}/fd").iterdir():
            try:
                target = os.readlink(fd)
            except OSError:
                continue
            if target.startswith(FASTDDS_SHM):
                found.add(target)
    except OSError:
        pass
    return found


def _shm_in_use() -> set[str]:
    """The Fast DDS files in /dev/shm that any live process maps or holds open."""
    found: set[str] = set()
    for proc in Path("/proc").glob("[0-9]*"):
        found |= _shm_files(int(proc.name))
    return found


class Lab:
    """Hosts as network namespaces on a bridge that lives in a namespace of its own.

    Parameters
    ----------
    hosts
        Host names (short: they end the namespaces' names).
    subnet
        The first three octets of the lab's /24 (host i gets ``.<i + 1>``).

    Raises
    ------
    LabError
        If a namespace, link or address cannot be made (what was made is deleted).
    """

    def __init__(self, hosts: Sequence[str], subnet: str = "10.77.0") -> None:
        self.tag = f"{PREFIX}{os.getpid()}-{secrets.token_hex(3)}"
        self.bridge_ns = f"{self.tag}-br"
        self.hosts = tuple(hosts)
        self.namespaces = {h: f"{self.tag}-{h}" for h in self.hosts}
        self.addresses = {h: f"{subnet}.{i + 1}" for i, h in enumerate(self.hosts)}
        #: The host side of each host's link, and the bridge inside the bridge namespace.
        self.interface, self.bridge = "hilc0", "br0"
        #: The bridge's port of each host (in the bridge namespace): where a sniffer sees
        #: the frames between hosts (the bridge device itself sees only its own).
        self.ports = {h: f"port{i}" for i, h in enumerate(self.hosts)}
        self._made: list[str] = []
        self._procs: list[subprocess.Popen[bytes]] = []
        self._shm: set[str] = set()
        self._shm_before = {p.name for p in SHM_DIR.glob("*")} if SHM_DIR.is_dir() else set()
        self._stop = threading.Event()
        self._watch = threading.Thread(target=self._watch_shm, name="lab-shm", daemon=True)
        atexit.register(self.close)
        try:
            self._build()
        except BaseException:
            self.close()
            raise
        self._watch.start()

    def _add(self, name: str) -> None:
        _ip("netns", "add", name)
        self._made.append(name)

    def _build(self) -> None:
        self._add(self.bridge_ns)
        _ip("-n", self.bridge_ns, "link", "add", self.bridge, "type", "bridge")
        _ip("-n", self.bridge_ns, "link", "set", self.bridge, "up")
        for host in self.hosts:
            ns = self.namespaces[host]
            self._add(ns)
            port = self.ports[host]
            # Both ends are created inside the lab: the root namespace never holds them.
            _ip(
                "-n", self.bridge_ns, "link", "add", port, "type", "veth",
                "peer", "name", self.interface, "netns", ns,
            )  # fmt: skip
            _ip("-n", self.bridge_ns, "link", "set", port, "master", self.bridge, "up")
            _ip("-n", ns, "addr", "add", f"{self.addresses[host]}/24", "dev", self.interface)
            _ip("-n", ns, "link", "set", "lo", "up")
            _ip("-n", ns, "link", "set", self.interface, "up")

    # -- processes
    def env(self, host: str, base: Mapping[str, str] | None = None) -> dict[str, str]:
        """The environment of a process on ``host``: the deployment guide's discovery.

        ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and ``ROS_STATIC_PEERS`` = the other
        hosts' addresses; other discovery settings of ``base`` (default os.environ) are
        dropped, ``ROS_DOMAIN_ID`` is kept.
        """
        env = {k: v for k, v in (os.environ if base is None else base).items()}
        for key in DISCOVERY_VARS:
            env.pop(key, None)
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        env["ROS_STATIC_PEERS"] = ";".join(a for h, a in self.addresses.items() if h != host)
        env["PYTHONUNBUFFERED"] = "1"
        return env

    def command(self, host: str, argv: Sequence[str]) -> list[str]:
        """``argv`` run on ``host`` (``ip netns exec``, which execs: same pid)."""
        return ["ip", "netns", "exec", self.namespaces[host], *argv]

    def popen(
        self,
        host: str,
        argv: Sequence[str],
        log: Path,
        env: Mapping[str, str] | None = None,
    ) -> subprocess.Popen[bytes]:
        """Start ``argv`` on ``host`` (its own session), stdout and stderr to ``log``."""
        log.parent.mkdir(parents=True, exist_ok=True)
        with log.open("ab") as out:
            proc = subprocess.Popen(
                self.command(host, argv),
                stdin=subprocess.DEVNULL,
                stdout=out,
                stderr=subprocess.STDOUT,
                env=dict(self.env(host) if env is None else env),
                start_new_session=True,
            )
        self._procs.append(proc)
        return proc

    def _watch_shm(self) -> None:
        while not self._stop.wait(_SHM_POLL_S):
            self._record_shm()

    def _record_shm(self) -> None:
        for proc in list(self._procs):
            if proc.poll() is None:
                for pid in _tree(proc.pid):
                    self._shm |= _shm_files(pid)

    # -- clean-up
    def close(self) -> None:
        """Kill what still runs, delete the namespaces, remove the processes' stale
        /dev/shm files (idempotent)."""
        self._stop.set()
        if self._watch.is_alive():
            self._watch.join(timeout=5)
        for proc in self._procs:
            if proc.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, 9)
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(timeout=10)
        for name in reversed(self._made):
            subprocess.run(["ip", "netns", "del", name], capture_output=True, timeout=30)
        self._made.clear()
        in_use = _shm_in_use() if self._shm else set()
        for path in sorted(self._shm - in_use):
            # Only files that did not exist before the lab, that its own processes used
            # and that no live process uses (a port's lock file has one name for all).
            if Path(path).name not in self._shm_before:
                Path(path).unlink(missing_ok=True)
        self._shm.clear()
        atexit.unregister(self.close)

    def __enter__(self) -> Lab:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


__all__ = ["PREFIX", "Lab", "LabError", "not_permitted", "remove_stale"]
