"""Truth records: fields and units, the JSONL file and the live UDP datagrams (real sockets)."""

from __future__ import annotations

import json
import socket
from pathlib import Path

import pytest

from sim.camera import DronePose, PinholeCamera, Renderer, View
from sim.scenario import load_scenario
from sim.truth import DEFAULT_TRUTH_UDP, TruthError, TruthPublisher, parse_hostport, truth_record
from sim.world import World

REQUIRED = {"t", "frame", "drone", "target", "target_box", "visible"}


def _record(frame: int = 0, box: tuple[float, float, float, float] | None = (1.0, 2.0, 30.5, 40.25)) -> dict:
    view = View(box, box is not None, 1.0 if box else 0.0, (1.5, -2.0, 0.0), 90.0)
    return truth_record(frame / 30.0, 1.7e9 + frame / 30.0, frame, DronePose(1.0, 2.0, -5.0, 45.0), view)


def test_record_has_the_documented_fields_and_is_json() -> None:
    rec = _record(3)
    assert set(rec) >= REQUIRED
    assert rec["frame"] == 3
    assert rec["drone"] == {"n": 1.0, "e": 2.0, "d": -5.0, "yaw_deg": 45.0, "roll_deg": 0.0, "pitch_deg": 0.0}
    assert rec["target"] == {"n": 1.5, "e": -2.0, "d": 0.0, "yaw_deg": 90.0}
    assert rec["target_box"] == [1.0, 2.0, 30.5, 40.25]
    assert json.loads(json.dumps(rec)) == rec
    assert _record(box=None)["target_box"] is None


def test_record_from_a_render_matches_its_view() -> None:
    sc = load_scenario("apriltag_sine")
    renderer = Renderer(World(sc), PinholeCamera(sc.camera))
    pose = DronePose(0.2, 0.1, -5.0, 10.0)
    view = renderer.observe(pose, 2.0)
    rec = truth_record(2.0, 0.0, 60, pose, view)
    n, e, _ = renderer.world.target_pose(2.0)
    assert (rec["target"]["n"], rec["target"]["e"]) == pytest.approx((n, e), abs=1e-4)
    assert rec["visible"] is True
    assert rec["target_box"] == pytest.approx(list(view.target_box), abs=0.01)


def test_publisher_writes_flushed_lines_and_sends_datagrams(tmp_path: Path) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx:
        rx.bind(("127.0.0.1", 0))
        rx.settimeout(2.0)
        path = tmp_path / "sub" / "truth.jsonl"
        with TruthPublisher(path, rx.getsockname()) as pub:
            for i in range(5):
                pub.publish(_record(i))
                lines = path.read_text().splitlines()  # readable while the file is open: flushed
                assert len(lines) == i + 1
            got = [json.loads(rx.recv(65536)) for _ in range(5)]
        assert pub.sent == 5
    assert [r["frame"] for r in got] == list(range(5))
    assert [json.loads(line) for line in lines] == got


class RefusingSocket:
    """A UDP socket whose sends fail as they do with nobody listening or a full buffer."""

    def __init__(self, error: OSError) -> None:
        self.error = error
        self.tries = 0

    def sendto(self, data: bytes, addr: object) -> int:
        self.tries += 1
        raise self.error

    def close(self) -> None:
        pass


@pytest.mark.parametrize(
    "error",
    [
        ConnectionRefusedError(111, "Connection refused"),
        BlockingIOError(11, "Resource temporarily unavailable"),
    ],
)
def test_publisher_without_a_listener_does_not_fail(tmp_path: Path, error: OSError) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    path = tmp_path / "truth.jsonl"
    with TruthPublisher(path, ("127.0.0.1", port)) as pub:
        pub.publish(_record(0))  # a real socket and a closed port: Linux reports nothing
        assert pub._sock is not None
        pub._sock.close()
        sock = pub._sock = RefusingSocket(error)  # type: ignore[assignment]  # what sendto may raise
        for i in range(1, 4):
            pub.publish(_record(i))
    assert sock.tries == 3, "every record was still offered to the live stream"
    assert pub.sent == 1, "a refused datagram is not counted as sent"
    assert [json.loads(line)["frame"] for line in path.read_text().splitlines()] == [0, 1, 2, 3]


def test_unwritable_truth_file_is_a_clear_error(tmp_path: Path) -> None:
    (tmp_path / "file").write_text("x")
    with pytest.raises(TruthError, match="cannot write truth file"):
        TruthPublisher(tmp_path / "file" / "truth.jsonl", None)


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("127.0.0.1:14600", ("127.0.0.1", 14600)),
        ("localhost:9", ("localhost", 9)),
        ("off", None),
        ("none", None),
    ],
)
def test_parse_hostport(text: str, expected: tuple[str, int] | None) -> None:
    assert parse_hostport(text) == expected


@pytest.mark.parametrize("text", ["14600", "host:", "host:0", "host:70000", ":5", "host:port"])
def test_parse_hostport_refuses_bad_addresses(text: str) -> None:
    with pytest.raises(TruthError, match="must be HOST:PORT"):
        parse_hostport(text)


def test_default_live_address_is_documented() -> None:
    import sim.truth

    assert DEFAULT_TRUTH_UDP == ("127.0.0.1", 14600)
    assert "127.0.0.1:14600" in (sim.truth.__doc__ or "")
