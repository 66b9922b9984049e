"""Tests for rocketsled_mb.signals against independent references (closed forms, scipy)."""

import math

import numpy as np
import pytest
from scipy import integrate
from scipy import signal as sps

from rocketsled_mb import signals as sg
from rocketsled_mb.errors import InputError

FS = 50_000.0  # Hz, ≥ 10×CFC for every class


def j211_ba(fs, cfc):
    """One pass of the J211 recursion written out from REFERENCE §4, in lfilter form."""
    T = 1.0 / fs
    wd = 2 * np.pi * cfc * 2.0775
    wa = np.sin(wd * T / 2) / np.cos(wd * T / 2)
    D = 1 + np.sqrt(2) * wa + wa**2
    a0 = wa**2 / D
    b1 = -2 * (wa**2 - 1) / D
    b2 = (-1 + np.sqrt(2) * wa - wa**2) / D
    return np.array([a0, 2 * a0, a0]), np.array([1.0, -b1, -b2])


def sine_fit(t, y, f):
    """Amplitude and phase [rad] of the f-component of y by least squares."""
    A = np.column_stack([np.sin(2 * np.pi * f * t), np.cos(2 * np.pi * f * t)])
    (cs, cc), *_ = np.linalg.lstsq(A, y, rcond=None)
    return math.hypot(cs, cc), math.atan2(cc, cs)


def steady_gain(cfc, f, fs=FS, dur=1.0):
    t = np.arange(int(fs * dur)) / fs
    x = np.sin(2 * np.pi * f * t)
    y = sg.cfc_filter(x, fs, cfc)
    mid = slice(len(t) // 4, 3 * len(t) // 4)  # away from both ends
    amp, ph = sine_fit(t[mid], y[mid], f)
    return amp, ph


# ----------------------------------------------------------------------------------------- CFC

@pytest.mark.parametrize("cfc", [60, 180, 600, 1000])
def test_cfc_corner_is_minus_3db(cfc):
    f3 = sg.CFC_CLASSES[cfc]
    amp, _ = steady_gain(cfc, f3)
    gain_db = 20 * np.log10(amp)
    # documented nominal corner, J211 tolerance-style band
    assert abs(gain_db - (-3.0)) < 0.5, gain_db
    # and exactly what the bilinear design predicts: per pass |H|² = 1/(1+(tan(πfT)/ωa)⁴),
    # forward+backward squares it -> |H_total| = 1/(1+(tan(πfT)/ωa)⁴)
    wa = np.tan(2 * np.pi * cfc * 2.0775 / FS / 2)
    expected = 1.0 / (1.0 + (np.tan(np.pi * f3 / FS) / wa) ** 4)
    assert amp == pytest.approx(expected, rel=1e-4)


@pytest.mark.parametrize("cfc", [60, 180, 600, 1000])
def test_cfc_passband_flat_and_within_j211_corridor_at_cfc(cfc):
    amp, _ = steady_gain(cfc, cfc / 10)
    assert abs(amp - 1.0) < 1e-3
    amp_cfc, _ = steady_gain(cfc, cfc)
    db = 20 * np.log10(amp_cfc)
    assert -1.0 <= db <= 0.5  # J211 corridor +0.5/−1 dB up to f = CFC


def test_cfc_design_corner_is_five_thirds_cfc():
    # for CFC 1000 the design puts −3 dB at ≈1667 Hz, not the nominal 1650 Hz
    amp, _ = steady_gain(1000, 1000 * 5 / 3, fs=200_000.0, dur=0.2)
    assert 20 * np.log10(amp) == pytest.approx(-3.01, abs=0.02)


def test_cfc_is_phaseless_sine_and_symmetric_pulse():
    fs, cfc = FS, 180
    t = np.arange(int(fs * 0.5)) / fs
    f = 80.0
    x = np.sin(2 * np.pi * f * t + 0.3)
    y = sg.cfc_filter(x, fs, cfc)
    mid = slice(len(t) // 4, 3 * len(t) // 4)
    _, ph_x = sine_fit(t[mid], x[mid], f)
    _, ph_y = sine_fit(t[mid], y[mid], f)
    assert abs(ph_y - ph_x) < 1e-6
    # a one-pass (causal) filter would shift this pulse; the phaseless one keeps it symmetric
    c = len(t) // 2
    pulse = np.exp(-0.5 * ((t - t[c]) / 2e-3) ** 2)
    yp = sg.cfc_filter(pulse, fs, cfc)
    assert np.argmax(yp) == c
    k = np.arange(1, 2000)
    np.testing.assert_allclose(yp[c + k], yp[c - k], atol=1e-9)
    b, a = j211_ba(fs, cfc)
    assert np.argmax(sps.lfilter(b, a, pulse)) != c  # the check above can tell


def test_cfc_equals_forward_then_reversed_pass():
    rng = np.random.default_rng(1)
    fs, cfc = 20_000.0, 600
    x = rng.standard_normal(20_000)
    b, a = j211_ba(fs, cfc)
    # independent construction: zero-state passes, reverse, pass, reverse
    ref = sps.lfilter(b, a, sps.lfilter(b, a, x)[::-1])[::-1]
    y = sg.cfc_filter(x, fs, cfc)
    mid = slice(2000, -2000)
    np.testing.assert_allclose(y[mid], ref[mid], atol=1e-10)
    ref2 = sps.filtfilt(b, a, x, padtype=None)
    np.testing.assert_allclose(y[mid], ref2[mid], atol=1e-10)


def test_cfc_startup_handling_keeps_constants_and_ramps():
    fs = 10_000.0
    t = np.arange(3000) / fs
    ramp = 5.0 + 200.0 * t
    np.testing.assert_allclose(sg.cfc_filter(ramp, fs, 60), ramp, rtol=0, atol=1e-6)
    np.testing.assert_allclose(sg.cfc_filter(np.full(50, 3.0), fs, 1000), 3.0, atol=1e-12)
    # without padding (zero initial state) the ends would be far off
    b, a = j211_ba(fs, 60)
    naive = sps.lfilter(b, a, sps.lfilter(b, a, ramp)[::-1])[::-1]
    assert abs(naive[0] - ramp[0]) > 1.0


def test_cfc_multichannel_and_axis():
    rng = np.random.default_rng(2)
    x = rng.standard_normal((4000, 3))
    y = sg.cfc_filter(x, FS, 600)
    for j in range(3):
        np.testing.assert_allclose(y[:, j], sg.cfc_filter(x[:, j], FS, 600), atol=1e-13)
    np.testing.assert_allclose(sg.cfc_filter(x.T, FS, 600, axis=1), y.T, atol=1e-13)


def test_cfc_bad_input():
    x = np.zeros(100)
    for fs in (0.0, -1.0, np.nan):
        with pytest.raises(InputError) as e:
            sg.cfc_filter(x, fs, 60)
        assert e.value.field == "fs"
    with pytest.raises(InputError) as e:
        sg.cfc_filter(x, 5_000.0, 1000)  # below 10×CFC
    assert e.value.field == "fs" and "10" in str(e.value)
    sg.cfc_filter(x, 10_000.0, 1000)  # exactly at the bound is accepted
    with pytest.raises(InputError) as e:
        sg.cfc_filter(x, FS, 0)
    assert e.value.field == "cfc"
    bad = np.ones(100)
    bad[17] = np.nan
    with pytest.raises(InputError) as e:
        sg.cfc_filter(bad, FS, 60)
    assert e.value.field == "x" and "17" in str(e.value)


# ------------------------------------------------------------------------------ peaks and RMS

def test_peaks_and_peak_info_on_known_signal():
    t = np.arange(11) * 0.1
    x = np.array([0.0, 1.0, -2.0, 3.0, -7.5, 2.0, 7.5, 0.0, 1.0, -1.0, 0.5])
    assert float(sg.peaks(x)) == 7.5
    info = sg.peak_info(x, t)
    assert info["value"] == -7.5 and info["abs"] == 7.5 and info["index"] == 4
    assert info["time_s"] == pytest.approx(0.4)
    X = np.column_stack([x, 2 * x, -np.arange(11.0)])
    np.testing.assert_array_equal(sg.peaks(X), [7.5, 15.0, 10.0])
    np.testing.assert_array_equal(sg.peaks(X.T, axis=1), [7.5, 15.0, 10.0])
    assert float(sg.peaks(x, fs=1000.0, cfc=None)) == 7.5  # cfc None is raw even with fs


def test_peaks_with_cfc_filters_first():
    fs = 20_000.0
    t = np.arange(4000) / fs
    x = np.sin(2 * np.pi * 20 * t)
    x[2000] += 50.0  # one-sample spike, removed by CFC 60
    raw = sg.peaks(x)
    filt = sg.peaks(x, fs=fs, cfc=60)
    ref = np.max(np.abs(sg.cfc_filter(x, fs, 60)))
    assert raw >= 50 and float(filt) == pytest.approx(ref) and filt < 2.0
    info = sg.peak_info(x, t, cfc=60)  # fs inferred from t
    assert info["abs"] == pytest.approx(float(filt))
    with pytest.raises(InputError) as e:
        sg.peaks(x, cfc=60)
    assert e.value.field == "fs"


def test_rms():
    t = np.arange(10_000) / 10_000.0
    x = 3.0 * np.sin(2 * np.pi * 50 * t)
    assert float(sg.rms(x)) == pytest.approx(3.0 / np.sqrt(2), rel=1e-9)
    np.testing.assert_allclose(sg.rms(np.column_stack([x, np.full_like(x, -2.0)])),
                               [3.0 / np.sqrt(2), 2.0], rtol=1e-9)


# -------------------------------------------------------------------------------------- SRS

def half_sine(peak, dur):
    return lambda t: peak * np.sin(np.pi * t / dur) if 0.0 <= t <= dur else 0.0


def brute_force_srs(peak, dur, fn, q, t_end):
    """max |absolute acceleration| of x'' + 2ζωx' + ω²x = −a_base by tight solve_ivp."""
    zeta, w = 1 / (2 * q), 2 * np.pi * fn
    base = half_sine(peak, dur)

    def rhs(t, y):
        return [y[1], -base(t) - 2 * zeta * w * y[1] - w * w * y[0]]

    best, y0 = 0.0, [0.0, 0.0]
    # integrate across the pulse and the residual separately: the forcing has a kink at t = dur
    for t0, t1 in ((0.0, dur), (dur, t_end)):
        sol = integrate.solve_ivp(rhs, (t0, t1), y0, method="DOP853", rtol=1e-10, atol=1e-12,
                                  dense_output=True)
        tt = np.linspace(t0, t1, int((t1 - t0) * fn * 400) + 50)
        x, v = sol.sol(tt)
        best = max(best, np.max(np.abs(2 * zeta * w * v + w * w * x)))
        y0 = sol.y[:, -1]
    return best


def test_srs_half_sine_matches_brute_force():
    peak, dur, q = 100 * sg.G0, 1e-3, 10.0
    fs = 200_000.0
    fmin = 100.0
    t_end = dur + 1.5 / fmin  # long enough for the residual peak at the lowest frequency
    t = np.arange(int(round(t_end * fs)) + 1) / fs
    a = np.where(t <= dur, peak * np.sin(np.pi * t / dur), 0.0)
    freqs = np.array([100.0, 200.0, 400.0, 700.0, 1000.0, 1500.0, 2000.0, 3000.0, 4000.0])
    got = sg.srs(a, fs, freqs, q=q)
    ref = np.array([brute_force_srs(peak, dur, f, q, t[-1]) for f in freqs])
    np.testing.assert_allclose(got, ref, rtol=0.02)
    # the spectrum rises through the pulse's frequency 1/dur: a real test of shape
    assert got[0] < 0.5 * peak < got[4]


def test_srs_high_frequency_tends_to_peak_and_columns():
    peak, dur = 100 * sg.G0, 1e-3
    fs = 500_000.0
    t = np.arange(int(0.003 * fs)) / fs
    a = np.where(t <= dur, peak * np.sin(np.pi * t / dur), 0.0)
    hi = sg.srs(a, fs, [10_000.0, 20_000.0, 50_000.0])
    err = np.abs(hi / peak - 1)
    assert err[-1] < 0.01 and err[-1] < err[0]
    two = sg.srs(np.column_stack([a, 2 * a]), fs, [1000.0, 20_000.0])
    assert two.shape == (2, 2)
    np.testing.assert_allclose(two[:, 1], 2 * two[:, 0], rtol=1e-12)


def test_srs_bad_input():
    a = np.zeros(1000)
    with pytest.raises(InputError) as e:
        sg.srs(a, 10_000.0, [100.0, 1001.0])
    assert e.value.field == "freqs"
    sg.srs(a, 10_000.0, [100.0, 1000.0])  # exactly fs/10 is allowed
    with pytest.raises(InputError) as e:
        sg.srs(a, 0.0, [10.0])
    assert e.value.field == "fs"
    with pytest.raises(InputError) as e:
        sg.srs(a, 10_000.0, [100.0], q=0.4)
    assert e.value.field == "q"
    a[3] = np.inf
    with pytest.raises(InputError) as e:
        sg.srs(a, 10_000.0, [100.0])
    assert e.value.field == "accel"


# -------------------------------------------------------------------------------------- PSD

def test_psd_sine_total_power():
    fs, A = 10_000.0, 30.0
    t = np.arange(2**16) / fs
    x = A * np.sin(2 * np.pi * 123.4 * t)
    f, p = sg.psd(x, fs)
    df = f[1] - f[0]
    assert np.sum(p) * df == pytest.approx((A / sg.G0) ** 2 / 2, rel=0.01)
    assert f[np.argmax(p)] == pytest.approx(123.4, abs=df)
    _, p_si = sg.psd(x, fs, units_in_g=False)
    np.testing.assert_allclose(p_si, p * sg.G0**2, rtol=1e-12)


def test_psd_white_noise_level():
    fs, sigma = 8_000.0, 4.0
    x = np.random.default_rng(3).normal(0.0, sigma, 2**17)
    f, p = sg.psd(x, fs, nperseg=1024, units_in_g=False)
    assert len(f) == 513 and f[-1] == pytest.approx(fs / 2)
    level = np.mean(p[1:-1])
    assert level == pytest.approx(sigma**2 / (fs / 2), rel=0.03)
    # two channels along axis 0
    f2, p2 = sg.psd(np.column_stack([x, 2 * x]), fs, nperseg=1024)
    np.testing.assert_allclose(p2[:, 1], 4 * p2[:, 0], rtol=1e-12)
    with pytest.raises(InputError) as e:
        sg.psd(x, fs, nperseg=1)
    assert e.value.field == "nperseg"


# -------------------------------------------------------------------------- comparison metrics

def test_sprague_geers_and_russell_identical_and_scaled():
    t = np.linspace(0, 1, 1001)
    m = np.sin(2 * np.pi * 3 * t) * np.exp(-t)
    assert sg.sprague_geers(m, m) == pytest.approx((0.0, 0.0, 0.0), abs=1e-7)
    assert sg.russell(m, m) == pytest.approx((0.0, 0.0, 0.0), abs=1e-7)
    M, P, C = sg.sprague_geers(m, 1.1 * m)
    assert M == pytest.approx(0.1, abs=1e-12)
    assert P == pytest.approx(0.0, abs=1e-7) and C == pytest.approx(0.1, abs=1e-6)
    RM, P, RC = sg.russell(m, 1.1 * m)
    r = (1.21 - 1.0) / 1.1
    assert RM == pytest.approx(np.log10(1 + r), rel=1e-12)
    assert RC == pytest.approx(np.sqrt(np.pi / 4) * np.log10(1 + r), rel=1e-6)
    RM, _, _ = sg.russell(m, m / 1.1)
    assert RM == pytest.approx(-np.log10(1 + r), rel=1e-12)  # under-prediction is negative


@pytest.mark.parametrize("phi", [0.1, 0.5, 1.0, 2.5])
def test_sprague_geers_phase_of_shifted_sine(phi):
    n, periods = 4000, 5
    th = 2 * np.pi * periods * np.arange(n) / n  # whole periods, endpoint excluded
    M, P, C = sg.sprague_geers(np.sin(th), np.sin(th - phi))
    assert P == pytest.approx(phi / np.pi, abs=1e-9)
    assert M == pytest.approx(0.0, abs=1e-9)
    assert C == pytest.approx(phi / np.pi, abs=1e-9)


def test_compare_dict():
    t = np.linspace(0, 1, 2001)
    m = np.sin(2 * np.pi * 2 * t)
    c = 1.2 * m + 0.1
    out = sg.compare(m, c)
    assert out["sprague_geers"]["M"] == pytest.approx(sg.sprague_geers(m, c)[0])
    assert out["russell"]["RC"] == pytest.approx(sg.russell(m, c)[2])
    assert out["peak_error"] == pytest.approx((np.max(np.abs(c)) - 1.0) / 1.0)
    assert out["rms_error"] == pytest.approx(np.sqrt(np.mean((c - m) ** 2) / np.mean(m**2)))
    assert out["correlation"] == pytest.approx(1.0)


def test_comparison_bad_input():
    m = np.ones(10)
    with pytest.raises(InputError) as e:
        sg.sprague_geers(m, np.ones(11))
    assert e.value.field == "computed" and "10" in str(e.value)
    with pytest.raises(InputError) as e:
        sg.sprague_geers(np.zeros(10), m)
    assert e.value.field == "measured"
    bad = m.copy()
    bad[2] = np.nan
    with pytest.raises(InputError) as e:
        sg.russell(m, bad)
    assert e.value.field == "computed"


# --------------------------------------------------------------------------------- resample

def test_resample_linear_matches_np_interp():
    rng = np.random.default_rng(4)
    ts = np.cumsum(rng.uniform(0.5, 1.5, 50))
    xs = np.column_stack([np.sin(ts), ts**2])
    td = np.linspace(ts[0], ts[-1], 333)
    got = sg.resample(ts, xs, td)
    np.testing.assert_allclose(got[:, 0], np.interp(td, ts, xs[:, 0]), atol=1e-12)
    np.testing.assert_allclose(got[:, 1], np.interp(td, ts, xs[:, 1]), rtol=1e-12)
    np.testing.assert_allclose(sg.resample(ts, xs[:, 0], ts), xs[:, 0], atol=1e-12)


def test_resample_bad_input():
    ts = np.array([0.0, 1.0, 2.0])
    with pytest.raises(InputError) as e:
        sg.resample(ts, [0.0, 1.0, 2.0], [0.5, 2.5])
    assert e.value.field == "t_dst"
    with pytest.raises(InputError) as e:
        sg.resample([0.0, 1.0, 1.0], [0.0, 1.0, 2.0], [0.5])
    assert e.value.field == "t_src"
    with pytest.raises(InputError) as e:
        sg.resample(ts, [0.0, 1.0], [0.5])
    assert e.value.field == "x_src"
