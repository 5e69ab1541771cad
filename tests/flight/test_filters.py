"""The causal IIR filters: design against scipy, online filtering against lfilter, reset, presets."""

import numpy as np
import pytest
import scipy.signal

from server.flight.filters import FILTER_PRESETS, IirFilter, butterworth_lowpass, characterize, make_filter


@pytest.mark.parametrize(
    ("order", "cutoff_hz", "fs_hz"), [(6, 0.5, 17.0), (2, 2.0, 30.0), (1, 5.0, 30.0), (4, 3.0, 50.0)]
)
def test_butterworth_matches_scipy(order: int, cutoff_hz: float, fs_hz: float) -> None:
    b, a = butterworth_lowpass(order, cutoff_hz, fs_hz)
    b_ref, a_ref = scipy.signal.butter(order, cutoff_hz, fs=fs_hz)
    np.testing.assert_allclose(b, b_ref, rtol=1e-9, atol=1e-14)
    np.testing.assert_allclose(a, a_ref, rtol=1e-9, atol=1e-12)


def test_online_filter_equals_lfilter_per_channel() -> None:
    rng = np.random.default_rng(0)
    x = rng.normal(size=(200, 3))
    b, a = butterworth_lowpass(6, 0.5, 17.0)
    f = IirFilter(b, a, channels=3)
    online = np.array([f(row) for row in x])
    np.testing.assert_allclose(online, scipy.signal.lfilter(b, a, x, axis=0), atol=1e-10)


def test_reset_forgets_the_past() -> None:
    b, a = butterworth_lowpass(2, 2.0, 30.0)
    f, fresh = IirFilter(b, a, 2), IirFilter(b, a, 2)
    for _ in range(50):
        f([5.0, -5.0])
    f.reset()
    np.testing.assert_allclose(f([1.0, 2.0]), fresh([1.0, 2.0]))


def test_unnormalised_coefficients_and_bad_input() -> None:
    f = IirFilter([2.0], [2.0, -1.0])  # y = x + 0.5 y[-1]
    assert [float(f(1.0)[0]) for _ in range(3)] == [1.0, 1.5, 1.75]
    with pytest.raises(ValueError, match="a\\[0\\]"):
        IirFilter([1.0], [0.0, 1.0])
    with pytest.raises(ValueError, match="Butterworth"):
        butterworth_lowpass(2, 20.0, 30.0)
    with pytest.raises(ValueError, match="preset"):
        make_filter("bessel", 30.0, 1)


def test_default_preset_trades_less_delay_for_less_smoothing_than_the_paper() -> None:
    order, cutoff, fs = FILTER_PRESETS["paper"]
    paper_delay, paper_noise = characterize(*butterworth_lowpass(order, cutoff, fs), fs)
    order, cutoff, _ = FILTER_PRESETS["default"]
    delay, noise = characterize(*butterworth_lowpass(order, cutoff, 30.0), 30.0)
    assert delay < 0.2 < 1.0 < paper_delay  # the paper's filter lags the target by over a second
    assert noise < 0.5  # still more than halves per-frame jitter
    assert paper_noise < noise
    passthrough = make_filter("none", 30.0, 1)
    assert float(passthrough(3.0)[0]) == 3.0
