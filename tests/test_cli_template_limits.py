"""`tar-gcs detect/track --template` refuse a picture bomb from its header: exit 2, one line, fast."""

from __future__ import annotations

import time

import cv2
import numpy as np
import pytest

from server.cli import main
from tests.api.test_hardening import png_header_only


@pytest.fixture
def files(tmp_path):
    bomb = tmp_path / "bomb.png"
    bomb.write_bytes(png_header_only(20_000, 20_000))
    frame = tmp_path / "frame.png"
    cv2.imwrite(str(frame), np.zeros((48, 64, 3), np.uint8))
    return bomb, frame


@pytest.mark.parametrize("command", ["detect", "track"])
def test_a_bomb_template_is_exit_2_from_its_header(files, command, capsys):
    bomb, frame = files
    t0 = time.monotonic()
    assert main([command, str(frame), "--template", str(bomb)]) == 2
    # refused before any decoding (the 1.2 GB decode alone took 4.5-4.9 s) or model loading (seconds); the
    # bound leaves room for imports on a loaded machine
    assert time.monotonic() - t0 < 2.0
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "megapixel limit" in err
    assert "bomb.png" in err
