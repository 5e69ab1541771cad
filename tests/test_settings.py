"""load_settings: a bad value is one clear line that names the field."""

from __future__ import annotations

from pathlib import Path

import pytest
from pydantic import ValidationError

from server.settings import load_settings


def test_a_bad_value_in_the_file_names_the_field_and_the_file(tmp_path: Path) -> None:
    cfg = tmp_path / "gcs.yaml"
    cfg.write_text("flight:\n  keep_in_view: maybe\n")
    wanted = r"gcs\.yaml.*flight\.keep_in_view: Input should be a valid boolean"
    with pytest.raises(ValueError, match=wanted) as e:
        load_settings(cfg)
    assert "\n" not in str(e.value)


def test_an_unsafe_combination_keeps_its_own_reason() -> None:
    with pytest.raises(ValueError, match=r"flight: .*hold_after_s must exceed stale_after_s"):
        load_settings(None, flight={"hold_after_s": 0.1})


def test_several_errors_say_how_many_more(tmp_path: Path) -> None:
    cfg = tmp_path / "gcs.yaml"
    cfg.write_text("flight:\n  keep_in_view: maybe\n  max_horizontal_m_s: -1\n")
    with pytest.raises(ValueError, match=r"\(and 1 more\)"):
        load_settings(cfg)


def test_good_settings_load(tmp_path: Path) -> None:
    cfg = tmp_path / "gcs.yaml"
    cfg.write_text("flight:\n  keep_in_view: false\n")
    assert load_settings(cfg).flight.keep_in_view is False


def test_the_camera_pitch_is_one_convention_and_the_old_tilt_is_read_as_it() -> None:
    from server.settings import Settings

    assert Settings().flight.camera_pitch_deg == -90.0  # down-looking by default
    assert Settings(flight={"camera_tilt_deg": 30.0}).flight.camera_pitch_deg == -60.0  # 30 deg from down
    with pytest.raises(ValidationError, match="old name"):
        Settings(flight={"camera_tilt_deg": 30.0, "camera_pitch_deg": -60.0})
    with pytest.raises(ValidationError):
        Settings(flight={"camera_pitch_deg": 10.0})  # above level: not a ground-looking camera
