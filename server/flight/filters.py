"""Causal IIR filters applied online, one sample at a time (the paper's smoothing of the direction vector).

`IirFilter(b, a, channels)` runs direct form II transposed per channel; `reset()` clears its state (the servo
resets it when the target is lost, as the paper clears its positional queue). `butterworth_lowpass` designs
the coefficients in closed form (analog prototype poles, pre-warped bilinear transform), so no scipy is
needed; tests check it against scipy.signal.butter.

Presets (coefficients assume the servo is updated at `fs_hz`, the camera frame rate):
- "paper": 6th-order Butterworth, 0.5 Hz cutoff at 17 Hz, as in the TAR report. Strong smoothing (white
  noise std x0.24) but a step takes 1.35 s to reach 50 %: too slow for a follow loop.
- "default": 2nd-order Butterworth, 2 Hz cutoff at the servo rate: at 30 fps a step reaches 50 % in 0.1 s
  and white box jitter keeps x0.38 of its std (`characterize()`; benchmarks/bench_flight.py prints both and
  the follow error with each).
- "none": pass-through.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

FILTER_PRESETS: dict[str, tuple[int, float, float | None]] = {
    # name: (order, cutoff_hz, fixed design rate in Hz or None to use the servo's fs_hz)
    "paper": (6, 0.5, 17.0),
    "default": (2, 2.0, None),
}


def butterworth_lowpass(order: int, cutoff_hz: float, fs_hz: float) -> tuple[NDArray[np.float64], ...]:
    """Digital Butterworth low-pass coefficients (b, a), a[0] == 1, unity gain at DC.

    Args:
        order: filter order >= 1.
        cutoff_hz: -3 dB frequency, 0 < cutoff_hz < fs_hz / 2.
        fs_hz: sample rate.

    Returns:
        (b, a): float64 arrays of length order + 1 (same as scipy.signal.butter(order, cutoff_hz, fs=fs_hz)).
    """
    if order < 1 or not 0.0 < cutoff_hz < fs_hz / 2.0:
        raise ValueError(f"bad Butterworth design: order {order}, cutoff {cutoff_hz} Hz at {fs_hz} Hz")
    k = np.arange(order)
    analog_poles = np.exp(1j * math.pi * (2 * k + order + 1) / (2 * order))  # unit circle, left half plane
    warped = 2.0 * fs_hz * math.tan(math.pi * cutoff_hz / fs_hz)  # pre-warped cutoff, rad/s
    p = analog_poles * warped
    z_digital = (2.0 * fs_hz + p) / (2.0 * fs_hz - p)  # bilinear transform of the poles
    a = np.real(np.poly(z_digital))
    b = np.real(np.poly(-np.ones(order)))  # all zeros at z = -1
    b *= a.sum() / b.sum()  # unity DC gain
    return b, a


class IirFilter:
    """An online causal IIR filter, direct form II transposed, applied to each channel independently.

    Args:
        b: numerator coefficients (length n + 1).
        a: denominator coefficients (length n + 1, a[0] != 0; normalised here).
        channels: number of independent channels filtered per sample.
    """

    def __init__(
        self, b: NDArray[np.float64] | list[float], a: NDArray[np.float64] | list[float], channels: int = 1
    ):
        b_arr = np.asarray(b, dtype=np.float64)
        a_arr = np.asarray(a, dtype=np.float64)
        if a_arr.ndim != 1 or b_arr.ndim != 1 or a_arr.size == 0 or a_arr[0] == 0.0:
            raise ValueError("IIR coefficients must be 1-D with a[0] != 0")
        n = max(a_arr.size, b_arr.size)
        self.b = np.pad(b_arr, (0, n - b_arr.size)) / a_arr[0]
        self.a = np.pad(a_arr, (0, n - a_arr.size)) / a_arr[0]
        self.channels = channels
        self._z = np.zeros((n - 1, channels))

    def reset(self) -> None:
        """Forget the past: the state goes to zero, so the output ramps up again from zero (a soft start)."""
        self._z[:] = 0.0

    def __call__(self, x: NDArray[np.float64] | list[float] | float) -> NDArray[np.float64]:
        """Filter one sample.

        Args:
            x: one value per channel, shape (channels,) (a float for one channel).

        Returns:
            The filtered sample, shape (channels,), float64 (the same as scipy.signal.lfilter from rest).
        """
        xv = np.broadcast_to(np.asarray(x, dtype=np.float64), (self.channels,))
        if self._z.shape[0] == 0:
            return self.b[0] * xv
        y = self.b[0] * xv + self._z[0]
        n = self._z.shape[0]
        for i in range(n):
            nxt = self._z[i + 1] if i + 1 < n else 0.0
            self._z[i] = self.b[i + 1] * xv - self.a[i + 1] * y + nxt
        return y


def make_filter(preset: str, fs_hz: float, channels: int) -> IirFilter:
    """An IirFilter from a preset name ("paper", "default", "none") for a servo updated at fs_hz."""
    if preset == "none":
        return IirFilter([1.0], [1.0], channels)
    if preset not in FILTER_PRESETS:
        raise ValueError(f"unknown filter preset {preset!r}; choose none, {', '.join(FILTER_PRESETS)}")
    order, cutoff, fixed_fs = FILTER_PRESETS[preset]
    b, a = butterworth_lowpass(order, cutoff, fixed_fs or fs_hz)
    return IirFilter(b, a, channels)


def characterize(b: NDArray[np.float64], a: NDArray[np.float64], fs_hz: float) -> tuple[float, float]:
    """Measure a filter: (step delay to 50 %, s; white-noise std gain, output std / input std).

    Computed by running the filter itself on a unit step and a unit impulse for 20 s of samples.
    """
    n = int(20 * fs_hz)
    step, impulse = IirFilter(b, a), IirFilter(b, a)
    ys = np.array([step(1.0)[0] for _ in range(n)])
    h = np.array([impulse(1.0 if i == 0 else 0.0)[0] for i in range(n)])
    delay = float(np.argmax(ys >= 0.5 * ys[-1]) / fs_hz)
    return delay, float(np.sqrt(np.sum(h**2)))
