"""A run of real rclpy processes sends nothing off the loopback interface.

The capture test (root only) sniffs every non-loopback interface that is UP, and ``lo``,
with ``AF_PACKET`` sockets while two rclpy processes discover each other and exchange
``std_msgs/String`` messages. Each process calls ``configure_ros_network()`` itself before
``rclpy.init`` (its environment carries no discovery setting, so the helper is what
isolates it). The loopback capture is the control: it must show the processes' own RTPS
traffic, which proves that they talked, that the sniffer works and that the RTPS
detection works. Nothing is ever sent off-host by the test itself.

The helper tests (no network, no root) check that a discovery range the user chose is
never overridden.
"""

from __future__ import annotations

import ipaddress
import os
import re
import select
import socket
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from hilc_ros.protocol.network import DISCOVERY_RANGE_VAR, DOMAIN_ID_VAR, configure_ros_network

ETH_P_ALL = 0x0003
ETH_P_IP = 0x0800
ETH_P_IPV6 = 0x86DD
PACKET_OUTGOING = 4
SOL_PACKET = 263
PACKET_STATISTICS = 6
SO_RCVBUFFORCE = 33  # Linux; not in the socket module before Python 3.12
IFF_UP = 0x1
IFF_LOOPBACK = 0x8
IPPROTO_IGMP = 2
IPPROTO_TCP = 6
IPPROTO_UDP = 17
#: Default RTPS discovery multicast group.
RTPS_MULTICAST = "239.255.0.1"
#: The well-known RTPS ports of domains 0 and 1 (PB = 7400, DG = 250).
DEFAULT_RTPS_PORTS = range(7400, 7701)
#: Variables that would change discovery behind the helper's back in the child processes.
DISCOVERY_OVERRIDES = (
    DISCOVERY_RANGE_VAR,
    "ROS_LOCALHOST_ONLY",
    "ROS_STATIC_PEERS",
    "FASTRTPS_DEFAULT_PROFILES_FILE",
    "FASTDDS_DEFAULT_PROFILES_FILE",
    "RMW_FASTRTPS_USE_QOS_FROM_XML",
    "ROS_DISCOVERY_SERVER",
    "RMW_IMPLEMENTATION",
)
EXCHANGE_TIMEOUT_S = 20.0


# --------------------------------------------------------------------------------------
# configure_ros_network never overrides the user's choice (no network needed)
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("value", ["SUBNET", "SYSTEM_DEFAULT", "OFF", "LOCALHOST", "subnet"])
def test_user_discovery_range_is_left_unchanged(value: str) -> None:
    env = {DISCOVERY_RANGE_VAR: value, "ROS_STATIC_PEERS": "10.0.0.7"}
    result = configure_ros_network(domain_id=42, env=env)
    assert result is env
    assert env == {DISCOVERY_RANGE_VAR: value, "ROS_STATIC_PEERS": "10.0.0.7", DOMAIN_ID_VAR: "42"}


def test_user_discovery_range_in_os_environ_is_left_unchanged(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setenv(DISCOVERY_RANGE_VAR, "SUBNET")
    configure_ros_network()
    assert os.environ[DISCOVERY_RANGE_VAR] == "SUBNET"


@pytest.mark.parametrize("env", [{}, {DISCOVERY_RANGE_VAR: ""}], ids=["unset", "empty"])
def test_unset_discovery_range_becomes_localhost(env: dict[str, str]) -> None:
    before = dict(os.environ)
    configure_ros_network(env=env)
    assert env == {DISCOVERY_RANGE_VAR: "LOCALHOST"}
    assert dict(os.environ) == before, "an explicit env must leave os.environ alone"


# --------------------------------------------------------------------------------------
# Capture machinery
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Frame:
    """The parts of one captured IP frame that the checks look at."""

    ifname: str
    outgoing: bool
    src: str
    dst: str
    proto: int
    sport: int | None
    dport: int | None
    payload_head: bytes

    @property
    def is_rtps(self) -> bool:
        return self.proto == IPPROTO_UDP and self.payload_head.startswith(b"RTPS")

    @property
    def joins_rtps_group(self) -> bool:
        """An IGMP message naming the RTPS discovery group (a multicast join or leave)."""
        group = ipaddress.IPv4Address(RTPS_MULTICAST).packed
        return self.proto == IPPROTO_IGMP and group in self.payload_head

    @property
    def endpoints(self) -> set[tuple[int, int | None]]:
        """(IP protocol, port) of both ends."""
        return {(self.proto, self.sport), (self.proto, self.dport)}

    def __str__(self) -> str:
        direction = "out" if self.outgoing else "in"
        kind = {IPPROTO_UDP: "udp", IPPROTO_TCP: "tcp", IPPROTO_IGMP: "igmp"}.get(
            self.proto, f"proto {self.proto}"
        )
        return (
            f"{self.ifname} {direction} {kind} {self.src}:{self.sport} -> "
            f"{self.dst}:{self.dport} payload={self.payload_head!r}"
        )


def _interfaces() -> list[tuple[str, int]]:
    """(name, flags) of every network interface."""
    result = []
    for _index, name in socket.if_nameindex():
        try:
            flags = int(Path(f"/sys/class/net/{name}/flags").read_text(), 16)
        except OSError:
            continue
        result.append((name, flags))
    return result


def _up_external_interfaces() -> list[str]:
    return [n for n, f in _interfaces() if f & IFF_UP and not f & IFF_LOOPBACK]


def _loopback_interfaces() -> list[str]:
    return [n for n, f in _interfaces() if f & IFF_UP and f & IFF_LOOPBACK]


def _parse_ip(ifname: str, outgoing: bool, ethertype: int, data: bytes) -> Frame | None:
    """Parse a cooked (link header stripped) IPv4/IPv6 packet; None for anything else."""
    if ethertype == ETH_P_IP and len(data) >= 20 and data[0] >> 4 == 4:
        ihl = (data[0] & 0x0F) * 4
        proto = data[9]
        src, dst = str(ipaddress.IPv4Address(data[12:16])), str(ipaddress.IPv4Address(data[16:20]))
        fragment_offset = struct.unpack("!H", data[6:8])[0] & 0x1FFF
        l4 = data[ihl:] if fragment_offset == 0 else b""
    elif ethertype == ETH_P_IPV6 and len(data) >= 40 and data[0] >> 4 == 6:
        proto = data[6]
        src, dst = str(ipaddress.IPv6Address(data[8:24])), str(ipaddress.IPv6Address(data[24:40]))
        l4 = data[40:]
        while proto in (0, 43, 60) and len(l4) >= 8:  # hop-by-hop, routing, destination
            proto, l4 = l4[0], l4[(l4[1] + 1) * 8 :]
    else:
        return None
    sport = dport = None
    head = l4[:64]  # e.g. the group records of an IGMP report
    if proto in (IPPROTO_UDP, IPPROTO_TCP) and len(l4) >= 4:
        sport, dport = struct.unpack("!HH", l4[:4])
        head = l4[8:28] if proto == IPPROTO_UDP else b""
    return Frame(ifname, outgoing, src, dst, proto, sport, dport, head)


class Sniffer:
    """Capture IP frames on the given interfaces in a background thread."""

    def __init__(self, interfaces: list[str]) -> None:
        self.frames: list[Frame] = []
        self.errors: list[BaseException] = []
        #: Frames the kernel dropped per interface (socket buffer full), read at exit.
        self.drops: dict[str, int] = {}
        self._names: dict[socket.socket, str] = {}
        self._stop = threading.Event()
        self._sockets: list[socket.socket] = []
        try:
            for name in interfaces:
                # SOCK_DGRAM = cooked capture: the kernel strips the link-level header, so
                # the same parser works for Ethernet, loopback and header-less links alike.
                sock = socket.socket(socket.AF_PACKET, socket.SOCK_DGRAM, socket.htons(ETH_P_ALL))
                self._sockets.append(sock)
                self._names[sock] = name
                # SO_RCVBUFFORCE (root) goes past net.core.rmem_max.
                sock.setsockopt(socket.SOL_SOCKET, SO_RCVBUFFORCE, 16 << 20)
                sock.bind((name, 0))
        except BaseException:
            self.close()
            raise
        self._thread = threading.Thread(target=self._run, name="sniffer", daemon=True)

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                ready, _, _ = select.select(self._sockets, [], [], 0.05)
                for sock in ready:
                    self._drain(sock)
            for sock in self._sockets:  # whatever arrived before the stop request
                self._drain(sock)
        except BaseException as exc:
            self.errors.append(exc)

    def _drain(self, sock: socket.socket) -> None:
        while True:
            try:
                data, address = sock.recvfrom(65535, socket.MSG_DONTWAIT)
            except BlockingIOError:
                return
            # address = (ifname, protocol, pkttype, hatype, hwaddr); the interface name is
            # taken from it because a socket sees every interface until bind() returns.
            ifname, ethertype, pkttype = address[0], address[1], address[2]
            frame = _parse_ip(ifname, pkttype == PACKET_OUTGOING, ethertype, data)
            if frame is not None:
                self.frames.append(frame)

    def __enter__(self) -> Sniffer:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        for sock in self._sockets:
            _packets, dropped = struct.unpack(
                "II", sock.getsockopt(SOL_PACKET, PACKET_STATISTICS, 8)
            )
            self.drops[self._names[sock]] = dropped
        self.close()

    def close(self) -> None:
        for sock in self._sockets:
            sock.close()


_SOCKET_LINK = re.compile(r"socket:\[(\d+)\]")


def _socket_ports(pids: list[int]) -> set[tuple[int, int]]:
    """(IP protocol, local port) of the UDP and TCP sockets the processes hold right now."""
    inodes: set[str] = set()
    for pid in pids:
        try:
            fds = list(Path(f"/proc/{pid}/fd").iterdir())
        except OSError:
            continue
        for fd in fds:
            try:
                match = _SOCKET_LINK.fullmatch(os.readlink(fd))
            except OSError:
                continue
            if match:
                inodes.add(match.group(1))
    ports: set[tuple[int, int]] = set()
    tables = {"udp": IPPROTO_UDP, "udp6": IPPROTO_UDP, "tcp": IPPROTO_TCP, "tcp6": IPPROTO_TCP}
    for table, proto in tables.items():
        try:
            lines = Path(f"/proc/net/{table}").read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            fields = line.split()
            if len(fields) > 9 and fields[9] in inodes:
                ports.add((proto, int(fields[1].rsplit(":", 1)[1], 16)))
    return ports


def _ipv4(proto: int, src: str, dst: str, l4: bytes) -> bytes:
    header = struct.pack(
        "!BBHHHBBH4s4s",
        0x45,
        0,
        20 + len(l4),
        0,
        0,
        1,
        proto,
        0,
        ipaddress.IPv4Address(src).packed,
        ipaddress.IPv4Address(dst).packed,
    )
    return header + l4


def test_parser_classifies_rtps_and_igmp_frames() -> None:
    """The leak criteria on hand-made packets (the capture tests see real ones)."""
    rtps = struct.pack("!HHHH", 40000, 7400, 8 + 20, 0) + b"RTPS\x02\x03" + bytes(14)
    frame = _parse_ip("eth0", True, ETH_P_IP, _ipv4(IPPROTO_UDP, "192.0.2.2", RTPS_MULTICAST, rtps))
    assert frame is not None
    assert (frame.is_rtps, frame.dst, frame.sport, frame.dport) == (
        True,
        RTPS_MULTICAST,
        40000,
        7400,
    )
    # IGMPv3 membership report with one record for the RTPS group
    report = struct.pack("!BBHHH", 0x22, 0, 0, 0, 1) + struct.pack(
        "!BBH4s", 4, 0, 0, ipaddress.IPv4Address(RTPS_MULTICAST).packed
    )
    igmp = _parse_ip("eth0", True, ETH_P_IP, _ipv4(IPPROTO_IGMP, "192.0.2.2", "224.0.0.22", report))
    assert igmp is not None
    assert igmp.joins_rtps_group
    assert not igmp.is_rtps
    other = struct.pack("!HHHH", 40000, 53, 12, 0) + b"abcd"
    dns = _parse_ip("eth0", True, ETH_P_IP, _ipv4(IPPROTO_UDP, "192.0.2.2", "192.0.2.1", other))
    assert dns is not None
    assert not dns.is_rtps
    assert not dns.joins_rtps_group
    assert _parse_ip("eth0", True, 0x0806, bytes(28)) is None  # ARP is not IP


# --------------------------------------------------------------------------------------
# Two real rclpy processes
# --------------------------------------------------------------------------------------

_PRELUDE = """
import os, sys, time
from hilc_ros.protocol.network import configure_ros_network
configure_ros_network()
import rclpy
from std_msgs.msg import String
rclpy.init()
print("RANGE", os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"], flush=True)
topic, budget = sys.argv[1], float(sys.argv[2])
deadline = time.monotonic() + budget
"""

LISTENER = (
    _PRELUDE
    + """
node = rclpy.create_node("hilc_isolation_listener")
received = []
node.create_subscription(String, topic, lambda msg: received.append(msg.data), 10)
while time.monotonic() < deadline and "END" not in received:
    rclpy.spin_once(node, timeout_sec=0.05)
print("RECEIVED", sum(1 for m in received if m.startswith("msg ")), flush=True)
node.destroy_node()
rclpy.shutdown()
"""
)

TALKER = (
    _PRELUDE
    + """
node = rclpy.create_node("hilc_isolation_talker")
pub = node.create_publisher(String, topic, 10)
while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
    rclpy.spin_once(node, timeout_sec=0.05)
matched = pub.get_subscription_count() > 0
sent = 0
until = time.monotonic() + 3.0
while matched and time.monotonic() < until:
    pub.publish(String(data=f"msg {sent}"))
    sent += 1
    rclpy.spin_once(node, timeout_sec=0.05)
for _ in range(5):
    pub.publish(String(data="END"))
    rclpy.spin_once(node, timeout_sec=0.1)
print("MATCHED", matched, flush=True)
print("SENT", sent, flush=True)
time.sleep(0.5)
node.destroy_node()
rclpy.shutdown()
"""
)


@dataclass
class Exchange:
    domain_id: int
    listener_out: str
    talker_out: str
    returncodes: tuple[int, int]
    ros_ports: set[tuple[int, int]]
    frames: list[Frame]
    drops: dict[str, int]
    external: list[str]
    loopback: list[str]

    def value(self, output: str, key: str) -> str | None:
        match = re.search(rf"^{key} (\S+)$", output, re.MULTILINE)
        return match.group(1) if match else None

    @property
    def received(self) -> int:
        value = self.value(self.listener_out, "RECEIVED")
        return int(value) if value is not None else -1

    @property
    def domain_ports(self) -> range:
        base = 7400 + 250 * self.domain_id
        return range(base, base + 250)


def _child_env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in DISCOVERY_OVERRIDES}
    env["PYTHONUNBUFFERED"] = "1"
    return env


@pytest.fixture(scope="module")
def exchange() -> Iterator[Exchange]:
    external, loopback = _up_external_interfaces(), _loopback_interfaces()
    domain_id = int(os.environ[DOMAIN_ID_VAR])  # the conftest sets the session's domain
    topic = f"hilc_isolation_{os.getpid()}"
    env = _child_env()
    procs: list[subprocess.Popen[str]] = []
    ros_ports: set[tuple[int, int]] = set()
    try:
        with Sniffer(external + loopback) as sniffer:
            for code in (LISTENER, TALKER):
                procs.append(
                    subprocess.Popen(
                        [sys.executable, "-c", code, topic, "12"],
                        env=env,
                        stdout=subprocess.PIPE,
                        stderr=subprocess.STDOUT,
                        text=True,
                    )
                )
            deadline = time.monotonic() + EXCHANGE_TIMEOUT_S
            while any(p.poll() is None for p in procs) and time.monotonic() < deadline:
                ros_ports |= _socket_ports([p.pid for p in procs if p.poll() is None])
                time.sleep(0.1)
            time.sleep(0.3)  # frames still in flight when the processes exited
        assert not sniffer.errors, f"sniffer thread failed: {sniffer.errors!r}"
        outputs = []
        for proc in procs:
            out, _ = proc.communicate(timeout=5)
            outputs.append(out)
        yield Exchange(
            domain_id=domain_id,
            listener_out=outputs[0],
            talker_out=outputs[1],
            returncodes=(procs[0].returncode, procs[1].returncode),
            ros_ports=ros_ports,
            frames=list(sniffer.frames),
            drops=dict(sniffer.drops),
            external=external,
            loopback=loopback,
        )
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
            proc.wait(timeout=10)
            if proc.stdout is not None:
                proc.stdout.close()


def _check_exchange_happened(ex: Exchange) -> None:
    report = f"listener:\n{ex.listener_out}\ntalker:\n{ex.talker_out}"
    assert ex.returncodes == (0, 0), report
    assert ex.value(ex.listener_out, "RANGE") == "LOCALHOST", report
    assert ex.value(ex.talker_out, "RANGE") == "LOCALHOST", report
    assert ex.value(ex.talker_out, "MATCHED") == "True", report
    assert ex.received > 0, report
    assert ex.ros_ports, "found no socket of the ROS processes in /proc"


def _check_loopback_control(ex: Exchange) -> None:
    """The ROS processes' own RTPS traffic is visible on loopback."""
    rtps = [f for f in ex.frames if f.ifname in ex.loopback and f.is_rtps]
    ours = [f for f in rtps if f.endpoints & ex.ros_ports]
    in_domain = [f for f in rtps if f.dport in ex.domain_ports]
    assert ours, f"no RTPS frame from/to the ROS processes on {ex.loopback} ({len(rtps)} RTPS)"
    assert in_domain, f"no RTPS frame to domain {ex.domain_id}'s ports on {ex.loopback}"


needs_root = pytest.mark.skipif(os.geteuid() != 0, reason="needs root to open AF_PACKET sockets")
needs_interfaces = pytest.mark.skipif(
    not _up_external_interfaces() or not _loopback_interfaces(),
    reason="needs a non-loopback interface that is UP (nothing could leak otherwise) and lo",
)


@pytest.mark.ros
@needs_root
@needs_interfaces
def test_ros_processes_exchange_messages(exchange: Exchange) -> None:
    _check_exchange_happened(exchange)


@pytest.mark.ros
@needs_root
@needs_interfaces
def test_sniffer_sees_the_ros_traffic_on_loopback(exchange: Exchange) -> None:
    _check_exchange_happened(exchange)
    _check_loopback_control(exchange)


@pytest.mark.ros
@needs_root
@needs_interfaces
def test_nothing_leaves_the_loopback_interface(exchange: Exchange) -> None:
    # Without a real exchange and a working sniffer, an empty capture would prove nothing.
    _check_exchange_happened(exchange)
    _check_loopback_control(exchange)
    leaks = []
    for frame in exchange.frames:
        if frame.ifname not in exchange.external or not frame.outgoing:
            continue
        rtps_port = frame.proto == IPPROTO_UDP and (
            frame.dport in DEFAULT_RTPS_PORTS or frame.dport in exchange.domain_ports
        )
        from_ros = (frame.proto, frame.sport) in exchange.ros_ports
        to_group = frame.dst == RTPS_MULTICAST or frame.joins_rtps_group
        if frame.is_rtps or to_group or rtps_port or from_ros:
            leaks.append(str(frame))
    captured = sum(1 for f in exchange.frames if f.ifname in exchange.external)
    dropped = {name: exchange.drops[name] for name in exchange.external}
    assert not any(dropped.values()), f"the capture dropped frames, it is incomplete: {dropped}"
    assert not leaks, (
        f"{len(leaks)} frame(s) left the host via {exchange.external} "
        f"(of {captured} captured there):\n" + "\n".join(leaks[:20])
    )
