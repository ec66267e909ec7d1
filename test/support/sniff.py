"""An AF_PACKET sniffer (root only): what DDS sends on which interface.

Cooked captures (``SOCK_DGRAM``) of IP frames on chosen interfaces, in the test process's
network namespace or another one (:class:`Sniffer` ``netns=``), and the criteria of an
RTPS frame, of a join of the RTPS discovery group, and of a leak.
"""

from __future__ import annotations

import ctypes
import ipaddress
import os
import re
import select
import socket
import struct
import threading
from dataclasses import dataclass
from pathlib import Path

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


CLONE_NEWNET = 0x40000000


def list_interfaces() -> list[tuple[str, int]]:
    """(name, flags) of every network interface."""
    result = []
    for _index, name in socket.if_nameindex():
        try:
            flags = int(Path(f"/sys/class/net/{name}/flags").read_text(), 16)
        except OSError:
            continue
        result.append((name, flags))
    return result


def up_external_interfaces() -> list[str]:
    """The interfaces of this namespace that are UP and not loopback (where a leak goes)."""
    return [n for n, f in list_interfaces() if f & IFF_UP and not f & IFF_LOOPBACK]


def loopback_interfaces() -> list[str]:
    """The loopback interfaces of this namespace that are UP."""
    return [n for n, f in list_interfaces() if f & IFF_UP and f & IFF_LOOPBACK]


def parse_ip(ifname: str, outgoing: bool, ethertype: int, data: bytes) -> Frame | None:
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


def _open_sockets(interfaces: list[str]) -> list[socket.socket]:
    sockets: list[socket.socket] = []
    try:
        for name in interfaces:
            # SOCK_DGRAM = cooked capture: the kernel strips the link-level header, so
            # the same parser works for Ethernet, loopback and header-less links alike.
            sock = socket.socket(socket.AF_PACKET, socket.SOCK_DGRAM, socket.htons(ETH_P_ALL))
            sockets.append(sock)
            # SO_RCVBUFFORCE (root) goes past net.core.rmem_max.
            sock.setsockopt(socket.SOL_SOCKET, SO_RCVBUFFORCE, 16 << 20)
            sock.bind((name, 0))
    except BaseException:
        for sock in sockets:
            sock.close()
        raise
    return sockets


def _open_sockets_in(netns: str, interfaces: list[str]) -> list[socket.socket]:
    """Open the capture sockets inside network namespace ``netns`` (``ip netns`` name).

    A socket belongs to the namespace it was created in for its whole life, so a
    short-lived thread enters the namespace (setns acts on the calling thread only) and
    creates them there; the test process itself never changes namespace.
    """
    result: list[list[socket.socket]] = []
    errors: list[BaseException] = []

    def work() -> None:
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            fd = os.open(f"/run/netns/{netns}", os.O_RDONLY)
            try:
                if libc.setns(fd, CLONE_NEWNET) != 0:
                    raise OSError(ctypes.get_errno(), f"setns into {netns}")
            finally:
                os.close(fd)
            result.append(_open_sockets(interfaces))
        except BaseException as exc:
            errors.append(exc)

    thread = threading.Thread(target=work, name=f"setns-{netns}")
    thread.start()
    thread.join()
    if errors:
        raise errors[0]
    return result[0]


class Sniffer:
    """Capture IP frames on the given interfaces in a background thread.

    Parameters
    ----------
    interfaces
        Interface names.
    netns
        The network namespace (``ip netns`` name) the interfaces are in; default: this
        process's.
    """

    def __init__(self, interfaces: list[str], netns: str | None = None) -> None:
        self.frames: list[Frame] = []
        self.errors: list[BaseException] = []
        #: Frames the kernel dropped per interface (socket buffer full), read at exit.
        self.drops: dict[str, int] = {}
        self._stop = threading.Event()
        self._sockets = (
            _open_sockets(interfaces) if netns is None else _open_sockets_in(netns, interfaces)
        )
        self._names = dict(zip(self._sockets, interfaces, strict=True))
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
            frame = parse_ip(ifname, pkttype == PACKET_OUTGOING, ethertype, data)
            if frame is not None:
                self.frames.append(frame)

    def __enter__(self) -> Sniffer:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self.count_drops()
        self.close()

    def count_drops(self) -> dict[str, int]:
        """Add the frames the kernel dropped since the last count to :attr:`drops`.

        The kernel resets its counters when they are read, hence the sum.
        """
        for sock in self._sockets:
            if sock.fileno() < 0:
                continue
            _packets, dropped = struct.unpack(
                "II", sock.getsockopt(SOL_PACKET, PACKET_STATISTICS, 8)
            )
            name = self._names[sock]
            self.drops[name] = self.drops.get(name, 0) + dropped
        return dict(self.drops)

    def close(self) -> None:
        """Close the sockets."""
        for sock in self._sockets:
            sock.close()

    def dropped(self) -> dict[str, int]:
        """Interfaces on which the kernel dropped frames (the capture is incomplete)."""
        return {name: n for name, n in self.drops.items() if n}


def domain_ports(domain_id: int) -> range:
    """The RTPS ports of a DDS domain (PB = 7400, DG = 250)."""
    base = 7400 + 250 * domain_id
    return range(base, base + 250)


def dds_frames_out(
    frames: list[Frame],
    interfaces: list[str],
    domain_id: int,
    own_ports: set[tuple[int, int]] | None = None,
) -> list[Frame]:
    """The frames sent out of ``interfaces`` that are DDS traffic.

    RTPS payloads, anything to the RTPS group or joining it, UDP to the RTPS ports of the
    default domains or of ``domain_id``, and anything from a socket of ``own_ports``.
    """
    ports = domain_ports(domain_id)
    found = []
    for frame in frames:
        if frame.ifname not in interfaces or not frame.outgoing:
            continue
        rtps_port = frame.proto == IPPROTO_UDP and (
            frame.dport in DEFAULT_RTPS_PORTS or frame.dport in ports
        )
        from_ours = own_ports is not None and (frame.proto, frame.sport) in own_ports
        to_group = frame.dst == RTPS_MULTICAST or frame.joins_rtps_group
        if frame.is_rtps or to_group or rtps_port or from_ours:
            found.append(frame)
    return found


SOCKET_LINK = re.compile(r"socket:\[(\d+)\]")


def socket_ports(pids: list[int]) -> set[tuple[int, int]]:
    """(IP protocol, local port) of the UDP and TCP sockets the processes hold right now."""
    inodes: set[str] = set()
    for pid in pids:
        try:
            fds = list(Path(f"/proc/{pid}/fd").iterdir())
        except OSError:
            continue
        for fd in fds:
            try:
                match = SOCKET_LINK.fullmatch(os.readlink(fd))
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
