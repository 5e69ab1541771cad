"""A raw pymavlink (mavutil) client talks to the simulated vehicle over real UDP."""

from __future__ import annotations

import math
import time
from collections.abc import Iterator

import pytest
from pymavlink import mavutil

from mavudp.link import free_udp_port
from sim.vehicle import SimVehicle, SimVehicleError
from tests.sim.conftest import SimLink

pytestmark = pytest.mark.slow
MAV = mavutil.mavlink
NAN = float("nan")
BODY_VEL_YAWRATE = 0x5C7  # MAVSDK set_velocity_body
HOLD_MODE = 4 << 16 | 3 << 24


class Client:
    """A GCS made of mavutil, sysid 255."""

    def __init__(self, url: str) -> None:
        self.conn = mavutil.mavlink_connection(url, source_system=255, source_component=190)
        hb = self.wait("HEARTBEAT", 5.0)
        assert hb.get_srcSystem() == 1

    def wait(self, kind: str, timeout_s: float = 3.0, pred=lambda m: True):
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            msg = self.conn.recv_match(type=kind, blocking=True, timeout=left)
            if msg is not None and pred(msg):
                return msg
        raise AssertionError(f"no {kind} within {timeout_s} s")

    def command(self, command: int, *params: float) -> int:
        p = [*params, *[0.0] * (7 - len(params))]
        self.conn.mav.command_long_send(1, 1, command, 0, *p)
        return self.wait("COMMAND_ACK", 3.0, lambda m: m.command == command).result

    def velocity_body(self, forward_m_s: float, yawspeed_rad_s: float = 0.0) -> None:
        self.conn.mav.set_position_target_local_ned_send(
            0, 1, 1, MAV.MAV_FRAME_BODY_NED, BODY_VEL_YAWRATE, 0, 0, 0, forward_m_s, 0, 0, 0, 0, 0, 0,
            yawspeed_rad_s,
        )  # fmt: skip

    def set_mode(self, main: int, sub: int = 0) -> int:
        return self.command(MAV.MAV_CMD_DO_SET_MODE, 129, main, sub)

    def mode(self) -> int:
        return self.wait("HEARTBEAT", 3.0).custom_mode

    def close(self) -> None:
        self.conn.close()


@pytest.fixture
def gcs(sim_vehicle: SimLink) -> Iterator[Client]:
    client = Client(sim_vehicle.pymavlink_url)
    yield client
    client.close()


def stream_setpoints(client: Client, seconds: float, forward_m_s: float = 0.0) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        client.velocity_body(forward_m_s)
        time.sleep(0.05)


def take_off(client: Client, link: SimLink) -> None:
    assert client.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1) == MAV.MAV_RESULT_ACCEPTED
    assert client.command(MAV.MAV_CMD_NAV_TAKEOFF, NAN, 0, 0, NAN, NAN, NAN, NAN) == MAV.MAV_RESULT_ACCEPTED
    client.wait("HEARTBEAT", 8.0, lambda m: m.custom_mode == HOLD_MODE and link.vehicle.state().in_air)


def test_heartbeat_is_px4_quadrotor_in_hold_and_mavlink2(gcs: Client) -> None:
    hb = gcs.wait("HEARTBEAT")
    assert (hb.type, hb.autopilot) == (MAV.MAV_TYPE_QUADROTOR, MAV.MAV_AUTOPILOT_PX4)
    assert hb.base_mode & MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.custom_mode == HOLD_MODE
    assert gcs.conn.mavlink20()
    status = gcs.wait("SYS_STATUS")
    assert status.onboard_control_sensors_health & MAV.MAV_SYS_STATUS_PREARM_CHECK
    assert gcs.wait("EXTENDED_SYS_STATE").landed_state == MAV.MAV_LANDED_STATE_ON_GROUND
    for kind in ("LOCAL_POSITION_NED", "ATTITUDE", "GLOBAL_POSITION_INT", "GPS_RAW_INT", "BATTERY_STATUS"):
        gcs.wait(kind)


def test_requested_messages_and_unknown_commands(gcs: Client, sim_vehicle: SimLink) -> None:
    assert (
        gcs.command(MAV.MAV_CMD_REQUEST_MESSAGE, MAV.MAVLINK_MSG_ID_HOME_POSITION) == MAV.MAV_RESULT_ACCEPTED
    )
    home = gcs.wait("HOME_POSITION")
    assert home.latitude == round(sim_vehicle.vehicle.home[0] * 1e7)
    assert gcs.command(MAV.MAV_CMD_REQUEST_MESSAGE, MAV.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == 0
    assert gcs.wait("AUTOPILOT_VERSION").capabilities & MAV.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert gcs.command(MAV.MAV_CMD_DO_SET_SERVO, 1, 1500) == MAV.MAV_RESULT_UNSUPPORTED
    assert gcs.command(MAV.MAV_CMD_SET_MESSAGE_INTERVAL, MAV.MAVLINK_MSG_ID_ATTITUDE, 500_000) == 0
    gcs.wait("ATTITUDE")
    start, count = time.monotonic(), 0
    while time.monotonic() - start < 2.0:
        count += gcs.conn.recv_match(type="ATTITUDE", blocking=True, timeout=0.5) is not None
    assert 2 <= count <= 6  # 2 Hz now instead of 30 Hz


def test_params_list_read_and_set(gcs: Client, sim_vehicle: SimLink) -> None:
    gcs.conn.mav.param_request_list_send(1, 1)
    names = {}
    first = gcs.wait("PARAM_VALUE")
    names[first.param_id] = first.param_value
    while len(names) < first.param_count:
        msg = gcs.wait("PARAM_VALUE")
        names[msg.param_id] = msg.param_value
    for required in (
        "MIS_TAKEOFF_ALT",
        "MPC_XY_VEL_MAX",
        "MPC_Z_VEL_MAX_UP",
        "COM_OF_LOSS_T",
        "GF_MAX_HOR_DIST",
    ):
        assert required in names
    assert names["COM_OF_LOSS_T"] == pytest.approx(1.0)
    gcs.conn.mav.param_set_send(1, 1, b"MPC_XY_VEL_MAX", 4.5, MAV.MAV_PARAM_TYPE_REAL32)
    echo = gcs.wait("PARAM_VALUE", pred=lambda m: m.param_id == "MPC_XY_VEL_MAX")
    assert echo.param_value == pytest.approx(4.5)
    gcs.conn.mav.param_request_read_send(1, 1, b"MPC_XY_VEL_MAX", -1)
    assert gcs.wait("PARAM_VALUE", pred=lambda m: m.param_id == "MPC_XY_VEL_MAX").param_value == 4.5
    assert sim_vehicle.vehicle.params["MPC_XY_VEL_MAX"] == pytest.approx(4.5)


def test_offboard_refused_without_setpoints_then_failsafe_to_hold(gcs: Client, sim_vehicle: SimLink) -> None:
    take_off(gcs, sim_vehicle)
    assert gcs.set_mode(6) == MAV.MAV_RESULT_DENIED
    stream_setpoints(gcs, 0.3, forward_m_s=1.0)
    assert gcs.set_mode(6) == MAV.MAV_RESULT_ACCEPTED
    gcs.wait("HEARTBEAT", 2.0, lambda m: m.custom_mode == 6 << 16)
    stream_setpoints(gcs, 1.5, forward_m_s=1.0)
    assert sim_vehicle.vehicle.state().velocity_ned_m_s[0] > 0.8
    stopped = time.monotonic()
    while sim_vehicle.vehicle.state().mode == "OFFBOARD":
        assert time.monotonic() - stopped < 3.0
        time.sleep(0.01)
    lost_after = time.monotonic() - stopped
    assert 0.9 < lost_after < 1.4, lost_after  # COM_OF_LOSS_T = 1 s
    assert sim_vehicle.vehicle.state().mode == "HOLD"
    gcs.wait("HEARTBEAT", 2.0, lambda m: m.custom_mode == HOLD_MODE)
    assert any("failsafe" in text for _, text in sim_vehicle.vehicle.events)


def test_takeoff_land_disarm(gcs: Client, sim_vehicle: SimLink) -> None:
    take_off(gcs, sim_vehicle)
    up = gcs.wait("LOCAL_POSITION_NED")
    assert up.z == pytest.approx(-2.0, abs=0.2)
    assert gcs.wait("GLOBAL_POSITION_INT").relative_alt == pytest.approx(2000, abs=200)
    assert gcs.wait("EXTENDED_SYS_STATE").landed_state == MAV.MAV_LANDED_STATE_IN_AIR
    assert gcs.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 0) == MAV.MAV_RESULT_DENIED  # in the air
    assert gcs.command(MAV.MAV_CMD_NAV_LAND) == MAV.MAV_RESULT_ACCEPTED
    gcs.wait("EXTENDED_SYS_STATE", 2.0, lambda m: m.landed_state == MAV.MAV_LANDED_STATE_LANDING)
    gcs.wait("EXTENDED_SYS_STATE", 5.0, lambda m: m.landed_state == MAV.MAV_LANDED_STATE_ON_GROUND)
    hb = gcs.wait("HEARTBEAT", 3.0, lambda m: not m.base_mode & MAV.MAV_MODE_FLAG_SAFETY_ARMED)
    assert hb.system_status == MAV.MAV_STATE_STANDBY
    assert abs(sim_vehicle.vehicle.state().position_ned_m[2]) < 1e-6


def test_forced_disarm_in_air_drops_the_vehicle(gcs: Client, sim_vehicle: SimLink) -> None:
    take_off(gcs, sim_vehicle)
    assert gcs.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196) == MAV.MAV_RESULT_ACCEPTED
    gcs.wait("EXTENDED_SYS_STATE", 3.0, lambda m: m.landed_state == MAV.MAV_LANDED_STATE_ON_GROUND)


def test_physics_runs_in_real_time(sim_vehicle: SimLink) -> None:
    vehicle = sim_vehicle.vehicle
    time.sleep(1.0)
    lag = vehicle.now() - vehicle.state().t_s
    assert -0.05 < lag < 0.3, lag
    assert math.isinf(vehicle.state().last_setpoint_age_s)


def test_return_to_launch_climbs_and_comes_home(gcs: Client, sim_vehicle: SimLink) -> None:
    take_off(gcs, sim_vehicle)
    assert gcs.command(MAV.MAV_CMD_NAV_RETURN_TO_LAUNCH) == MAV.MAV_RESULT_ACCEPTED
    gcs.wait("HEARTBEAT", 2.0, lambda m: m.custom_mode == 4 << 16 | 5 << 24)
    gcs.wait("LOCAL_POSITION_NED", 4.0, lambda m: m.z < -3.8)  # RTL_RETURN_ALT = 4 m in FAST_PARAMS
    gcs.wait("EXTENDED_SYS_STATE", 4.0, lambda m: m.landed_state == MAV.MAV_LANDED_STATE_LANDING)


def test_bad_url_and_busy_port_are_clear_errors() -> None:
    with pytest.raises(SimVehicleError, match="unsupported MAVLink URL"):
        SimVehicle("tcp:127.0.0.1:5760").start()
    busy = SimVehicle(f"udpin:127.0.0.1:{free_udp_port()}").start()
    try:
        with pytest.raises(SimVehicleError, match="cannot open MAVLink socket"):
            SimVehicle(f"udpin:127.0.0.1:{busy.local_port}").start()
    finally:
        busy.stop()
    with pytest.raises(SimVehicleError, match="bad parameter override"):
        SimVehicle(params={"MPC_XY_VEL_MAX": 1e6})


def test_the_vehicle_threads_run_real_time_where_permitted() -> None:
    """realtime=N: physics, telemetry and receiver run SCHED_RR N (an autopilot's own hardware); the
    thread that started the vehicle (tar-sim's renderer) keeps the normal policy."""
    import os

    from sim.vehicle import SimVehicle

    try:
        os.sched_setscheduler(0, os.SCHED_RR, os.sched_param(1))
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except PermissionError:
        pytest.skip("no CAP_SYS_NICE or RLIMIT_RTPRIO here")
    with SimVehicle(f"udpout:127.0.0.1:{free_udp_port()}", realtime=3) as vehicle:
        time.sleep(0.2)
        tids = [t.native_id for t in vehicle._threads]
        assert len(tids) == 3
        assert {os.sched_getscheduler(t) for t in tids} == {os.SCHED_RR}  # type: ignore[arg-type]
        assert {os.sched_getparam(t).sched_priority for t in tids} == {3}  # type: ignore[arg-type]
        assert os.sched_getscheduler(0) == os.SCHED_OTHER
