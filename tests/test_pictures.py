"""server.pictures: header-first size check, formats, shrinking, EXIF orientation, 16-bit samples."""

from __future__ import annotations

import io

import cv2
import numpy as np
import pytest
from PIL import Image

from server.pictures import (
    NotAPictureError,
    PictureTooLargeError,
    probe,
    read_picture,
    read_picture_file,
)
from server.pipeline.errors import QueryError


def saved(img: Image.Image, fmt: str, **kw) -> bytes:
    buf = io.BytesIO()
    img.save(buf, fmt, **kw)
    return buf.getvalue()


def test_probe_reads_the_header_only():
    data = saved(Image.new("RGB", (300, 200)), "PNG")
    assert probe(data) == ("PNG", 300, 200)
    with pytest.raises(NotAPictureError):
        probe(data[:20])  # the header ends mid-IHDR


def test_the_limit_counts_pixels():
    data = saved(Image.new("RGB", (100, 100)), "PNG")
    assert read_picture(data, max_pixels=10_000).shape == (100, 100, 3)
    with pytest.raises(PictureTooLargeError, match="megapixel limit"):
        read_picture(data, max_pixels=9_999)


@pytest.mark.parametrize("fmt", ["PNG", "JPEG", "WEBP", "BMP"])
def test_accepted_formats_decode_to_rgb(fmt):
    img = Image.new("RGB", (64, 48), (250, 10, 10))
    rgb = read_picture(saved(img, fmt))
    assert rgb.shape == (48, 64, 3)
    assert rgb.dtype == np.uint8
    assert rgb[24, 32, 0] > 200
    assert rgb[24, 32, 2] < 50


def test_a_large_jpeg_is_shrunk_to_max_side():
    img = np.random.default_rng(0).integers(0, 255, (3000, 4000, 3), dtype=np.uint8)
    data = cv2.imencode(".jpg", img)[1].tobytes()
    assert read_picture(data).shape == (768, 1024, 3)
    assert read_picture(data, max_side_px=200).shape == (150, 200, 3)


def test_exif_orientation_is_applied_like_opencv():
    img = Image.new("RGB", (80, 40), (0, 0, 0))
    exif = Image.Exif()
    exif[0x0112] = 6  # rotate 90 degrees clockwise to display
    assert read_picture(saved(img, "JPEG", exif=exif)).shape == (80, 40, 3)


def test_alpha_is_dropped_and_16_bit_keeps_its_top_bits():
    assert read_picture(saved(Image.new("RGBA", (20, 10), (1, 2, 3, 0)), "PNG")).shape == (10, 20, 3)
    grey16 = Image.fromarray(np.full((10, 10), 40000, np.uint16))
    rgb = read_picture(saved(grey16, "PNG"))
    assert abs(int(rgb[0, 0, 0]) - 40000 * 255 // 65535) <= 1  # not clipped to 255


def test_a_file_error_names_the_path(tmp_path):
    with pytest.raises(QueryError, match="no such file"):
        read_picture_file(tmp_path / "none.png", "template")
    p = tmp_path / "t.png"
    p.write_bytes(saved(Image.new("RGB", (100, 100)), "PNG"))
    with pytest.raises(PictureTooLargeError, match=r"template .*t\.png"):
        read_picture_file(p, "template", max_pixels=100)
