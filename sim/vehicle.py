"""A PX4-like multicopter speaking MAVLink 2 over UDP, in real time (the stand-in for PX4 SITL).

Threads: physics (``physics_hz`` on the wall clock; ``dynamics.step`` under ``modes.Commander``),
telemetry (each stream at its rate, changeable with SET_MESSAGE_INTERVAL) and a receiver (commands,
params, offboard setpoints). Frames: local NED metres from home (down = 0 is the ground), yaw degrees.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import replace
from types import TracebackType

from pymavlink.dialects.v20 import common as mavlink2

from mavudp.link import LinkError, UdpLink
from sim import dynamics
from sim.messages import Encoder, battery_voltage_v
from sim.modes import Commander, CommandResult, FlightMode, Setpoint
from sim.params import ParamError, ParamStore
from sim.priority import realtime
from sim.vehicle_state import VehicleState

DEFAULT_HOME = (47.397742, 8.545594, 488.0)  # PX4 SITL's default home (lat, lon deg, alt AMSL m)
FORCE_MAGIC = 21196  # COMPONENT_ARM_DISARM param2 that forces disarming in the air
_STREAM_HZ = {  # default rates, Hz, like PX4's onboard/GCS link profile
    mavlink2.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    mavlink2.MAVLINK_MSG_ID_SYS_STATUS: 2.0,
    mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0,
    mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 30.0,
    mavlink2.MAVLINK_MSG_ID_ATTITUDE: 30.0,
    mavlink2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 30.0,
    mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 30.0,
    mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT: 5.0,
    mavlink2.MAVLINK_MSG_ID_VFR_HUD: 4.0,
    mavlink2.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    mavlink2.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
}
_IGNORE_ACC, _IGNORE_YAW, _IGNORE_YAW_RATE = 0b111000000, 1024, 2048  # SET_POSITION_TARGET type_mask
_BODY_FRAMES = (mavlink2.MAV_FRAME_BODY_NED, mavlink2.MAV_FRAME_BODY_OFFSET_NED, mavlink2.MAV_FRAME_BODY_FRD)


class SimVehicleError(Exception):
    """The simulated vehicle cannot start or was misused. The message is one clear line."""


class SimVehicle:
    """A PX4-like quadrotor, MAVLink system 1 component 1.

    Args:
        mavlink_url: where to talk: ``udpout:HOST:PORT`` (default PX4 SITL's offboard port) or
            ``udpin:HOST:PORT``.
        home: (lat_deg, lon_deg, alt_amsl_m) of home, the origin of the local NED frame.
        params: PX4 parameter overrides by name (see ``sim.params.SPECS``).
        physics_hz: physics rate, Hz (>= 50).
        wind: a ``dynamics.WindGusts``, or a mean wind (north, east, down m/s) that gets gusts of
            1 m/s seeded with ``seed``; None: still air.
        seed: seed of the gusts when ``wind`` is a mean wind.
        realtime: the vehicle's threads run SCHED_RR at this priority where permitted (an autopilot's own
            hardware; sim.priority), 0: normal threads.

    Raises:
        SimVehicleError: physics_hz below 50 or a bad parameter override.
    """

    def __init__(
        self,
        mavlink_url: str = "udpout:127.0.0.1:14540",
        *,
        home: tuple[float, float, float] = DEFAULT_HOME,
        params: Mapping[str, float] | None = None,
        physics_hz: float = 100.0,
        wind: dynamics.WindGusts | tuple[float, float, float] | None = None,
        seed: int = 0,
        realtime: int = 0,
    ) -> None:
        if physics_hz < 50.0:
            raise SimVehicleError(f"physics_hz={physics_hz} too low (need >= 50)")
        try:
            self.params = ParamStore(params)
        except ParamError as exc:
            raise SimVehicleError(f"bad parameter override: {exc}") from None
        self.mavlink_url, self.home, self.physics_hz, self.seed = mavlink_url, home, physics_hz, seed
        if wind is not None and not isinstance(wind, dynamics.WindGusts):
            wind = dynamics.WindGusts(tuple(wind), seed=seed)  # type: ignore[arg-type]  # 3 floats, as typed
        self._wind_model = wind
        self.realtime = int(realtime)
        self._lock = threading.RLock()
        self._events: list[tuple[float, str]] = []
        self._commander = Commander(self.params, self._log)
        self._body = dynamics.BodyState()
        self._wind: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self._intervals = {msg_id: 1.0 / hz for msg_id, hz in _STREAM_HZ.items()}
        self._link: UdpLink | None = None
        self._encoder: Encoder | None = None
        self._threads: list[threading.Thread] = []
        self._stop = threading.Event()
        self._t0 = 0.0

    # ----- lifecycle ------------------------------------------------------------------------------
    def start(self) -> SimVehicle:
        """Open the socket and start the threads; returns self.

        Raises:
            SimVehicleError: already started, or a bad URL / a socket that cannot be bound.
        """
        if self._threads:
            raise SimVehicleError("SimVehicle already started")
        try:
            self._link = UdpLink(self.mavlink_url, sysid=1, compid=1)
        except LinkError as exc:
            raise SimVehicleError(str(exc)) from None
        self._encoder = Encoder(self._link.mav, self.home)
        self._t0 = time.monotonic()
        self._stop.clear()
        for name, target in (("physics", self._physics_loop), ("telemetry", self._telemetry_loop),
                             ("receiver", self._receive_loop)):  # fmt: skip
            thread = threading.Thread(target=self._run_thread, args=(target,), name=f"sim-{name}")
            thread.daemon = True
            thread.start()
            self._threads.append(thread)
        self._log(0.0, f"started on {self.mavlink_url}")
        return self

    def _run_thread(self, target: Callable[[], None]) -> None:
        realtime(self.realtime)
        target()

    def stop(self) -> None:
        """Stop the threads and close the socket (idempotent)."""
        self._stop.set()
        for thread in self._threads:
            thread.join(timeout=2.0)
        self._threads.clear()
        if self._link is not None:
            self._link.close()
            self._link = None

    def __enter__(self) -> SimVehicle:
        return self.start()

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.stop()

    @property
    def local_port(self) -> int:
        """The UDP port the vehicle's socket is bound to (after start)."""
        if self._link is None:
            raise SimVehicleError("SimVehicle not started")
        return self._link.local_port

    # ----- state ----------------------------------------------------------------------------------
    def now(self) -> float:
        """Seconds since start on the wall clock."""
        return time.monotonic() - self._t0

    def state(self) -> VehicleState:
        """A thread-safe snapshot."""
        with self._lock:
            b, c = self._body, self._commander
            landed = c.landed_state(b)
            return VehicleState(
                t_s=b.t_s, position_ned_m=b.position_ned_m, velocity_ned_m_s=b.velocity_ned_m_s,
                yaw_deg=b.yaw_deg, yaw_rate_deg_s=b.yaw_rate_deg_s, roll_deg=b.roll_deg,
                pitch_deg=b.pitch_deg, armed=c.armed, mode=c.mode.name, custom_mode=c.mode.custom_mode,
                in_air=landed.name != "ON_GROUND", landed_state=landed.name, landed_state_id=int(landed),
                battery_remaining=b.battery_remaining,
                battery_voltage_v=battery_voltage_v(b.battery_remaining),
                last_setpoint_age_s=c.setpoint_age(self.now()), wind_ned_m_s=self._wind,
            )  # fmt: skip

    @property
    def events(self) -> list[tuple[float, str]]:
        """A copy of the event log: (t_s, text) of mode changes, refusals, failsafes."""
        with self._lock:
            return list(self._events)

    def _log(self, t: float, text: str) -> None:
        with self._lock:
            self._events.append((round(t, 3), text))

    # ----- threads --------------------------------------------------------------------------------
    def _physics_loop(self) -> None:
        dt = 1.0 / self.physics_hz
        limits = self._limits()
        next_t, steps = self.now(), 0
        while not self._stop.is_set():
            next_t, steps = next_t + dt, steps + 1
            with self._lock:
                if self._body.t_s < self.now() - 0.25:  # starved of CPU: skip ahead, keep real time
                    self._body = replace(self._body, t_s=self.now())
                    next_t = self.now() + dt
                if steps % 10 == 0:  # PARAM_SET takes effect within 0.1 s
                    limits = self._limits()
                target = self._commander.update(self._body.t_s, self._body)
                if self._wind_model is not None:
                    self._wind = self._wind_model.sample(dt)
                cap = self.params["SIM_BAT_CAP_S"]
                self._body = dynamics.step(self._body, target, limits, dt, self._wind, cap)
            self._stop.wait(max(0.0, next_t - self.now()))

    def _limits(self) -> dynamics.Limits:
        p = self.params.snapshot()
        return dynamics.Limits(
            xy_vel_max_m_s=p["MPC_XY_VEL_MAX"], z_vel_max_up_m_s=p["MPC_Z_VEL_MAX_UP"],
            z_vel_max_dn_m_s=p["MPC_Z_VEL_MAX_DN"], acc_hor_m_s2=p["MPC_ACC_HOR"],
            acc_up_m_s2=p["MPC_ACC_UP_MAX"], acc_down_m_s2=p["MPC_ACC_DOWN_MAX"],
            yaw_rate_max_deg_s=p["MPC_YAWRAUTO_MAX"], tau_s=p["SIM_VEL_TAU"],
            attitude_tau_s=1.0 / p["MC_ROLL_P"],
        )  # fmt: skip

    def _telemetry_loop(self) -> None:
        last_sent: dict[int, float] = {}
        while not self._stop.wait(0.005):
            now = self.now()
            snapshot: VehicleState | None = None
            for msg_id, interval in list(self._intervals.items()):
                if interval <= 0.0 or now - last_sent.get(msg_id, -math.inf) < interval:
                    continue
                snapshot = snapshot or self.state()
                self._send_stream(msg_id, snapshot)
                last_sent[msg_id] = now

    def _send_stream(self, msg_id: int, snapshot: VehicleState) -> None:
        link, encoder = self._link, self._encoder
        if link is not None and encoder is not None:
            link.send(encoder.by_id[msg_id](snapshot))

    def _receive_loop(self) -> None:
        while not self._stop.is_set():
            link = self._link
            if link is None:
                return
            for msg in link.receive():
                try:
                    self._handle(msg)
                except Exception as exc:  # one bad message must never kill the vehicle
                    self._log(self.now(), f"error handling {msg.get_type()}: {exc}")

    # ----- incoming -------------------------------------------------------------------------------
    def _handle(self, msg: mavlink2.MAVLink_message) -> None:
        kind = msg.get_type()
        if getattr(msg, "target_system", 1) not in (0, 1):
            return
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            self._on_command(msg)
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            self._on_setpoint(msg)
        elif kind in ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"):
            self._on_param(msg)
        elif kind in ("SET_ATTITUDE_TARGET", "SET_POSITION_TARGET_GLOBAL_INT"):
            self._log(self.now(), f"{kind} not simulated: ignored")

    def _on_command(self, msg: mavlink2.MAVLink_message) -> None:
        p = [msg.param1, msg.param2, msg.param3, msg.param4]
        if msg.get_type() == "COMMAND_INT":
            p += [float(msg.x), float(msg.y), msg.z]
        else:
            p += [msg.param5, msg.param6, msg.param7]
        result, follow_up = self._run_command(msg.command, p)
        if result is not CommandResult.ACCEPTED:
            self._log(self.now(), f"command {msg.command} -> {result.name}")
        link, encoder = self._link, self._encoder
        if link is not None and encoder is not None:
            ack = encoder.command_ack(msg.command, int(result), msg.get_srcSystem(), msg.get_srcComponent())
            link.send(ack)
            if follow_up is not None:
                self._send_stream(follow_up, self.state())

    def _run_command(self, command: int, p: list[float]) -> tuple[CommandResult, int | None]:
        """Execute one command; returns the result and a message id to send after the ack."""
        t = self.now()
        with self._lock:
            c, body = self._commander, self._body
            if command == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM:
                if p[0] >= 0.5:
                    return c.arm(t, body), None
                return c.disarm(t, body, force=int(p[1]) == FORCE_MAGIC), None
            if command == mavlink2.MAV_CMD_NAV_TAKEOFF:
                alt = p[6] - self.home[2] if math.isfinite(p[6]) else None
                return c.takeoff(t, body, alt), None
            if command == mavlink2.MAV_CMD_NAV_LAND:
                return c.set_mode(t, body, FlightMode.LAND), None
            if command == mavlink2.MAV_CMD_NAV_RETURN_TO_LAUNCH:
                return c.set_mode(t, body, FlightMode.RTL), None
            if command == mavlink2.MAV_CMD_DO_SET_MODE:
                mode = FlightMode.from_main_sub(int(p[1]), int(p[2]))
                if not int(p[0]) & mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED or mode is None:
                    return CommandResult.UNSUPPORTED, None
                return c.set_mode(t, body, mode), None
        return self._run_message_command(command, p)

    def _run_message_command(self, command: int, p: list[float]) -> tuple[CommandResult, int | None]:
        assert self._encoder is not None
        if command == mavlink2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return CommandResult.ACCEPTED, mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION
        if command == mavlink2.MAV_CMD_REQUEST_MESSAGE:
            msg_id = int(p[0])
            if msg_id in self._encoder.by_id:
                return CommandResult.ACCEPTED, msg_id
            return CommandResult.DENIED, None
        if command == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id, interval_us = int(p[0]), p[1]
            if msg_id not in _STREAM_HZ:
                return CommandResult.DENIED, None
            if interval_us == 0:
                self._intervals[msg_id] = 1.0 / _STREAM_HZ[msg_id]
            else:
                self._intervals[msg_id] = -1.0 if interval_us < 0 else interval_us / 1e6
            return CommandResult.ACCEPTED, None
        return CommandResult.UNSUPPORTED, None

    def _on_setpoint(self, msg: mavlink2.MAVLink_message) -> None:
        mask, frame = msg.type_mask, msg.coordinate_frame
        t = self.now()
        if frame not in (mavlink2.MAV_FRAME_LOCAL_NED, mavlink2.MAV_FRAME_LOCAL_OFFSET_NED, *_BODY_FRAMES):
            self._log(t, f"setpoint refused: frame {frame} not supported")
            return
        if (mask & _IGNORE_ACC) != _IGNORE_ACC:
            self._log(t, "setpoint acceleration fields ignored (not simulated)")
        pos = [_field(msg.x, mask, 1), _field(msg.y, mask, 2), _field(msg.z, mask, 4)]
        vel = [_field(msg.vx, mask, 8), _field(msg.vy, mask, 16), _field(msg.vz, mask, 32)]
        yaw = _field(msg.yaw, mask, _IGNORE_YAW)
        yaw_rate = _field(msg.yaw_rate, mask, _IGNORE_YAW_RATE)
        with self._lock:
            body = self._body
            if frame in _BODY_FRAMES:
                pos[:2] = _rotate(pos[0], pos[1], body.yaw_deg)
                vel[:2] = _rotate(vel[0], vel[1], body.yaw_deg)
            if frame != mavlink2.MAV_FRAME_LOCAL_NED:
                pos = [None if v is None else v + p for v, p in zip(pos, body.position_ned_m, strict=True)]
            setpoint = Setpoint(
                position_ned_m=(pos[0], pos[1], pos[2]),
                velocity_ned_m_s=(vel[0], vel[1], vel[2]),
                yaw_deg=None if yaw is None else math.degrees(yaw),
                yaw_rate_deg_s=None if yaw_rate is None else math.degrees(yaw_rate),
            )
            self._commander.offboard_setpoint(t, setpoint)

    def _on_param(self, msg: mavlink2.MAVLink_message) -> None:
        kind, names = msg.get_type(), self.params.names
        if kind == "PARAM_REQUEST_LIST":
            selected = list(names)
        elif kind == "PARAM_REQUEST_READ":
            index = msg.param_index
            selected = [names[index]] if 0 <= index < len(names) else [msg.param_id]
        else:
            selected = [msg.param_id]
            try:
                self.params.set(msg.param_id, msg.param_value)
                self._log(self.now(), f"param {msg.param_id} = {msg.param_value:g}")
            except ParamError as exc:
                self._log(self.now(), f"param set refused: {exc}")
        link, encoder = self._link, self._encoder
        for name in selected:
            if name in names and link is not None and encoder is not None:
                link.send(encoder.param_value(name, self.params[name], names.index(name), len(names)))


def _field(value: float, mask: int, bit: int) -> float | None:
    """A setpoint field, or None where type_mask ignores it or it is NaN/inf."""
    if mask & bit or not math.isfinite(value):
        return None
    return float(value)


def _rotate(forward: float | None, right: float | None, yaw_deg: float) -> tuple[float | None, float | None]:
    """Body (forward, right) -> (north, east) by yaw; None stays None when both are None."""
    if forward is None and right is None:
        return None, None
    f, r = forward or 0.0, right or 0.0
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    return c * f - s * r, s * f + c * r
