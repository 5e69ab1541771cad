"""View keeping: acceleration caps that keep a target's box inside a body-fixed camera's frame."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from server.flight.attitude import level_pixel
from server.flight.offboard import Limits
from server.flight.types import VelocityCommand
from server.flight.view_keeping import GRAVITY_M_S2, MAX_TILT_DEG, ViewBounds, view_accel_bounds

SIZE = (640, 480)
HFOV = 70.0
TOP = (295.0, 10.0, 345.0, 60.0)  # a target far ahead: image top
BOTTOM = (295.0, 410.0, 345.0, 460.0)  # behind: image bottom
CENTRE = (295.0, 215.0, 345.0, 265.0)
UNBOUNDED = GRAVITY_M_S2 * math.tan(math.radians(MAX_TILT_DEG))


def _unlevel(x: float, y: float, roll: float, pitch: float) -> tuple[float, float]:
    """Where a level camera's pixel appears when the vehicle has this attitude (down-looking): a rotation
    about one axis (the other angle 0) is undone by its opposite, so level_pixel at (-roll, -pitch)."""
    out = level_pixel(x, y, SIZE, HFOV, -90.0, -roll, -pitch)
    assert out is not None
    return out


def test_a_centred_target_allows_the_same_acceleration_every_way() -> None:
    b = view_accel_bounds(CENTRE, SIZE, HFOV, -90.0, (0.0, 0.0))
    assert b.forward_m_s2 == pytest.approx(b.backward_m_s2, rel=0.05)
    assert b.right_m_s2 == pytest.approx(b.left_m_s2, rel=0.05)
    assert 2.0 < b.forward_m_s2 < UNBOUNDED  # ~24 deg of the 27.7 deg half field


@pytest.mark.parametrize(("box", "tight"), [(TOP, "forward_m_s2"), (BOTTOM, "backward_m_s2")])
def test_accelerating_towards_an_edge_target_is_capped_the_other_way_is_not(box, tight) -> None:
    """Forward acceleration pitches the nose down: a down-looking camera looks back and the image content
    moves up, so a target at the top (ahead) caps forward acceleration, one at the bottom caps braking."""
    b = view_accel_bounds(box, SIZE, HFOV, -90.0, (0.0, 0.0))
    other = "backward_m_s2" if tight == "forward_m_s2" else "forward_m_s2"
    assert getattr(b, tight) < 0.7
    assert getattr(b, other) > 4.0


def test_the_floor_keeps_an_edge_target_followed() -> None:
    b = view_accel_bounds((295.0, 0.0, 345.0, 30.0), SIZE, HFOV, -90.0, (0.0, 0.0), floor_m_s2=0.3)
    assert b.forward_m_s2 == pytest.approx(0.3)


def test_the_current_tilt_is_already_in_the_image() -> None:
    """Nose up 5 deg (braking): the bottom target is seen 5 deg lower than from level, so the cap on nose up
    is 5 deg more than the margin alone gives."""
    level = view_accel_bounds(BOTTOM, SIZE, HFOV, -90.0, (0.0, 0.0), floor_m_s2=0.0)
    tilted = view_accel_bounds(BOTTOM, SIZE, HFOV, -90.0, (0.0, 5.0), floor_m_s2=0.0)
    extra = math.degrees(math.atan(tilted.backward_m_s2 / GRAVITY_M_S2)) - math.degrees(
        math.atan(level.backward_m_s2 / GRAVITY_M_S2)
    )
    assert extra == pytest.approx(5.0, abs=1.1)


@settings(max_examples=40, deadline=None)
@given(
    cx=st.floats(60, 580), cy=st.floats(60, 420), side=st.floats(20, 100),
    axis=st.sampled_from(["forward", "backward", "right", "left"]),
)  # fmt: skip
def test_at_the_cap_every_corner_stays_inside(cx: float, cy: float, side: float, axis: str) -> None:
    box = (cx - side / 2, cy - side / 2, cx + side / 2, cy + side / 2)
    b = view_accel_bounds(box, SIZE, HFOV, -90.0, (0.0, 0.0), pad_frac=0.0, floor_m_s2=0.0)
    tilt = math.degrees(math.atan(getattr(b, f"{axis}_m_s2") / GRAVITY_M_S2))
    assert _inside(box, axis, tilt, slack_px=1.5)
    if tilt < MAX_TILT_DEG - 1.0:  # the cap is the largest such tilt: 1 deg more pushes a corner out
        assert not _inside(box, axis, tilt + 1.0, slack_px=0.0)


def _inside(box: tuple[float, ...], axis: str, tilt: float, slack_px: float) -> bool:
    roll, pitch = {"forward": (0, -tilt), "backward": (0, tilt), "right": (tilt, 0), "left": (-tilt, 0)}[axis]
    for x, y in ((box[0], box[1]), (box[2], box[1]), (box[0], box[3]), (box[2], box[3])):
        u, v = _unlevel(x, y, roll, pitch)
        if not (-slack_px <= u <= SIZE[0] + slack_px and -slack_px <= v <= SIZE[1] + slack_px):
            return False
    return True


def test_a_forward_camera_does_not_cap_roll_as_a_down_camera_does() -> None:
    down = view_accel_bounds(BOTTOM, SIZE, HFOV, -90.0, (0.0, 0.0))
    ahead = view_accel_bounds(BOTTOM, SIZE, HFOV, 0.0, (0.0, 0.0))
    assert ahead.right_m_s2 >= down.right_m_s2


def test_ramp_applies_the_view_caps_per_direction() -> None:
    lim = Limits(max_horizontal_accel_m_s2=5.0)
    caps = ViewBounds(forward_m_s2=0.5, backward_m_s2=4.0, right_m_s2=1.0, left_m_s2=4.0)
    out = lim.ramp(VelocityCommand(), VelocityCommand(2.0, 2.0), 0.1, caps)
    assert out.forward_m_s == pytest.approx(0.05)
    assert out.right_m_s == pytest.approx(0.1)
    back = lim.ramp(VelocityCommand(), VelocityCommand(-2.0, -2.0), 0.1, caps)
    # the horizontal limit (5 m/s^2 over 0.1 s, along the diagonal) binds before the view caps
    assert back.forward_m_s == pytest.approx(-0.5 / math.sqrt(2))
    assert lim.ramp(VelocityCommand(), VelocityCommand(2.0, 0.0), 0.1).forward_m_s == pytest.approx(0.5)
