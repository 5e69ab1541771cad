"""Pictures from outside (an uploaded template, `--template FILE`): the size is checked before decoding.

A picture's header says how many pixels it will decode to, and a few hundred KB of PNG can claim
20000x20000 (1.2 GB once decoded to RGB). `read_picture` reads the header first (Pillow parses it without
decoding the pixels), refuses more than `max_pixels`, then decodes and shrinks the picture to
`max_side_px` on its long side: SAM's encoder input (server.pipeline.segment.ENCODER_SIDE_PX); DINO
describes templates at <= 182 px, so nothing the models see is lost. JPEGs are decoded at a reduced scale
directly (libjpeg's DCT scaling, `Image.draft`) when the picture is much larger than that.

Accepted formats: PNG, JPEG, WebP and BMP (the first frame of an animated PNG or WebP). GIF and TIFF are
refused: TIFF can hold many pages and compressions Pillow decodes slowly, and a template has no need of them.
"""

from __future__ import annotations

import io
import warnings
from pathlib import Path

import numpy as np
from PIL import Image, ImageOps, UnidentifiedImageError

from server.pipeline.errors import QueryError

FORMATS = ("PNG", "JPEG", "WEBP", "BMP")
MAX_SIDE_PX = 1024  # SAM's encoder input long side; the largest size any model sees of a template
DEFAULT_MAX_PIXELS = 40_000_000
MAX_PIL_PIXELS = Image.MAX_IMAGE_PIXELS or 89_478_485  # Pillow warns above it, refuses above twice it


class PictureTooLargeError(QueryError):
    """The picture's header claims more pixels than allowed (refused before decoding)."""


class NotAPictureError(QueryError):
    """The bytes are not a picture in one of FORMATS, or it is truncated or corrupt."""


def probe(data: bytes) -> tuple[str, int, int]:
    """The format and size a picture's header declares, without decoding its pixels.

    Returns:
        (format, width px, height px).

    Raises:
        NotAPictureError: not one of FORMATS.
        PictureTooLargeError: over 2x Pillow's own bomb limit (~179 MP; Pillow refuses to open it at all).
    """
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)  # the caller checks the size
            with Image.open(io.BytesIO(data), formats=FORMATS) as img:
                return str(img.format), int(img.width), int(img.height)
    except Image.DecompressionBombError as exc:
        raise PictureTooLargeError(f"over Pillow's {2 * MAX_PIL_PIXELS / 1e6:.0f}-MP limit") from exc
    except (UnidentifiedImageError, OSError, ValueError, SyntaxError) as exc:
        raise NotAPictureError(f"not a picture ({', '.join(FORMATS)})") from exc


def read_picture(
    data: bytes, *, max_pixels: int = DEFAULT_MAX_PIXELS, max_side_px: int = MAX_SIDE_PX
) -> np.ndarray:
    """Decode a picture to HxWx3 uint8 RGB with its long side at most `max_side_px` (aspect kept).

    Blocking (up to ~1 s for a 40 MP PNG): call it off the event loop. EXIF orientation is applied (as
    OpenCV's imread does), alpha is dropped, 16-bit samples keep their top 8 bits.

    Raises:
        PictureTooLargeError: the header declares more than max_pixels (nothing was decoded).
        NotAPictureError: not one of FORMATS, truncated or corrupt.
    """
    try:
        _, w, h = probe(data)
    except PictureTooLargeError:
        raise PictureTooLargeError(_too_large(max_pixels)) from None
    if w * h > max_pixels:
        raise PictureTooLargeError(_too_large(max_pixels))
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)  # checked above
            with Image.open(io.BytesIO(data), formats=FORMATS) as img:
                if img.format == "JPEG":
                    img.draft("RGB", (max_side_px, max_side_px))  # decode at 1/2, 1/4 or 1/8 scale
                img.load()
                rgb = _to_rgb(ImageOps.exif_transpose(img))
    except Image.DecompressionBombError as exc:
        raise PictureTooLargeError(_too_large(max_pixels)) from exc
    except (OSError, ValueError, SyntaxError) as exc:
        raise NotAPictureError("not a readable picture: truncated or corrupt") from exc
    if max(rgb.size) > max_side_px:
        rgb.thumbnail((max_side_px, max_side_px), Image.Resampling.LANCZOS, reducing_gap=2.0)
    return np.ascontiguousarray(np.asarray(rgb, dtype=np.uint8))


def read_picture_file(path: str | Path, what: str, **limits: int) -> np.ndarray:
    """`read_picture` of a file (same limits), with the path in the error.

    Raises:
        QueryError: missing file, or PictureTooLargeError / NotAPictureError naming `what` and the path.
    """
    p = Path(path)
    if not p.is_file():
        raise QueryError(f"cannot read {what} {path}: no such file")
    try:
        return read_picture(p.read_bytes(), **limits)
    except PictureTooLargeError as exc:
        raise PictureTooLargeError(f"{what} {path}: {exc}") from None
    except NotAPictureError as exc:
        raise NotAPictureError(f"cannot read {what} {path}: {exc}") from None


def _too_large(max_pixels: int) -> str:
    return f"picture larger than the {max_pixels / 1e6:g}-megapixel limit"


def _to_rgb(img: Image.Image) -> Image.Image:
    """RGB of any mode; 16/32-bit integer samples are scaled to 8 bits instead of clipped."""
    if img.mode in ("I;16", "I;16B", "I;16L", "I"):
        arr = np.asarray(img).astype(np.uint32)
        top = 65535 if img.mode.startswith("I;16") else max(int(arr.max()), 1)
        grey = (arr * 255 // top).astype(np.uint8)
        return Image.fromarray(grey, "L").convert("RGB")
    return img.convert("RGB")
