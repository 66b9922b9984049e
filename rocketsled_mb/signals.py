"""Signal processing for sled test and simulation channels (REFERENCE §4).

SAE J211 CFC filtering, peaks, RMS, shock response spectrum (Smallwood), Welch PSD, and
measured-vs-computed comparison metrics (Sprague–Geers, Russell). Accelerations are m/s² unless a
function says g; times in s; frequencies in Hz. Multi-channel arrays run along axis 0 (samples)
with channels in the remaining axes.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import signal as _sig

from rocketsled_mb.errors import InputError

G0 = 9.80665  # m/s² per g

# Nominal 3 dB corner of each SAE J211 class, for information (the design equations put the corner
# of the forward-backward filter at 5/3·CFC, i.e. 1666.7 Hz for CFC 1000, not 1650 Hz).
CFC_CLASSES = {60: 100.0, 180: 300.0, 600: 1000.0, 1000: 1650.0}

# Minimum sample rate accepted by cfc_filter, as a multiple of the CFC. The design is only defined
# for 2.0775·CFC < fs/2 (fs > 4.155·CFC); near that limit the prewarped corner is badly distorted,
# so we ask for the usual "sample at ≥ 10× CFC" practice.
CFC_MIN_FS_RATIO = 10.0

# Start-up transients of the J211 recursion are let decay to this fraction inside the padding.
_PAD_DECAY = 1e-6


# --------------------------------------------------------------------------------------------------
# validation helpers
# --------------------------------------------------------------------------------------------------

def _positive(value, field: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(field, value, "a positive finite number") from None
    if not math.isfinite(v) or v <= 0.0:
        raise InputError(field, value, "a positive finite number")
    return v


def _signal(x, field: str, max_ndim: int | None = None, min_len: int = 1) -> np.ndarray:
    """Finite float array with at least `min_len` samples along axis 0."""
    try:
        a = np.asarray(x, dtype=float)
    except (TypeError, ValueError):
        raise InputError(field, type(x).__name__, "a numeric array") from None
    if a.ndim == 0:
        raise InputError(field, a.item(), "an array of samples, not a scalar")
    if max_ndim is not None and a.ndim > max_ndim:
        raise InputError(field, f"shape {a.shape}", f"at most {max_ndim}-D")
    if a.shape[0] < min_len:
        raise InputError(field, f"{a.shape[0]} samples", f"at least {min_len} samples")
    if not np.all(np.isfinite(a)):
        bad = int(np.flatnonzero((~np.isfinite(a.reshape(a.shape[0], -1))).any(axis=1))[0])
        raise InputError(field, f"non-finite sample at index {bad}", "finite values (no NaN/inf)")
    return a


def _axis(a: np.ndarray, axis) -> int:
    try:
        ax = int(axis)
    except (TypeError, ValueError):
        raise InputError("axis", axis, f"an integer axis of a {a.ndim}-D array") from None
    if not -a.ndim <= ax < a.ndim:
        raise InputError("axis", axis, f"an axis of a {a.ndim}-D array")
    return ax % a.ndim


# --------------------------------------------------------------------------------------------------
# SAE J211 CFC filter
# --------------------------------------------------------------------------------------------------

def cfc_coefficients(fs: float, cfc: float) -> tuple[np.ndarray, np.ndarray]:
    """(b, a) of one pass of the J211 2-pole recursion, in scipy.signal.lfilter form.

    b = [a0, a1, a2], a = [1, −b1, −b2] with the J211 (a, b) naming of REFERENCE §4.
    """
    fs = _positive(fs, "fs")
    cfc = _positive(cfc, "cfc")
    if fs < CFC_MIN_FS_RATIO * cfc * (1.0 - 1e-12):
        raise InputError("fs", fs, f"≥ {CFC_MIN_FS_RATIO:g}×CFC = {CFC_MIN_FS_RATIO * cfc:g} Hz "
                         f"for CFC {cfc:g} (corner must sit well below Nyquist)")
    T = 1.0 / fs
    wd = 2.0 * math.pi * cfc * 2.0775
    wa = math.tan(wd * T / 2.0)
    r2 = math.sqrt(2.0)
    D = 1.0 + r2 * wa + wa * wa
    a0 = wa * wa / D
    a1 = 2.0 * a0
    a2 = a0
    b1 = -2.0 * (wa * wa - 1.0) / D
    b2 = (-1.0 + r2 * wa - wa * wa) / D
    return np.array([a0, a1, a2]), np.array([1.0, -b1, -b2])


def _pad_length(a: np.ndarray) -> int:
    # Both poles have radius sqrt(a[2]); pad long enough for a transient to fall to _PAD_DECAY.
    r = math.sqrt(a[2])
    return int(math.ceil(math.log(_PAD_DECAY) / math.log(r))) if 0.0 < r < 1.0 else 3


def cfc_filter(x, fs: float, cfc: int | float, axis: int = 0) -> np.ndarray:
    """SAE J211 channel-frequency-class filter (4-pole phaseless Butterworth), same shape as x.

    x: samples along `axis` (any units, returned unchanged in units); fs: sample rate [Hz], must be
    ≥ 10×CFC; cfc: class (60, 180, 600, 1000 or any positive value).

    The 2-pole J211 recursion runs forward then backward over the reversed output. Start-up
    transients: the record is extended at each end by its odd (point) reflection about the end
    sample, long enough for the recursion's transient to decay to 1e-6 (or n−1 samples if the
    record is shorter), and each pass starts from the recursion's steady state for the first
    padded sample; the padding is discarded afterwards. A constant or a straight line passes
    through unchanged, ends included.
    """
    b, a = cfc_coefficients(fs, cfc)
    xa = _signal(x, "x")
    ax = _axis(xa, axis)
    xm = np.moveaxis(xa, ax, 0)
    n = xm.shape[0]
    npad = min(n - 1, _pad_length(a))
    if npad > 0:
        head = 2.0 * xm[0] - xm[npad:0:-1]
        tail = 2.0 * xm[-1] - xm[-2:-npad - 2:-1]
        ext = np.concatenate([head, xm, tail], axis=0)
    else:
        ext = xm
    zi = _sig.lfilter_zi(b, a).reshape((2,) + (1,) * (ext.ndim - 1))
    y, _ = _sig.lfilter(b, a, ext, axis=0, zi=zi * ext[:1])
    y = y[::-1]
    y, _ = _sig.lfilter(b, a, y, axis=0, zi=zi * y[:1])
    y = y[::-1]
    if npad > 0:
        y = y[npad:npad + n]
    return np.moveaxis(np.ascontiguousarray(y), 0, ax)


# --------------------------------------------------------------------------------------------------
# peaks and RMS
# --------------------------------------------------------------------------------------------------

def _maybe_filter(x, fs, cfc, axis) -> np.ndarray:
    if cfc is None:
        return _signal(x, "x")
    if fs is None:
        raise InputError("fs", None, "the sample rate in Hz when cfc is given")
    return cfc_filter(x, fs, cfc, axis=axis)


def peaks(x, fs=None, cfc=None, axis=0) -> np.ndarray:
    """max |x| along `axis` after CFC filtering (cfc None: raw); shape of x without that axis."""
    y = _maybe_filter(x, fs, cfc, axis)
    return np.asarray(np.max(np.abs(y), axis=_axis(y, axis)))


def peak_info(x, t, fs=None, cfc=None) -> dict:
    """Largest-magnitude sample of a 1-D signal x (n,) with times t (n,) [s].

    Returns {"value": signed sample, "abs": |value|, "time_s": t at it, "index": int}; the first
    occurrence wins on ties. With cfc given and fs None, fs comes from t (which must then be
    uniformly spaced).
    """
    xa = _signal(x, "x", max_ndim=1)
    ta = _signal(t, "t", max_ndim=1)
    if ta.shape != xa.shape:
        raise InputError("t", f"{ta.shape[0]} samples", f"as many samples as x ({xa.shape[0]})")
    if cfc is not None and fs is None:
        if ta.size < 2:
            raise InputError("t", f"{ta.size} samples", "≥ 2 samples to infer fs")
        dt = np.diff(ta)
        mean_dt = (ta[-1] - ta[0]) / (ta.size - 1)
        if mean_dt <= 0 or np.max(np.abs(dt - mean_dt)) > 1e-6 * mean_dt:
            raise InputError("t", "non-uniform spacing", "uniform, increasing times (or give fs)")
        fs = 1.0 / mean_dt
    y = _maybe_filter(xa, fs, cfc, 0)
    i = int(np.argmax(np.abs(y)))
    return {"value": float(y[i]), "abs": float(abs(y[i])), "time_s": float(ta[i]), "index": i}


def rms(x, axis=0) -> np.ndarray:
    """Root-mean-square along `axis`; shape of x without that axis, units of x."""
    xa = _signal(x, "x")
    return np.asarray(np.sqrt(np.mean(xa * xa, axis=_axis(xa, axis))))


# --------------------------------------------------------------------------------------------------
# shock response spectrum
# --------------------------------------------------------------------------------------------------

def srs(accel, fs: float, freqs, q: float = 10.0) -> np.ndarray:
    """Maximax absolute-acceleration shock response spectrum.

    accel: base acceleration (n,) or (n, k) along axis 0; fs [Hz]; freqs: natural frequencies (m,)
    [Hz], each ≤ fs/10; q: quality factor (ζ = 1/(2Q), Q > 0.5). Returns peak |absolute response
    acceleration| per frequency, (m,) or (m, k), in the units of accel. Only the record as given is
    seen: append zeros to accel to include the residual (free-vibration) response.
    """
    fs = _positive(fs, "fs")
    a_in = _signal(accel, "accel")
    q = _positive(q, "q")
    if q <= 0.5:
        raise InputError("q", q, "> 0.5 (under-damped oscillator)")
    try:
        f = np.atleast_1d(np.asarray(freqs, dtype=float))
    except (TypeError, ValueError):
        raise InputError("freqs", freqs, "natural frequencies in Hz") from None
    if f.ndim != 1 or f.size == 0:
        raise InputError("freqs", f"shape {f.shape}", "a 1-D list of natural frequencies in Hz")
    if not np.all(np.isfinite(f)) or np.any(f <= 0):
        raise InputError("freqs", f.tolist(), "positive finite frequencies in Hz")
    if np.any(f > fs / 10.0 * (1.0 + 1e-12)):
        raise InputError("freqs", float(f.max()),
                         f"≤ fs/10 = {fs / 10.0:g} Hz (the recursion needs ≥ 10 samples per cycle)")
    zeta = 1.0 / (2.0 * q)
    T = 1.0 / fs
    out = np.empty((f.size,) + a_in.shape[1:])
    for j, fn in enumerate(f):
        wn = 2.0 * math.pi * fn
        wd = wn * math.sqrt(1.0 - zeta * zeta)
        E = math.exp(-zeta * wn * T)
        K = wd * T
        C = E * math.cos(K)
        Sp = E * math.sin(K) / K
        b = [1.0 - Sp, 2.0 * (Sp - C), E * E - Sp]
        a = [1.0, -2.0 * C, E * E]
        out[j] = np.max(np.abs(_sig.lfilter(b, a, a_in, axis=0)), axis=0)
    return out


# --------------------------------------------------------------------------------------------------
# power spectral density
# --------------------------------------------------------------------------------------------------

def psd(x, fs: float, nperseg: int | None = None,
        units_in_g: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """One-sided Welch PSD (Hann window, 50 % overlap, mean removed per segment).

    x: (n,) or (n, k) along axis 0 in m/s²; fs [Hz]. Returns (f [Hz] (m,), PSD (m,) or (m, k)) in
    g²/Hz when units_in_g, else (units of x)²/Hz. nperseg None: the largest power of two ≤ n/8
    (at least 256, at most n), which averages about 15 half-overlapping segments.
    """
    fs = _positive(fs, "fs")
    xa = _signal(x, "x", min_len=2)
    n = xa.shape[0]
    if nperseg is None:
        nperseg = min(n, max(256, 1 << max(int(math.floor(math.log2(max(n / 8.0, 1.0)))), 0)))
    else:
        if isinstance(nperseg, bool) or not isinstance(nperseg, (int, np.integer)) \
                or not 2 <= nperseg <= n:
            raise InputError("nperseg", nperseg, f"an integer in [2, {n}] (samples per segment)")
        nperseg = int(nperseg)
    f, p = _sig.welch(xa, fs=fs, window="hann", nperseg=nperseg, noverlap=nperseg // 2,
                      detrend="constant", return_onesided=True, scaling="density", axis=0)
    if units_in_g:
        p = p / (G0 * G0)
    return f, p


# --------------------------------------------------------------------------------------------------
# measured vs computed
# --------------------------------------------------------------------------------------------------

def _pair(measured, computed) -> tuple[np.ndarray, np.ndarray]:
    m = _signal(measured, "measured", max_ndim=1)
    c = _signal(computed, "computed", max_ndim=1)
    if c.shape != m.shape:
        raise InputError("computed", f"{c.shape[0]} samples",
                         f"as many samples as measured ({m.shape[0]}); resample() first")
    if not np.any(m):
        raise InputError("measured", "all zeros", "a signal with non-zero energy")
    if not np.any(c):
        raise InputError("computed", "all zeros", "a signal with non-zero energy")
    return m, c


def _psis(m: np.ndarray, c: np.ndarray) -> tuple[float, float, float, float]:
    mm = float(np.dot(m, m))
    cc = float(np.dot(c, c))
    mc = float(np.dot(m, c))
    # Sums stand in for the integrals: with a common uniform time base the dt factors cancel.
    P = math.acos(min(1.0, max(-1.0, mc / math.sqrt(mm * cc)))) / math.pi
    return mm, cc, mc, P


def sprague_geers(measured, computed) -> tuple[float, float, float]:
    """Sprague–Geers (M magnitude, P phase, C combined) of 1-D computed vs measured, same length."""
    m, c = _pair(measured, computed)
    mm, cc, _, P = _psis(m, c)
    M = math.sqrt(cc / mm) - 1.0
    return M, P, math.hypot(M, P)


def russell(measured, computed) -> tuple[float, float, float]:
    """Russell (RM magnitude, P phase, RC combined) of 1-D computed vs measured, same length."""
    m, c = _pair(measured, computed)
    mm, cc, _, P = _psis(m, c)
    r = (cc - mm) / math.sqrt(cc * mm)
    RM = math.copysign(math.log10(1.0 + abs(r)), r)
    return RM, P, math.sqrt(math.pi / 4.0 * (RM * RM + P * P))


def compare(measured, computed) -> dict:
    """All comparison metrics of 1-D computed vs measured on a common time base.

    {"sprague_geers": {"M","P","C"}, "russell": {"RM","P","RC"},
     "peak_error": (max|c| − max|m|)/max|m|, "rms_error": rms(c − m)/rms(m),
     "correlation": Pearson coefficient (nan if either signal is constant)}.
    """
    m, c = _pair(measured, computed)
    M, P, C = sprague_geers(m, c)
    RM, _, RC = russell(m, c)
    pm = float(np.max(np.abs(m)))
    if np.std(m) > 0 and np.std(c) > 0:
        corr = float(np.corrcoef(m, c)[0, 1])
    else:
        corr = float("nan")
    return {
        "sprague_geers": {"M": M, "P": P, "C": C},
        "russell": {"RM": RM, "P": P, "RC": RC},
        "peak_error": (float(np.max(np.abs(c))) - pm) / pm,
        "rms_error": float(np.sqrt(np.mean((c - m) ** 2)) / np.sqrt(np.mean(m * m))),
        "correlation": corr,
    }


def resample(t_src, x_src, t_dst) -> np.ndarray:
    """Linear interpolation of x_src (n,) or (n, ...) at times t_src (n,) [s] onto t_dst (p,).

    t_src must be strictly increasing; t_dst must stay within [t_src[0], t_src[-1]] (a slack of
    1e-9 of the mean source step absorbs rounding). Returns (p,) or (p, ...).
    """
    ts = _signal(t_src, "t_src", max_ndim=1, min_len=2)
    xs = _signal(x_src, "x_src")
    td = _signal(np.atleast_1d(t_dst), "t_dst", max_ndim=1)
    if xs.shape[0] != ts.shape[0]:
        raise InputError("x_src", f"{xs.shape[0]} samples", f"as many samples as t_src ({ts.size})")
    dts = np.diff(ts)
    if np.any(dts <= 0):
        i = int(np.flatnonzero(dts <= 0)[0])
        raise InputError("t_src", f"t[{i + 1}]={ts[i + 1]!r} ≤ t[{i}]={ts[i]!r}",
                         "strictly increasing times")
    slack = 1e-9 * (ts[-1] - ts[0]) / (ts.size - 1)
    lo, hi = float(td.min()), float(td.max())
    if lo < ts[0] - slack or hi > ts[-1] + slack:
        bad = lo if lo < ts[0] - slack else hi
        raise InputError("t_dst", bad, f"times within t_src's span [{ts[0]!r}, {ts[-1]!r}] s")
    tdc = np.clip(td, ts[0], ts[-1])
    i = np.clip(np.searchsorted(ts, tdc, side="right") - 1, 0, ts.size - 2)
    w = (tdc - ts[i]) / (ts[i + 1] - ts[i])
    w = w.reshape(w.shape + (1,) * (xs.ndim - 1))
    return xs[i] * (1.0 - w) + xs[i + 1] * w
