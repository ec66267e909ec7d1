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
import struct
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from types import ModuleType
from typing import Any

import pytest
from hilc_ros.protocol.network import (
    DISCOVERY_RANGE_VAR,
    DISCOVERY_VARS,
    DOMAIN_ID_VAR,
    configure_ros_network,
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
# Capture machinery (support.sniff)
# --------------------------------------------------------------------------------------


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


def test_parser_classifies_rtps_and_igmp_frames(support: ModuleType) -> None:
    """The leak criteria on hand-made packets (the capture tests see real ones)."""
    sn = support.sniff
    group = sn.RTPS_MULTICAST
    rtps = struct.pack("!HHHH", 40000, 7400, 8 + 20, 0) + b"RTPS\x02\x03" + bytes(14)
    frame = sn.parse_ip("eth0", True, sn.ETH_P_IP, _ipv4(sn.IPPROTO_UDP, "192.0.2.2", group, rtps))
    assert frame is not None
    assert (frame.is_rtps, frame.dst, frame.sport, frame.dport) == (True, group, 40000, 7400)
    # IGMPv3 membership report with one record for the RTPS group
    report = struct.pack("!BBHHH", 0x22, 0, 0, 0, 1) + struct.pack(
        "!BBH4s", 4, 0, 0, ipaddress.IPv4Address(group).packed
    )
    igmp = sn.parse_ip(
        "eth0", True, sn.ETH_P_IP, _ipv4(sn.IPPROTO_IGMP, "192.0.2.2", "224.0.0.22", report)
    )
    assert igmp is not None
    assert igmp.joins_rtps_group
    assert not igmp.is_rtps
    other = struct.pack("!HHHH", 40000, 53, 12, 0) + b"abcd"
    dns = sn.parse_ip(
        "eth0", True, sn.ETH_P_IP, _ipv4(sn.IPPROTO_UDP, "192.0.2.2", "192.0.2.1", other)
    )
    assert dns is not None
    assert not dns.is_rtps
    assert not dns.joins_rtps_group
    assert sn.parse_ip("eth0", True, 0x0806, bytes(28)) is None  # ARP is not IP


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
    frames: list[Any]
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
        return range(7400 + 250 * self.domain_id, 7400 + 250 * (self.domain_id + 1))


def _child_env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in DISCOVERY_VARS}
    env["PYTHONUNBUFFERED"] = "1"
    return env


@pytest.fixture(scope="module")
def exchange(support: ModuleType) -> Iterator[Exchange]:
    sn = support.sniff
    if os.geteuid() != 0:
        pytest.skip("needs root to open AF_PACKET sockets")
    external, loopback = sn.up_external_interfaces(), sn.loopback_interfaces()
    if not external or not loopback:
        pytest.skip(
            "needs a non-loopback interface that is UP (nothing could leak otherwise) and lo"
        )
    domain_id = int(os.environ[DOMAIN_ID_VAR])  # the conftest sets the session's domain
    topic = f"hilc_isolation_{os.getpid()}"
    env = _child_env()
    procs: list[subprocess.Popen[str]] = []
    ros_ports: set[tuple[int, int]] = set()
    try:
        with sn.Sniffer(external + loopback) as sniffer:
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
                ros_ports |= sn.socket_ports([p.pid for p in procs if p.poll() is None])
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


@pytest.mark.ros
def test_ros_processes_exchange_messages(exchange: Exchange) -> None:
    _check_exchange_happened(exchange)


@pytest.mark.ros
def test_sniffer_sees_the_ros_traffic_on_loopback(exchange: Exchange) -> None:
    _check_exchange_happened(exchange)
    _check_loopback_control(exchange)


@pytest.mark.ros
def test_nothing_leaves_the_loopback_interface(exchange: Exchange, support: ModuleType) -> None:
    # Without a real exchange and a working sniffer, an empty capture would prove nothing.
    _check_exchange_happened(exchange)
    _check_loopback_control(exchange)
    leaks = [
        str(f)
        for f in support.sniff.dds_frames_out(
            exchange.frames, exchange.external, exchange.domain_id, exchange.ros_ports
        )
    ]
    captured = sum(1 for f in exchange.frames if f.ifname in exchange.external)
    dropped = {name: exchange.drops[name] for name in exchange.external}
    assert not any(dropped.values()), f"the capture dropped frames, it is incomplete: {dropped}"
    assert not leaks, (
        f"{len(leaks)} frame(s) left the host via {exchange.external} "
        f"(of {captured} captured there):\n" + "\n".join(leaks[:20])
    )
