"""The camera as a real sensor: lighting, auto-exposure, motion blur, rolling shutter, vignetting and noise.

`SensorCamera` is what tar-sim streams by default (`--camera sensor`; `--camera clean` streams
sim.camera.Renderer's render as before). Per frame, in the order light reaches the pixels:
    1. the scene (Renderer.radiance: full-sun radiance at the reference exposure, 0..255 per channel),
       on the lens's larger canvas when the lens distorts (sim.lens.Lens);
    2. motion blur over the exposure the auto-exposure chose (sim.optics.MotionBlur);
    3. rolling-shutter skew (sim.optics.RollingShutter);
    3b. the lens's radial distortion, to the camera's size (blur and skew are computed on the pinhole
       canvas: the distortion bends their few-pixel streaks by a fraction of a pixel);
    4. x sunlight (sim.lighting: cloud shadows, shade edge) x vignetting x exposure/reference x gain;
    5. shot noise (Poisson, as Gaussian) and read noise, amplified by the gain; clipped to 0..255.
H.264 at a capped bitrate follows in sim.rtsp. Settings: sim.scenario.SensorSpec (each effect has one,
0 or False turns it off); every random draw comes from generators seeded by SensorSpec.seed + seed.
The truth (View) is the scene's geometry at the frame's time, untouched by the effects but the lens's
(its boxes are where the distorted image shows the target and the look-alikes).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import TypeVar

import cv2
import numpy as np

from sim.camera import CameraPose, DronePose, PinholeCamera, Renderer, View, view_of
from sim.lens import Lens
from sim.lighting import Lighting
from sim.optics import MotionBlur, RollingShutter
from sim.scenario import LightingSpec, SensorSpec
from sim.world import Quad, World

_METER_STEP_PX = 8  # auto-exposure meters every 8th pixel of every 8th row
_BANK_FRAMES = 4  # noise frames drawn once; each frame reads one at a random offset
_BANK_PAD_PX = 16
_T = TypeVar("_T")


class _StageClock:
    """Milliseconds spent in each named stage of one frame (`lap` closes the stage since the last lap)."""

    def __init__(self) -> None:
        self.ms: dict[str, float] = {}
        self._t = time.perf_counter()

    def lap(self, name: str, value: _T) -> _T:
        now = time.perf_counter()
        self.ms[name] = self.ms.get(name, 0.0) + (now - self._t) * 1000.0
        self._t = now
        return value


@dataclass(frozen=True)
class Exposure:
    """One frame's exposure: time (s) and analogue gain (>= 1)."""

    time_s: float
    gain: float


class AutoExposure:
    """Exposure x gain that brings the metered mean to a target, following brightness changes with a lag.

    Args:
        spec: the sensor's settings (reference and longest exposure, largest gain, target, time constant).
    """

    def __init__(self, spec: SensorSpec) -> None:
        self.spec = spec
        self._level: float | None = None  # exposure x gain relative to the reference exposure at gain 1

    def reset(self) -> None:
        """Forget the current level (the next frame is metered and exposed at once, as after power-up)."""
        self._level = None

    def update(self, metered: float, dt_s: float) -> Exposure:
        """The exposure of the frame whose scene meters `metered` (mean 0..1 at the reference exposure).

        Args:
            metered: the frame's centre-weighted mean at level 1, in [0, 1].
            dt_s: time since the previous frame, s.
        """
        s = self.spec
        top = s.exposure_max_s / s.exposure_ref_s * s.gain_max
        wanted = min(max(s.ae_target / max(metered, 1e-4), 1.0 / 8.0), top)
        if self._level is None or s.ae_tau_s <= 0.0:
            self._level = wanted
        else:  # first-order lag in log exposure, like the AE loops of camera ISPs
            a = 1.0 - math.exp(-max(dt_s, 0.0) / s.ae_tau_s)
            self._level = math.exp(math.log(self._level) + a * (math.log(wanted) - math.log(self._level)))
        exposure = min(self._level * s.exposure_ref_s, s.exposure_max_s)
        return Exposure(exposure, max(1.0, self._level * s.exposure_ref_s / exposure))


class SensorNoise:
    """Shot and read noise of a sensor whose full well reads 255 at gain 1.

    Args:
        spec: full well and read noise (electrons).
        shape: frame shape, HxW or HxWx3.
        seed: seed of the noise bank and of the per-frame draws.
    """

    def __init__(self, spec: SensorSpec, shape: tuple[int, ...], seed: int) -> None:
        self.spec, self.shape = spec, shape
        self._rng = np.random.default_rng(seed)
        padded = (shape[0] + _BANK_PAD_PX, shape[1] + _BANK_PAD_PX, *shape[2:])
        self._bank = [self._rng.standard_normal(padded, np.float32) for _ in range(_BANK_FRAMES)]
        self._var = np.empty(shape, np.float32)  # reused each frame: fresh 4 MB arrays cost page faults
        self._out = np.empty(shape, np.uint8)

    def apply(self, signal: np.ndarray, gain: float) -> np.ndarray:
        """signal (float32, grey levels, the frame's shape) plus noise, rounded and clipped to uint8.

        Variance in grey levels: gain x c x signal (shot) + (gain x c x read_noise_e)^2, c = 255 / full well.
        The returned array is reused by the next call.
        """
        gc = gain * 255.0 / self.spec.full_well_e
        var = cv2.addWeighted(signal, gc, signal, 0.0, (gc * self.spec.read_noise_e) ** 2, dst=self._var)
        bank = self._bank[int(self._rng.integers(_BANK_FRAMES))]
        dy, dx = (int(v) for v in self._rng.integers(0, _BANK_PAD_PX, 2))
        cv2.sqrt(var, dst=var)
        cv2.multiply(var, bank[dy : dy + self.shape[0], dx : dx + self.shape[1]], dst=var)
        cv2.add(signal, var, dst=var)
        return cv2.convertScaleAbs(cv2.max(var, 0.0, dst=var), dst=self._out)  # rounds, saturates at 255


def vignetting_map(camera: PinholeCamera, loss: float) -> np.ndarray:
    """HxW float32 relative illumination: 1 at the centre, 1 - loss in the corners (quadratic in radius)."""
    w, h = camera.width, camera.height
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    r2 = ((xs - (w - 1) / 2.0) ** 2 + (ys - (h - 1) / 2.0) ** 2) / (
        ((w - 1) / 2.0) ** 2 + ((h - 1) / 2.0) ** 2
    )
    return (1.0 - loss * r2).astype(np.float32)


class SensorCamera:
    """Renders the world through the camera as a real camera would record it (see the module docstring).

    Args:
        world: the world.
        camera: the camera (its spec's noise_std and motion_blur are for the clean render: unused here).
        sensor: the sensor's settings.
        lighting: the scenario's lighting.
        seed: added to the sensor's and the clouds' seeds.
    """

    def __init__(
        self, world: World, camera: PinholeCamera, sensor: SensorSpec, lighting: LightingSpec, seed: int = 0
    ) -> None:
        self.world, self.camera, self.spec = world, camera, sensor
        k1, k2 = sensor.distortion_k1, sensor.distortion_k2
        self.lens = Lens(camera, k1, k2) if k1 or k2 else None
        canvas = camera if self.lens is None else self.lens.canvas
        self.renderer = Renderer(world, canvas, seed=seed)
        shape = (camera.height, camera.width) + (() if world.grayscale else (3,))
        self.ae = AutoExposure(sensor)
        self.noise = SensorNoise(sensor, shape, sensor.seed + seed)
        self.blur = MotionBlur(canvas)
        # readout_s reads the sensor's rows; the canvas's extra rows (margin_px each side) take longer
        self.shutter = RollingShutter(canvas, sensor.readout_s * canvas.height / camera.height)
        self.lighting = Lighting(lighting, seed)
        self._vignette = vignetting_map(camera, sensor.vignetting)
        self._meter_w = self._meter_weights()
        self._signal = np.empty(shape, np.float32)
        self._gain3 = np.empty((camera.height, camera.width, 3), np.float32)
        self._prev: tuple[float, CameraPose] | None = None
        self.exposure = Exposure(sensor.exposure_ref_s, 1.0)
        self.stage_ms: dict[str, float] = {}

    def reset(self) -> None:
        """Forget the previous frame (blur, skew and auto-exposure restart)."""
        self._prev = None
        self.ae.reset()

    def _meter_weights(self) -> np.ndarray:
        """Centre-weighted metering weights on the coarse grid: a Gaussian of half the image, summing to 1."""
        h, w = self._vignette[::_METER_STEP_PX, ::_METER_STEP_PX].shape
        ys, xs = np.mgrid[0:h, 0:w]
        g = np.exp(-(((xs - (w - 1) / 2) / (0.5 * w)) ** 2 + ((ys - (h - 1) / 2) / (0.5 * h)) ** 2) / 2.0)
        return (g / g.sum()).astype(np.float32)

    def render(self, drone: DronePose, t: float) -> tuple[np.ndarray, View]:
        """The frame at scenario time t (s) from a drone pose: (HxWx3 uint8 RGB, the View of the target).

        `stage_ms` then holds each stage's time for this frame (scene, light, blur, shutter, lens, expose,
        truth, out: the RGB copy handed to the stream).
        """
        clock = _StageClock()
        pose = self.camera.pose(drone)
        img = clock.lap("scene", self.renderer.radiance(pose, t))
        light = self.lighting.image(self.camera, pose, t)
        gain_map = self._vignette if light is None else cv2.multiply(self._vignette, light)
        dt = t - self._prev[0] if self._prev is not None else 0.0
        m = 0 if self.lens is None else self.lens.margin_px  # meter the camera's frame of the canvas
        self.exposure = self.ae.update(
            self._metered(img[m : img.shape[0] - m, m : img.shape[1] - m], gain_map), dt
        )
        clock.lap("light", None)
        if self._prev is not None and dt > 0.0:
            before = self._prev[1]
            if self.spec.motion_blur:
                img = self.blur.apply(img, pose, before, dt, self.exposure.time_s, self._moving(t))
            clock.lap("blur", None)
            img = clock.lap("shutter", self.shutter.apply(img, pose, before, dt))
        if self.lens is not None:
            img = clock.lap("lens", self.lens.apply(img))
        self._prev = (t, pose)
        img = clock.lap("expose", self._expose(img, gain_map))
        view = clock.lap("truth", self.observe(drone, t))
        out = clock.lap("out", cv2.cvtColor(img, cv2.COLOR_GRAY2RGB) if img.ndim == 2 else img.copy())
        self.stage_ms = clock.ms
        return out, view

    def _expose(self, img: np.ndarray, gain_map: np.ndarray) -> np.ndarray:
        """The scene x light x vignetting x exposure level, plus noise: uint8, the scene's shape."""
        level = self.exposure.time_s / self.spec.exposure_ref_s * self.exposure.gain
        if img.ndim == 3:
            gain_map = cv2.merge([gain_map] * 3, dst=self._gain3)
        np.copyto(self._signal, img)
        cv2.multiply(self._signal, gain_map, dst=self._signal, scale=level)
        return self.noise.apply(self._signal, self.exposure.gain)

    def observe(self, drone: DronePose, t: float) -> View:
        """The View of the target at time t (s) without rendering an image (boxes through the lens)."""
        return view_of(self.world, self.camera, self.camera.pose(drone), t, self.lens)

    def _metered(self, img: np.ndarray, gain_map: np.ndarray) -> float:
        """Centre-weighted mean of the scene (0..1) at exposure level 1, from a coarse grid."""
        small = img[::_METER_STEP_PX, ::_METER_STEP_PX]
        luma = small.astype(np.float32) if small.ndim == 2 else small.astype(np.float32).mean(axis=2)
        return float(np.sum(luma * gain_map[::_METER_STEP_PX, ::_METER_STEP_PX] * self._meter_w)) / 255.0

    def _moving(self, t: float) -> list[tuple[Quad, Quad]]:
        """(quad now, quad one exposure earlier) of the target and each distractor."""
        then = t - self.exposure.time_s
        pairs = [(self.world.target_quad(t), self.world.target_quad(then))]
        pairs += list(zip(self.world.distractor_quads(t), self.world.distractor_quads(then), strict=True))
        return pairs
