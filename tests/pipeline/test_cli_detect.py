"""`tar-gcs detect` through a real process: JSON output with the real models, and every bad input."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import skimage.data

from server.pipeline.track import iou
from server.pipeline.types import Box
from server.settings import VisionSettings
from tests.pipeline import opencv_data, scenes

# name -> (height px, left x, top y)
LAYOUT = {
    "cat": (170, 60, 250),
    "cup": (130, 420, 40),
    "astronaut": (150, 440, 280),
    "rocket": (120, 150, 30),
}


def _cli() -> list[str]:
    exe = Path(sys.executable).with_name("tar-gcs")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "server.cli"]


def _run(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [*_cli(), "detect", *args],
        capture_output=True,
        text=True,
        timeout=240,
        env={**os.environ, **(env or {})},
        check=False,
    )


def _iou(a: Box, b: list[float]) -> float:
    return iou(a, Box(*b))


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict:
    d = tmp_path_factory.mktemp("detect")
    names = list(LAYOUT)
    image, boxes = scenes.compose(
        scenes.background("gravel"),
        [scenes.Placement(scenes.patch(n, LAYOUT[n][0]), LAYOUT[n][1], LAYOUT[n][2]) for n in names],
    )
    cv2.imwrite(str(d / "scene.png"), image[:, :, ::-1])
    # The template is not a crop of the scene: another crop of the photo, mirrored, at 0.6x, recoloured.
    cat = skimage.data.chelsea()[20:290, 60:400][:, ::-1]
    tpl = cv2.resize(cat, None, fx=0.6, fy=0.6, interpolation=cv2.INTER_AREA).astype(np.float32)
    tpl = np.clip(tpl * [1.08, 0.95, 0.9] + 8.0, 0, 255).astype(np.uint8)
    cv2.imwrite(str(d / "template.png"), tpl[:, :, ::-1])
    (d / "not_an_image.png").write_text("hello")
    return {"dir": d, "boxes": dict(zip(names, boxes, strict=True))}


@pytest.mark.slow
@pytest.mark.models
@pytest.mark.parametrize("query", ["click", "box", "template"])
def test_detect_prints_the_object(files: dict, query: str) -> None:
    d, cat = files["dir"], files["boxes"]["cat"]
    arg = {
        "click": ["--click", f"{cat.center[0]:g},{cat.center[1]:g}"],
        "box": ["--box", f"{cat.x0 - 6:g},{cat.y0 - 6:g},{cat.x1 + 6:g},{cat.y1 + 6:g}"],
        "template": ["--template", str(d / "template.png")],
    }[query]
    proc = _run(str(d / "scene.png"), *arg, "--json")
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.strip().splitlines()
    assert len(lines) == 1
    out = json.loads(lines[0])
    extra = {"evidence", "reason", "similarity", "inliers"} if query == "template" else set()
    assert set(out) == {"box", "score", "mask_area"} | extra
    assert _iou(cat, out["box"]) >= 0.5
    assert VisionSettings().similarity_threshold <= out["score"] <= 1.0
    assert 0.5 * cat.area <= out["mask_area"] <= 1.2 * cat.area


@pytest.fixture(scope="module")
def opencv_dir() -> Path:
    return opencv_data.opencv_data_dir()


@pytest.mark.slow
@pytest.mark.models
def test_template_photo_found_in_a_cluttered_real_scene(opencv_dir: Path) -> None:
    # box.png lies rotated and partly covered among other boxes in box_in_scene.png (truth: opencv_data).
    proc = _run(str(opencv_dir / "box_in_scene.png"), "--template", str(opencv_dir / "box.png"), "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    truth = opencv_data.box_truth((324, 223))
    assert _iou(truth, out["box"]) >= 0.5
    assert out["evidence"] == "geometry"
    assert out["inliers"] >= 10
    assert 0.99 <= out["score"] <= 1.0
    assert 0 < out["mask_area"] <= truth.area


@pytest.mark.slow
@pytest.mark.models
def test_template_from_an_early_video_frame_found_in_a_later_one(opencv_dir: Path, tmp_path: Path) -> None:
    # The hand-held box of opencv-doc's box.mp4, cut from frame 0, moved and turned by frame 300.
    frames = opencv_data.video_frames(opencv_dir, "box.mp4", {0, 300})
    x0, y0, x1, y1 = opencv_data.BOX_MP4[0]
    cv2.imwrite(str(tmp_path / "tpl.png"), frames[0][y0:y1, x0:x1, ::-1])
    cv2.imwrite(str(tmp_path / "f300.png"), frames[300][:, :, ::-1])
    proc = _run(str(tmp_path / "f300.png"), "--template", str(tmp_path / "tpl.png"), "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert _iou(Box(*opencv_data.BOX_MP4[300]), out["box"]) >= 0.5
    assert out["evidence"] == "geometry"
    assert out["score"] >= 0.99


@pytest.mark.slow
@pytest.mark.models
@pytest.mark.parametrize("scene", ["building.jpg", "basketball1.png", "graf3.png"])
def test_template_photo_absent_gives_no_box(opencv_dir: Path, scene: str) -> None:
    # Before geometry these answered a region (building.jpg: 74 % of the picture at 0.52; basketball1.png
    # 0.52 and graf3.png 0.53 over the threshold) although no cookie box is in them.
    proc = _run(str(opencv_dir / scene), "--template", str(opencv_dir / "box.png"))
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["box"] is None
    assert out["mask_area"] == 0
    assert out["evidence"] == "none"
    assert out["reason"].startswith("not found: geometry:")
    assert "appearance:" in out["reason"]
    assert 0.0 <= out["score"] <= 1.0
    assert "nothing found" in proc.stderr
    assert out["reason"] in proc.stderr


@pytest.mark.slow
@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["{img}", "--click", "700,20"], "outside"),
        (["{img}", "--click", "10"], "--click expects X,Y"),
        (["{img}", "--box", "10,10,10,40"], "empty"),
        (["{img}", "--box", "a,b,c,d"], "--box expects"),
        (["{dir}/missing.png", "--click", "1,1"], "no such file"),
        (["{dir}/not_an_image.png", "--click", "1,1"], "not an image"),
        (["{img}", "--template", "{dir}/not_an_image.png"], "cannot read template"),
        (["{img}", "--click", "5,5", "--config", "{dir}/missing.yaml"], "cannot read settings"),
    ],
)
def test_bad_input_gives_one_line_and_exit_2(files: dict, args: list[str], message: str) -> None:
    d = files["dir"]
    proc = _run(*(a.format(img=d / "scene.png", dir=d) for a in args))
    assert proc.returncode == 2
    assert proc.stdout == ""
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert message in lines[0]
    assert "Traceback" not in proc.stderr


@pytest.mark.slow
def test_missing_model_names_the_fix(files: dict, tmp_path: Path) -> None:
    proc = _run(str(files["dir"] / "scene.png"), "--click", "5,5", env={"TAR_GCS_MODELS_DIR": str(tmp_path)})
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert "models install" in lines[0] or "make setup" in lines[0]
