"""A MAVLink 2 endpoint over one UDP socket, with mavutil-style URLs (no pymavlink global state).

``udpout:HOST:PORT`` sends to HOST:PORT from an ephemeral port and answers whoever replies (or, with
``peer_only``, hears only HOST:PORT: anyone else on the network could pose as the peer);
``udpin:HOST:PORT`` (also ``udp://HOST:PORT``, MAVSDK's spelling) listens and sends to the last peer heard.
"""

from __future__ import annotations

import contextlib
import ipaddress
import socket
import threading

from pymavlink.dialects.v20 import common as mavlink2


class LinkError(Exception):
    """A MAVLink URL is malformed or its socket cannot be opened. The message is one clear line."""


def parse_url(url: str) -> tuple[str, str, int]:
    """Split a MAVLink UDP URL into (kind "udpin" | "udpout", host, port).

    Raises:
        LinkError: not a udpin/udpout/udp URL with a numeric port.
    """
    scheme, sep, rest = url.partition(":")
    rest = rest.removeprefix("//")
    host, _, port = rest.rpartition(":")
    kind = {"udpin": "udpin", "udp": "udpin", "udpout": "udpout"}.get(scheme)
    if not sep or kind is None or not port.isdigit():
        raise LinkError(f"unsupported MAVLink URL {url!r} (use udpout:HOST:PORT or udpin:HOST:PORT)")
    return kind, host or "0.0.0.0", int(port)


class _Writer:
    """The file object pymavlink's MAVLink.send writes packed bytes to."""

    def __init__(self, link: UdpLink) -> None:
        self._link = link

    def write(self, buf: bytes) -> None:
        self._link.send_bytes(buf)


class UdpLink:
    """One UDP MAVLink 2 endpoint of system ``sysid``/``compid``.

    ``send`` is thread-safe (packing and sending under one lock); ``receive`` is for a single receiving
    thread.

    Args:
        url: udpout:HOST:PORT or udpin:HOST:PORT.
        sysid / compid: our MAVLink system and component ids.
        peer_only: udpout: drop datagrams from anyone but HOST:PORT (a vehicle, like PX4, hears every GCS
            that sends to it; a camera that takes targets hears only its ground station).

    Raises:
        LinkError: a malformed URL or a socket that cannot be bound.
    """

    def __init__(self, url: str, sysid: int = 1, compid: int = 1, *, peer_only: bool = False) -> None:
        self.kind, host, port = parse_url(url)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.settimeout(0.1)
        self._peer: tuple[str, int] | None = None
        try:
            if self.kind == "udpin":
                self._sock.bind((host, port))
            else:  # bound only as wide as the peer needs: a GCS on this machine is answered on loopback
                peer = socket.gethostbyname(host)
                self._sock.bind(("127.0.0.1" if ipaddress.ip_address(peer).is_loopback else "0.0.0.0", 0))
                self._peer = (peer, port)
        except OSError as exc:
            self._sock.close()
            raise LinkError(f"cannot open MAVLink socket for {url}: {exc}") from None
        self.url = url
        self.peer_only = peer_only
        self._lock = threading.Lock()
        self.mav = mavlink2.MAVLink(_Writer(self), srcSystem=sysid, srcComponent=compid)
        self._parser = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self._parser.robust_parsing = True
        self.bad_packets = 0

    @property
    def local_port(self) -> int:
        """The UDP port our socket is bound to."""
        return int(self._sock.getsockname()[1])

    def send(self, msg: mavlink2.MAVLink_message) -> None:
        """Pack and send one message (thread-safe; dropped while no peer is known)."""
        with self._lock:
            self.mav.send(msg)

    def send_bytes(self, buf: bytes) -> None:
        if self._peer is None:
            return
        with contextlib.suppress(OSError):  # nobody listening yet (ICMP port unreachable), or closed
            self._sock.sendto(buf, self._peer)

    def receive(self) -> list[mavlink2.MAVLink_message]:
        """Messages from one datagram (empty after a 0.1 s timeout); learns the peer's address."""
        try:
            data, addr = self._sock.recvfrom(65535)
        except (TimeoutError, ConnectionRefusedError):
            return []
        except OSError:
            return []
        if self.peer_only and self.kind == "udpout" and addr != self._peer:
            return []  # not the peer this link talks to
        if self.kind == "udpin" or self._peer is None:
            self._peer = addr
        try:
            msgs = self._parser.parse_buffer(data) or []
        except mavlink2.MAVError:
            self.bad_packets += 1
            return []
        return [m for m in msgs if m.get_type() != "BAD_DATA"]

    def close(self) -> None:
        self._sock.close()


def free_udp_port(host: str = "127.0.0.1") -> int:
    """A UDP port that was free a moment ago (bind port 0, read it, close)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind((host, 0))
        return int(sock.getsockname()[1])
