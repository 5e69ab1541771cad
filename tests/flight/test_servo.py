"""The servo: direction vector, heading guard, image->body mapping, P/PID, deadband, limits, reset."""

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from server.flight.servo import Servo, heading_deg, image_to_body
from server.flight.types import FlightError

W, H = 640, 480
finite = st.floats(-5.0, 5.0, allow_nan=False)


def box_at(cx: float, cy: float, half: float = 20.0) -> tuple[float, float, float, float]:
    return (cx - half, cy - half, cx + half, cy + half)


def plain(**kw: object) -> Servo:
    """P servo without filter or deadband: output = gain * d, so tests can check the formula exactly."""
    return Servo(filter_preset="none", deadband=0.0, **kw)  # type: ignore[arg-type]


@given(st.floats(0.0, W), st.floats(0.0, H))
def test_p_control_is_the_papers_formula_for_a_down_looking_camera(cx: float, cy: float) -> None:
    servo = plain(k_x=3.0, k_y=2.0, max_horizontal_m_s=100.0)
    cmd = servo.update(box_at(cx, cy), (W, H), t=0.0)
    assert cmd.right_m_s == pytest.approx(3.0 * (cx / W - 0.5), abs=1e-9)  # image right -> right
    assert cmd.forward_m_s == pytest.approx(2.0 * -(cy / H - 0.5), abs=1e-9)  # image up -> forward
    assert cmd.down_m_s == pytest.approx(0.0, abs=1e-12)


@given(finite, finite, finite, st.floats(-90.0, 0.0))
def test_image_to_body_is_a_rotation_about_the_right_axis(
    up: float, right: float, axis: float, tilt: float
) -> None:
    f, r, d = image_to_body(right, up, axis, tilt)
    assert r == right
    assert math.hypot(f, d) == pytest.approx(math.hypot(up, axis), abs=1e-9)


@pytest.mark.parametrize(
    ("tilt", "up", "axis", "expected"),
    [
        (-90.0, 1.0, 0.0, (1.0, 0.0)),  # down-looking: image up is forward
        (0.0, 1.0, 0.0, (0.0, -1.0)),  # forward-looking: image up is up
        (-90.0, 0.0, 1.0, (0.0, 1.0)),
        (0.0, 0.0, 1.0, (1.0, 0.0)),
    ],
)
def test_image_to_body_axes(tilt: float, up: float, axis: float, expected: tuple[float, float]) -> None:
    f, _, d = image_to_body(0.0, up, axis, tilt)
    assert (f, d) == pytest.approx(expected, abs=1e-12)


@given(st.floats(-2000.0, 2000.0), st.floats(-2000.0, 2000.0), st.floats(0.1, 5.0), st.floats(0.1, 3.0))
def test_servo_output_never_exceeds_its_limits(cx: float, cy: float, max_h: float, max_v: float) -> None:
    servo = Servo(
        mode="PID",
        k_x=20.0,
        k_y=20.0,
        k_z=10.0,
        yaw_k=5.0,
        target_size_frac=0.5,
        max_horizontal_m_s=max_h,
        max_vertical_m_s=max_v,
    )
    for i in range(5):
        cmd = servo.update(box_at(cx + 30 * i, cy), (W, H), t=i / 30)
        assert cmd.horizontal_m_s <= max_h + 1e-9
        assert abs(cmd.down_m_s) <= max_v + 1e-9
        assert abs(cmd.yawspeed_deg_s) <= 45.0 + 1e-9


@pytest.mark.parametrize(
    ("dx", "dy", "expected"),
    [
        (0.0, -10.0, 0.0),
        (10.0, -10.0, 45.0),
        (-10.0, -10.0, -45.0),
        (10.0, 0.0, 90.0),
        (-10.0, 0.0, -90.0),
        (0.0, 0.0, 0.0),
        (10.0, 10.0, -45.0),
    ],
)
def test_heading_is_minus_atan_dx_over_dy_with_guards(dx: float, dy: float, expected: float) -> None:
    assert heading_deg(dx, dy) == pytest.approx(expected)


def test_heading_ignores_motion_below_the_threshold() -> None:
    assert heading_deg(2.0, 0.0, min_motion=5.0) == 0.0


def test_yaw_follows_the_targets_image_motion() -> None:
    servo = plain(yaw_k=0.5)
    for i in range(10):  # target moving up-right in the image at 45 degrees
        cmd = servo.update(box_at(320 + 5 * i, 240 - 5 * i), (W, H), t=i / 30)
    assert cmd.yawspeed_deg_s == pytest.approx(0.5 * 45.0)


def test_deadband_zeroes_small_errors() -> None:
    servo = Servo(filter_preset="none", deadband=0.05)
    assert servo.update(box_at(320 + 0.04 * W, 240), (W, H), 0.0).right_m_s == 0.0
    assert servo.update(box_at(320 + 0.06 * W, 240), (W, H), 0.1).right_m_s > 0.0


def test_target_loss_returns_zero_and_resets_the_filter() -> None:
    servo = Servo(filter_preset="default")
    first = servo.update(box_at(600, 240), (W, H), 0.0)
    for i in range(1, 30):
        servo.update(box_at(600, 240), (W, H), i / 30)
    assert servo.update(None, (W, H), 1.0).horizontal_m_s == 0.0
    again = servo.update(box_at(600, 240), (W, H), 1.1)
    assert again.right_m_s == pytest.approx(
        first.right_m_s
    )  # starts fresh (soft start), not from the old state


def test_pid_integral_removes_steady_error_and_does_not_wind_up() -> None:
    p, pid = (
        plain(k_x=1.0),
        Servo(
            mode="PID",
            k_x=1.0,
            ki=(2.0, 2.0, 0.0),
            kd=(0.0, 0.0, 0.0),
            filter_preset="none",
            deadband=0.0,
            integral_limit=0.5,
        ),
    )
    box = box_at(320 + 0.1 * W, 240)
    for i in range(60):
        out_p, out_pid = p.update(box, (W, H), i / 30), pid.update(box, (W, H), i / 30)
    assert out_pid.right_m_s > out_p.right_m_s + 0.3  # the integral adds on top of P
    assert out_pid.right_m_s <= 0.1 + 0.5 + 1e-9  # ... but never beyond its clamp
    for i in range(60, 400):  # saturate hard for a long time
        pid.update(box_at(W, 240), (W, H), i / 30)
    assert abs(pid._integral[0]) <= 0.5 + 1e-9
    flipped = pid.update(box_at(0.2 * W, 240), (W, H), 400 / 30)
    assert flipped.right_m_s < 0.4  # responds to the reversed error at once


def test_altitude_and_size_keeping_push_along_the_right_axis() -> None:
    alt = plain(target_alt_m=5.0, k_z=0.5)
    assert alt.update(box_at(320, 240), (W, H), 0.0, altitude_m=8.0).down_m_s == pytest.approx(1.0)  # clipped
    size = plain(target_size_frac=0.3, k_z=1.0)
    assert size.update(box_at(320, 240, half=10), (W, H), 0.0).down_m_s > 0.5  # small target: descend
    fwd_cam = plain(target_size_frac=0.3, k_z=1.0, camera_pitch_deg=0.0)
    cmd = fwd_cam.update(box_at(320, 240, half=10), (W, H), 0.0)
    assert cmd.forward_m_s > 0.5  # forward camera: approach forward
    assert abs(cmd.down_m_s) < 1e-9


@pytest.mark.parametrize("bad", [(math.nan, 0, 10, 10), (0, 0, math.inf, 10)])
def test_non_finite_boxes_are_refused(bad: tuple[float, float, float, float]) -> None:
    with pytest.raises(FlightError, match="non-finite"):
        Servo().update(bad, (W, H), 0.0)
