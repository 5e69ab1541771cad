"""The simulator's MAVLink socket is bound no wider than its peer needs."""

from __future__ import annotations

import socket

from mavudp.link import UdpLink, free_udp_port


def test_a_udpout_link_to_this_machine_listens_on_loopback_only() -> None:
    link = UdpLink(f"udpout:127.0.0.1:{free_udp_port()}")
    try:
        assert link._sock.getsockname()[0] == "127.0.0.1"
    finally:
        link.close()


def test_a_udpout_link_still_gets_its_peers_replies() -> None:
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    gcs.settimeout(2.0)
    link = UdpLink(f"udpout:127.0.0.1:{gcs.getsockname()[1]}")
    try:
        link.send_bytes(b"ping")
        data, addr = gcs.recvfrom(64)
        assert data == b"ping"
        gcs.sendto(b"pong", addr)  # the GCS answers where the vehicle spoke from
        link._sock.settimeout(2.0)
        assert link._sock.recvfrom(64)[0] == b"pong"
    finally:
        link.close()
        gcs.close()


def test_a_peer_only_udpout_link_hears_only_its_peer() -> None:
    peer, other = (socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2))
    for sock in (peer, other):
        sock.bind(("127.0.0.1", 0))
    link = UdpLink(f"udpout:127.0.0.1:{peer.getsockname()[1]}", peer_only=True)
    try:
        link.send_bytes(b"ping")
        _, addr = peer.recvfrom(64)
        hb = link.mav.heartbeat_encode(6, 8, 0, 0, 0).pack(link.mav)
        other.sendto(hb, addr)  # someone else on the network, posing as the peer
        assert link.receive() == []
        peer.sendto(hb, addr)
        assert [m.get_type() for m in link.receive()] == ["HEARTBEAT"]
    finally:
        link.close()
        peer.close()
        other.close()
