"""Without the optional torch extra (the default install): every torch path refuses in one line that says how
to install it. torch is hidden from the interpreter here: this runs whether or not the extra is there."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from server.pipeline.errors import ModelError
from server.pipeline.model_settings import ModelSettings

HINT = 'pip install -e ".[torch]"'
HIDE = "import sys; sys.modules['torch'] = None; sys.modules['transformers'] = None; "


@pytest.fixture
def no_torch(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "torch", None)
    monkeypatch.setitem(sys.modules, "transformers", None)


@pytest.mark.usefixtures("no_torch")
def test_the_torch_backend_says_how_to_install_it(tmp_path: Path) -> None:
    from server.pipeline.models import load_describer, load_segmenter

    settings = ModelSettings(backend="torch", dino_dir=tmp_path, sam_dir=tmp_path)
    for load in (load_describer, load_segmenter):
        with pytest.raises(ModelError, match=r"the torch backend needs torch and transformers") as err:
            load(settings)
        assert HINT in str(err.value)


@pytest.mark.usefixtures("no_torch")
def test_a_clip_directory_says_how_to_install_it(tmp_path: Path) -> None:
    from server.pipeline.torch_backend.load import text_matcher

    with pytest.raises(ModelError, match=r"torch backend needs torch") as err:
        text_matcher(ModelSettings(clip_dir=tmp_path))
    assert HINT in str(err.value)
    assert text_matcher(ModelSettings()) is None  # no clip_dir: no text backend, and nothing imported


@pytest.mark.usefixtures("no_torch")
def test_the_default_detector_path_needs_no_torch() -> None:
    from server.pipeline.detect import Detector
    from server.pipeline.text_query import TEXT_UNSUPPORTED

    assert "models.clip_dir" in TEXT_UNSUPPORTED
    assert Detector(None, None).texter is None


@pytest.mark.slow
def test_models_export_without_torch_is_one_line_saying_how_to_install_it(tmp_path: Path) -> None:
    code = HIDE + "from server.cli import main; sys.exit(main())"
    done = subprocess.run(
        [sys.executable, "-c", code, "models", "export", "--from-dir", str(tmp_path)],
        capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    assert HINT in lines[0]
    assert done.stdout == ""
