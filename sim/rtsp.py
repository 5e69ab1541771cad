"""RTSP video out of the simulator: a GStreamer RTSP server fed with numpy frames.

`RtspServer` serves `rtsp://HOST:PORT/PATH` (H.264, low latency) through one shared pipeline
`appsrc ! videoconvert ! x264enc tune=zerolatency speed-preset=ultrafast ! rtph264pay`, so any number of
clients read the same stream. Frames come from Python with `push(image)`; the GLib main loop runs on the
server's own thread. Its test pattern (the frame counter as a bar code) is sim/pattern.py.

Run `python -m sim.rtsp --pattern` to serve a moving test pattern for manual checks (ffplay, VLC).
"""

from __future__ import annotations

import argparse
import collections
import os
import threading
import time
from collections.abc import Callable
from types import TracebackType
from typing import Any

import numpy as np

from sim.pattern import serve_pattern
from sim.priority import realtime

# Element -> the Debian package that provides it.
_ELEMENTS = {
    "appsrc": "gstreamer1.0-plugins-base",
    "videoconvert": "gstreamer1.0-plugins-base",
    "x264enc": "gstreamer1.0-plugins-ugly",
    "rtph264pay": "gstreamer1.0-plugins-good",
}
_GI_PACKAGES = "python3-gi (or pip pygobject==3.50.2) and gir1.2-gst-rtsp-server-1.0"
_KEY_FRAME_DELAYS_MS = (150, 400)
_CLOCK_TIME_NONE = 0xFFFFFFFFFFFFFFFF
_PROMOTE_EVERY_MS = 500


class RtspError(RuntimeError):
    """The RTSP server cannot start or run (missing GStreamer parts, port in use)."""


def _gst() -> tuple[Any, Any, Any]:
    """Import and initialise GStreamer; RtspError naming the Debian packages when a part is missing."""
    try:
        import gi

        gi.require_version("Gst", "1.0")
        gi.require_version("GstRtspServer", "1.0")
        gi.require_version("GstVideo", "1.0")
        from gi.repository import GLib, Gst, GstRtspServer
    except (ImportError, ValueError) as exc:
        raise RtspError(f"GStreamer RTSP server is not available ({exc}); install {_GI_PACKAGES}") from exc
    Gst.init(None)
    missing = sorted({pkg for name, pkg in _ELEMENTS.items() if Gst.ElementFactory.find(name) is None})
    if missing:
        names = [n for n in _ELEMENTS if Gst.ElementFactory.find(n) is None]
        raise RtspError(f"GStreamer elements {names} are missing; apt-get install {' '.join(missing)}")
    return Gst, GstRtspServer, GLib


class RtspServer:
    """An RTSP server streaming frames pushed from Python as low-latency H.264.

    Args:
        width: frame width, px.
        height: frame height, px.
        fps: nominal frame rate (caps and frame duration), frames/s.
        host: address to listen on.
        port: TCP port of the RTSP service; 0 picks a free one (see `.port`, `.url`).
        path: mount path, e.g. "/live".
        key_int: frames between key frames (a late joiner waits at most this long for a picture).
        bitrate_kbps: x264 target bitrate, kbit/s.
        realtime: the encoder's and the RTSP sender's threads run SCHED_RR at this priority where the OS
            permits (0: not): a drone's camera encodes and sends on its own hardware, so on a machine
            shared with a GCS and a browser its stream must not wait for their CPU time.
        on_sent: called as on_sent(frame, wall_s) when the first RTP packet of a frame pushed with
            `push(image, frame)` leaves the payloader (encoded and on its way: UNIX time, s), from
            GStreamer's streaming thread; frames appsrc dropped (its queue full) are never reported.
    """

    def __init__(
        self,
        *,
        width: int = 640,
        height: int = 480,
        fps: float = 30.0,
        host: str = "127.0.0.1",
        port: int = 8554,
        path: str = "/live",
        key_int: int = 30,
        bitrate_kbps: int = 2048,
        on_sent: Callable[[int, float], None] | None = None,
        realtime: int = 0,
    ) -> None:
        if width < 16 or height < 16 or width % 2 or height % 2:
            raise RtspError(f"frame size {width}x{height} must be even and at least 16x16")
        if not 1.0 <= fps <= 240.0:
            raise RtspError(f"fps {fps} is outside 1..240")
        self.width, self.height, self.fps = width, height, fps
        self.host, self.path = host, "/" + path.lstrip("/")
        self._port, self._key_int, self._bitrate = port, key_int, bitrate_kbps
        self._lock = threading.Lock()
        self._on_sent = on_sent
        self.realtime = int(realtime)
        self._realtime_threads: set[int] = set()
        # numbers of the frames in the encoder, oldest first; the PTS of the last packet out
        self._encoding: collections.deque[int] = collections.deque(maxlen=64)
        self._last_pts: int | None = None
        self._appsrcs: list[Any] = []
        self._encoders: list[Any] = []
        self._thread: threading.Thread | None = None
        self._loop: Any = None
        self._context: Any = None
        self.frames_pushed = 0
        self.frames_sent = 0

    @property
    def port(self) -> int:
        """The bound TCP port (the requested one until `start()` resolves port 0)."""
        return self._port

    @property
    def url(self) -> str:
        """rtsp://HOST:PORT/PATH of the stream."""
        return f"rtsp://{self.host}:{self._port}{self.path}"

    def _launch(self) -> str:
        # threads=1: x264's zerolatency sliced threads split each frame into slices that FFmpeg's RTSP
        # reader decodes as torn half frames ("concealing ... errors"); one thread adds no latency.
        caps = f"video/x-raw,format=RGB,width={self.width},height={self.height},framerate={_frac(self.fps)}"
        return (
            f"( appsrc name=src is-live=true do-timestamp=true format=time block=false max-buffers=2 "
            f"leaky-type=upstream caps={caps} ! videoconvert ! video/x-raw,format=I420 "
            f"! x264enc name=enc tune=zerolatency speed-preset=ultrafast bframes=0 threads=1 "
            f"key-int-max={self._key_int} bitrate={self._bitrate} "
            f"! video/x-h264,profile=constrained-baseline ! rtph264pay name=pay0 pt=96 config-interval=-1 )"
        )

    def start(self, timeout_s: float = 5.0) -> RtspServer:
        """Bind the port and start serving on a background thread.

        Raises:
            RtspError: GStreamer parts are missing or the port cannot be bound.
        """
        if self._thread is not None:
            return self
        gst = _gst()
        ready: dict[str, Any] = {}
        event = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(gst, ready, event), daemon=True, name="rtsp")
        self._thread.start()
        if not event.wait(timeout_s):
            raise RtspError(f"RTSP server did not start within {timeout_s:g} s")
        if "error" in ready:
            self._thread.join(timeout_s)
            self._thread = None
            raise RtspError(ready["error"])
        return self

    def _run(self, gst: tuple[Any, Any, Any], ready: dict[str, Any], event: threading.Event) -> None:
        Gst, GstRtspServer, GLib = gst
        realtime(self.realtime)  # this GLib loop writes the clients' sockets
        ctx = GLib.MainContext.new()
        ctx.push_thread_default()
        try:
            server = GstRtspServer.RTSPServer.new()
            server.set_address(self.host)
            server.set_service(str(self._port))
            factory = GstRtspServer.RTSPMediaFactory.new()
            factory.set_launch(self._launch())
            factory.set_shared(True)
            factory.connect("media-configure", self._on_media_configure)
            server.get_mount_points().add_factory(self.path, factory)
            server.connect("client-connected", self._on_client_connected)
            try:
                source = server.create_source(None)
            except GLib.Error as exc:
                ready["error"] = f"cannot listen on {self.host}:{self._port} ({exc.message})"
                return
            source.attach(ctx)
            if self.realtime > 0:  # GStreamer starts its streaming threads as clients come: promote them
                promoter = GLib.timeout_source_new(_PROMOTE_EVERY_MS)
                promoter.set_callback(lambda *_: self._promote_streaming_threads())
                promoter.attach(ctx)
            self._port = server.get_bound_port()
            self._loop, self._context = GLib.MainLoop.new(ctx, False), ctx
            event.set()
            self._loop.run()
            server.client_filter(lambda _s, _c: GstRtspServer.RTSPFilterResult.REMOVE)
            source.destroy()
            self._teardown_media(Gst)
        finally:
            ctx.pop_thread_default()
            event.set()

    def _teardown_media(self, Gst: Any) -> None:
        with self._lock:
            appsrcs, self._appsrcs, self._encoders = self._appsrcs, [], []
        for appsrc in appsrcs:
            # the media can be unprepared meanwhile, which unparents it: ask each element for its parent once
            pipeline = appsrc
            while (parent := pipeline.get_parent()) is not None:
                pipeline = parent
            pipeline.set_state(Gst.State.NULL)

    def _on_media_configure(self, _factory: Any, media: Any) -> None:
        element = media.get_element()
        appsrc, enc = element.get_by_name("src"), element.get_by_name("enc")
        if self._on_sent is not None:
            from gi.repository import Gst

            with self._lock:
                self._encoding.clear()
                self._last_pts = None
            appsrc.get_static_pad("src").add_probe(Gst.PadProbeType.BUFFER, self._on_encoder_input)
            # the encoder's output, not the payloader's: a Python probe on each RTP packet would make every
            # packet of a frame wait for tar-sim's GIL on the streaming thread, behind the renderer
            enc.get_static_pad("src").add_probe(Gst.PadProbeType.BUFFER, self._on_encoded)
        with self._lock:
            self._appsrcs.append(appsrc)
            self._encoders.append(enc)
        media.connect("unprepared", self._on_media_unprepared, appsrc, enc)

    def _on_media_unprepared(self, _media: Any, appsrc: Any, enc: Any) -> None:
        with self._lock:
            self._appsrcs = [a for a in self._appsrcs if a is not appsrc]
            self._encoders = [e for e in self._encoders if e is not enc]

    def _on_client_connected(self, _server: Any, client: Any) -> None:
        client.connect("play-request", self._on_play)

    def _on_play(self, _client: Any, _ctx: Any) -> None:
        """A client joins a running stream: force key frames so its picture starts now, not at the next GOP.

        The client's data starts flowing ~0.1 s after its PLAY request (measured): a key frame forced at
        once would go out too early, so two are forced a little later.
        """
        from gi.repository import GLib

        for delay_ms in _KEY_FRAME_DELAYS_MS:
            source = GLib.timeout_source_new(delay_ms)
            source.set_callback(self._force_key_frame)
            source.attach(self._context)

    def _force_key_frame(self, *_: Any) -> bool:
        from gi.repository import GstVideo

        with self._lock:
            encoders = list(self._encoders)
        for enc in encoders:
            event = GstVideo.video_event_new_upstream_force_key_unit(_CLOCK_TIME_NONE, True, 0)
            enc.get_static_pad("src").send_event(event)
        return False

    def _promote_streaming_threads(self) -> bool:
        """Every GStreamer thread of this process (named "element:pad", its thread pools "pool-...", the
        RTP session's) under SCHED_RR at `realtime`; the renderer's and the vehicle's threads are Python's
        and get theirs from SimVehicle. True: keep calling (a GLib timeout); False where there is no
        /proc (not Linux)."""
        try:
            names = os.listdir("/proc/self/task")
        except OSError:
            return False
        for name in names:
            tid = int(name)
            if tid in self._realtime_threads:
                continue
            try:
                with open(f"/proc/self/task/{name}/comm", encoding="utf-8") as f:
                    comm = f.read().strip()
            except OSError:
                continue  # the thread ended
            if ":" in comm or comm.startswith(("pool-", "rtpsession")):
                self._realtime_threads.add(tid)
                realtime(self.realtime, tid)
        return True

    def _on_encoder_input(self, _pad: Any, info: Any) -> Any:
        """appsrc's output (streaming thread): a numbered frame goes to the encoder (offset = its number)."""
        from gi.repository import Gst

        buf = info.get_buffer()
        if buf is not None and buf.offset != Gst.BUFFER_OFFSET_NONE:
            with self._lock:
                self._encoding.append(int(buf.offset))
        return Gst.PadProbeReturn.OK

    def _on_encoded(self, _pad: Any, info: Any) -> Any:
        """The encoder's output (one access unit per frame): the first buffer of each new frame (its PTS
        changes) reports the frame the encoder took next sent (x264 in zerolatency mode keeps their order
        and drops none); the payloader and the RTSP server's writes that follow run without Python."""
        from gi.repository import Gst

        buf = info.get_buffer()
        frame = None
        with self._lock:
            if buf.pts != self._last_pts:
                self._last_pts = buf.pts
                frame = self._encoding.popleft() if self._encoding else None
        if frame is not None and self._on_sent is not None:
            self._on_sent(frame, time.time())
        return Gst.PadProbeReturn.OK

    def push(self, image: np.ndarray, frame: int | None = None) -> bool:
        """Send one frame to every connected client (dropped when nobody watches).

        Args:
            image: height x width x 3 uint8 RGB, the configured size.
            frame: its number, for `on_sent` (None: not reported).

        Returns:
            True when the frame went into a live stream.
        """
        if image.shape != (self.height, self.width, 3) or image.dtype != np.uint8:
            raise RtspError(
                f"frame must be {self.height}x{self.width}x3 uint8 RGB, got {image.shape} {image.dtype}"
            )
        from gi.repository import Gst

        self.frames_pushed += 1
        with self._lock:
            appsrcs = list(self._appsrcs)
        if not appsrcs:
            return False
        data = np.ascontiguousarray(image).tobytes()
        for appsrc in appsrcs:
            buf = Gst.Buffer.new_wrapped(data)
            if frame is not None and self._on_sent is not None:
                buf.offset = frame
            buf.duration = int(1e9 / self.fps)
            appsrc.emit("push-buffer", buf)
        self.frames_sent += 1
        return True

    def stop(self, timeout_s: float = 5.0) -> None:
        """Disconnect the clients, stop the pipeline and free the port."""
        thread, loop = self._thread, self._loop
        if thread is None:
            return
        if loop is not None:
            from gi.repository import GLib

            idle = GLib.idle_source_new()
            idle.set_callback(lambda *_: loop.quit() or False)
            idle.attach(self._context)
        thread.join(timeout_s)
        self._thread = self._loop = self._context = None

    def __enter__(self) -> RtspServer:
        return self.start()

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.stop()


def _frac(fps: float) -> str:
    """fps as a GStreamer fraction string (29.97 -> 2997/100)."""
    return f"{round(fps)}/1" if abs(fps - round(fps)) < 1e-6 else f"{round(fps * 100)}/100"


def main(argv: list[str] | None = None) -> int:
    """`python -m sim.rtsp --pattern [--port N] [--size WxH] [--fps F] [--duration S]`."""
    parser = argparse.ArgumentParser(prog="python -m sim.rtsp", description=__doc__.splitlines()[0])
    parser.add_argument("--pattern", action="store_true", help="serve a moving test pattern")
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, default=8554)
    parser.add_argument("--path", default="/live")
    parser.add_argument("--size", default="640x480", help="WxH")
    parser.add_argument("--fps", type=float, default=30.0)
    parser.add_argument("--duration", type=float, default=None, help="seconds (default: until Ctrl-C)")
    args = parser.parse_args(argv)
    if not args.pattern:
        parser.error("nothing to serve: pass --pattern")
    try:
        width, height = (int(v) for v in args.size.lower().split("x"))
        with RtspServer(
            width=width, height=height, fps=args.fps, host=args.host, port=args.port, path=args.path
        ) as server:
            print(f"serving a test pattern at {server.url}", flush=True)
            serve_pattern(server, duration_s=args.duration)
    except (RtspError, ValueError) as exc:
        print(f"error: {exc}")
        return 2
    except KeyboardInterrupt:
        pass
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
