"""The real-footage benchmark's data: where the files are, the truth JSON, frames, occluders, contact sheets.

The footage is Debian's `opencv-doc` (videos and photographs OpenCV ships with its samples), copied into
the user cache dir by `make bench-data` (scripts/bench-data.sh); nothing large is committed. The truth
(benchmarks/data/real_truth.json) is made by benchmarks/make_real_truth.py, whose docstring says how.

Only numpy, OpenCV and the standard library here: the ours-before worker imports this module beside an
older checkout of `server`.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

TRUTH_FILE = Path(__file__).resolve().parent / "data" / "real_truth.json"
DATA_ENV = "TAR_GCS_BENCH_DATA"


class DataError(RuntimeError):
    """The benchmark's data is missing or differs from what the truth was made on."""


def data_dir() -> Path:
    """$TAR_GCS_BENCH_DATA, else <user cache>/tar-gcs/bench-data (beside the model files' dir)."""
    if os.environ.get(DATA_ENV):
        return Path(os.environ[DATA_ENV]).expanduser()
    import platformdirs

    return Path(platformdirs.user_cache_dir("tar-gcs")) / "bench-data"


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def load_truth(path: Path = TRUTH_FILE) -> dict:
    """The truth JSON: {"files": {name: sha256}, "sequences": [...], "pairs": [...]}."""
    return json.loads(path.read_text())


def check_files(truth: dict, root: Path | None = None) -> Path:
    """The data dir, after checking that every file the truth names is there with its sha256.

    Raises:
        DataError: a file is missing (run `make bench-data`) or differs.
    """
    root = root or data_dir()
    for name, digest in truth["files"].items():
        p = root / name
        if not p.is_file():
            raise DataError(f"{p} is missing: run `make bench-data` (scripts/bench-data.sh)")
        if sha256(p) != digest:
            raise DataError(f"{p} differs from the file the truth was made on (sha256 {digest[:12]}...)")
    return root


def read_video(path: Path, start: int = 0, stop: int | None = None) -> Iterator[np.ndarray]:
    """Frames start..stop-1 of a video file as HxWx3 uint8 RGB (OpenCV's decoder, frame by frame)."""
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise DataError(f"cannot open video {path}")
    try:
        i = 0
        while stop is None or i < stop:
            ok, bgr = cap.read()
            if not ok:
                return
            if i >= start:
                yield cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
            i += 1
    finally:
        cap.release()


def read_image(path: Path) -> np.ndarray:
    """A picture as HxWx3 uint8 RGB."""
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise DataError(f"cannot read image {path}")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


@dataclass(frozen=True)
class Occluder:
    """A synthetic occluder: a rectangle of another photograph pasted over frames [start, stop) of a
    sequence (frame indices within the sequence), XYXY pixels; `texture` names the photograph and `seed`
    where its crop is taken."""

    start: int
    stop: int
    box: tuple[int, int, int, int]
    texture: str
    seed: int

    def patch(self, root: Path) -> np.ndarray:
        """The pasted HxWx3 uint8 RGB patch: a seeded crop of the texture, resized to the box."""
        tex = read_image(root / self.texture)
        w, h = self.box[2] - self.box[0], self.box[3] - self.box[1]
        rng = np.random.default_rng(self.seed)
        cw, ch = min(w, tex.shape[1]), min(h, tex.shape[0])
        x = int(rng.integers(0, tex.shape[1] - cw + 1))
        y = int(rng.integers(0, tex.shape[0] - ch + 1))
        return cv2.resize(tex[y : y + ch, x : x + cw], (w, h), interpolation=cv2.INTER_LINEAR)


@dataclass(frozen=True)
class Sequence:
    """One video sequence of the benchmark.

    Attributes:
        name: unique name. split: "dev" or "heldout". file: the video in the data dir.
        start: first source frame. truth: per sequence frame, XYXY pixels or None (target absent).
        fps: the source's frame rate. occluder: pasted over some frames, or None.
    """

    name: str
    split: str
    file: str
    start: int
    truth: list[list[float] | None]
    fps: float
    occluder: Occluder | None = None

    @classmethod
    def from_json(cls, d: dict) -> Sequence:
        occ = d.get("occluder")
        return cls(
            name=d["name"],
            split=d["split"],
            file=d["file"],
            start=int(d["start"]),
            truth=d["truth"],
            fps=float(d["fps"]),
            occluder=None if occ is None else Occluder(**{**occ, "box": tuple(occ["box"])}),
        )

    def frames(self, root: Path, max_frames: int | None = None) -> Iterator[np.ndarray]:
        """The sequence's HxWx3 uint8 RGB frames, the occluder pasted where it applies."""
        n = len(self.truth) if max_frames is None else min(len(self.truth), max_frames)
        patch = self.occluder.patch(root) if self.occluder else None
        for k, image in enumerate(read_video(root / self.file, self.start, self.start + n)):
            if patch is not None and self.occluder.start <= k < self.occluder.stop:  # type: ignore[union-attr]
                x0, y0, x1, y1 = self.occluder.box  # type: ignore[union-attr]
                image = image.copy()
                image[y0:y1, x0:x1] = patch
            yield image


def sequences(truth: dict, names: list[str] | None = None) -> list[Sequence]:
    """The truth's sequences, those named (in the truth's order) or all; ValueError on an unknown name."""
    seqs = [Sequence.from_json(d) for d in truth["sequences"]]
    if names:
        unknown = sorted(set(names) - {s.name for s in seqs})
        if unknown:
            raise ValueError(f"unknown sequence(s) {unknown}; known: {[s.name for s in seqs]}")
        seqs = [s for s in seqs if s.name in names]
    return seqs


def pair_images(pair: dict, root: Path) -> tuple[np.ndarray, np.ndarray]:
    """(template, scene) of a template pair as HxWx3 uint8 RGB: each is a picture, a video frame, or a
    crop of either ({"file", "frame"?, "box"?})."""

    def image(spec: dict) -> np.ndarray:
        if "frame" in spec:
            f = int(spec["frame"])
            im = next(read_video(root / spec["file"], f, f + 1))
        else:
            im = read_image(root / spec["file"])
        if spec.get("box"):
            x0, y0, x1, y1 = (round(v) for v in spec["box"])
            im = np.ascontiguousarray(im[y0:y1, x0:x1])
        return im

    return image(pair["template"]), image(pair["scene"])


def draw_box(
    image: np.ndarray, box: list[float] | None, colour: tuple[int, int, int], width: int = 2
) -> None:
    if box is not None:
        x0, y0, x1, y1 = (round(v) for v in box)
        cv2.rectangle(image, (x0, y0), (x1 - 1, y1 - 1), colour, width)


def contact_sheet(tiles: list[tuple[np.ndarray, str]], out: Path, cols: int = 6, tile_w: int = 240) -> None:
    """Write labelled RGB tiles as one PNG grid, each fitted into a tile_w x (3/4 tile_w) cell."""
    tile_h = tile_w * 3 // 4
    cells = []
    for image, label in tiles:
        s = min(tile_w / image.shape[1], tile_h / image.shape[0])
        t = cv2.resize(image, (max(1, round(image.shape[1] * s)), max(1, round(image.shape[0] * s))))
        cell = np.zeros((tile_h, tile_w, 3), np.uint8)
        cell[: t.shape[0], : t.shape[1]] = t
        cv2.putText(cell, label, (4, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 0), 1, cv2.LINE_AA)
        cells.append(cell)
    while len(cells) % cols:
        cells.append(np.zeros_like(cells[0]))
    grid = np.vstack([np.hstack(cells[r : r + cols]) for r in range(0, len(cells), cols)])
    out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out), cv2.cvtColor(grid, cv2.COLOR_RGB2BGR))


def write_sheets(truth: dict, root: Path, out_dir: Path, per_sequence: int = 24) -> list[Path]:
    """Contact sheets of the truth: `per_sequence` evenly spaced frames of each sequence (truth in green,
    'absent' where the target is not in view) and each template pair (template beside the scene)."""
    written = []
    for seq in sequences(truth):
        picks = set(np.linspace(0, len(seq.truth) - 1, per_sequence).round().astype(int).tolist())
        tiles = []
        for k, image in enumerate(seq.frames(root)):
            if k in picks:
                image = image.copy()
                draw_box(image, seq.truth[k], (0, 255, 0), 3)
                tiles.append((image, f"{seq.name} {k}{'' if seq.truth[k] else ' absent'}"))
        written.append(out_dir / f"{seq.name}.png")
        contact_sheet(tiles, written[-1])
    tiles = []
    for pair in truth["pairs"]:
        template, scene = pair_images(pair, root)
        scene = scene.copy()
        draw_box(scene, pair["truth"], (0, 255, 0), 3)
        tiles += [
            (template, f"{pair['name']} template"),
            (scene, "absent" if pair["truth"] is None else "truth"),
        ]
    written.append(out_dir / "pairs.png")
    contact_sheet(tiles, written[-1], cols=4, tile_w=320)
    return written
