"""Track irregularity: target spectra, random rail profiles, sleeper sag, CSV profiles, PSD plots.

Conventions (REFERENCE §3):

* SI inside: x and deviations in m, spatial frequency Ω in rad/m, PSD S(Ω) in m²/(rad/m).
* Every PSD here is ONE-SIDED in Ω: ∫ S(Ω) dΩ over a band [Ω1, Ω2] (Ω > 0 only) is the variance of
  the profile restricted to that band. FRA classes use S = k·A·Ωc²/(Ω²(Ω²+Ωc²)) with k = 0.25 and
  A converted from cm²·rad/m to m²·rad/m (×1e-4); the matching realisation is
  r(x) = Σ √(2·S(Ω_k)·ΔΩ)·cos(Ω_k·x + φ_k), whose variance Σ a_k²/2 = Σ S ΔΩ is the band integral.
  (Codes that use 2π·A with √(4SΔΩ) follow a two-sided convention; we do not.)
* Band limits are given as wavelengths band_m = (λmin, λmax) in m: Ω ∈ [2π/λmax, 2π/λmin].
* z is vertical (positive up), y lateral (positive left), for each of the two rails.
* Randomness: ``make_profile(seed)`` spawns ``numpy.random.SeedSequence(seed).spawn(4)`` children
  in the order z_left, z_right, y_left, y_right, and each rail/direction is realised with
  ``numpy.random.default_rng(child)``: the four are independent and the same seed gives a
  bit-identical profile.
"""

from __future__ import annotations

import csv
import math
import numbers
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rocketsled_mb.errors import InputError

# FRA classes 1-6 (US DOT/FRA/ORD-83/03): Av, Aa [cm²·rad/m], Ωs, Ωc [rad/m].
# Ωs belongs to the cross-level and gauge forms, which this module does not model; kept for reference.
FRA_TABLE = {
    1: (1.2107, 3.3634, 0.6046, 0.8245),
    2: (1.0181, 1.2107, 0.9308, 0.8245),
    3: (0.6816, 0.4128, 0.8520, 0.8245),
    4: (0.5376, 0.3027, 1.1312, 0.8245),
    5: (0.2095, 0.0762, 0.8209, 0.8245),
    6: (0.0339, 0.0339, 0.4380, 0.8245),
}
FRA_K = 0.25
_CM2_TO_M2 = 1e-4

# German low/high interference: Av, Aa [m²·rad/m]; Ωc, Ωr [rad/m].
GERMAN_TABLE = {
    "german-low": (4.032e-7, 2.119e-7),
    "german-high": (1.080e-6, 6.125e-7),
}
GERMAN_OMEGA_C = 0.8246
GERMAN_OMEGA_R = 0.0206

SPECTRA = tuple(f"fra{c}" for c in FRA_TABLE) + tuple(GERMAN_TABLE)
KINDS = ("vertical", "alignment")
PROFILE_KINDS = SPECTRA + ("points", "file", "none")
DEFAULT_BAND_M = (1.524, 304.8)

# Length units accepted in CSV headers and file_unit, to metres.
_UNITS = {"m": 1.0, "cm": 1e-2, "mm": 1e-3, "um": 1e-6}
_CSV_COLUMNS = ("x", "z_left", "z_right", "y_left", "y_right")

# Harmonics per chunk of the direct sum: keeps the (points × harmonics) phase matrix near 8 MB.
_CHUNK_ELEMENTS = 1 << 20


# --------------------------------------------------------------------------------------------------
# validation helpers

def _finite_float(field: str, value, expected: str, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise InputError(field, value, expected)
    v = float(value)
    if not math.isfinite(v) or (positive and v <= 0.0):
        raise InputError(field, value, expected)
    return v


def _check_spectrum(name) -> None:
    if name not in SPECTRA:
        raise InputError("track.spectrum", name, "one of " + ", ".join(SPECTRA))


def _check_kind(kind) -> None:
    if kind not in KINDS:
        raise InputError("track.kind", kind, "'vertical' or 'alignment'")


def _check_band(band_m, dx: float, length: float) -> tuple[float, float]:
    try:
        lo, hi = (float(b) for b in band_m)
    except (TypeError, ValueError):
        raise InputError("track.band_m", band_m, "(λmin, λmax) in m, two numbers") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 < lo < hi):
        raise InputError("track.band_m", band_m, "(λmin, λmax) in m with 0 < λmin < λmax")
    # A tiny relative slack so that e.g. band (0.2, ...) with dx 0.05 is not rejected by round-off.
    if lo < 4.0 * dx * (1.0 - 1e-12):
        raise InputError("track.band_m", band_m,
                         f"λmin ≥ 4·dx = {4.0 * dx:g} m: a grid with dx = {dx:g} m cannot resolve "
                         "shorter wavelengths")
    if hi > length * (1.0 + 1e-12):
        raise InputError("track.band_m", band_m,
                         f"λmax ≤ track length {length:g} m (longer waves do not fit the track)")
    return lo, hi


def _rng(seed) -> np.random.Generator:
    if isinstance(seed, np.random.Generator):
        return seed
    if isinstance(seed, np.random.SeedSequence):
        return np.random.default_rng(seed)
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or int(seed) < 0:
        raise InputError("track.seed", seed, "a non-negative integer or a numpy Generator")
    return np.random.default_rng(int(seed))


def _grid_n(length: float, dx: float) -> int:
    # The grid covers at least the requested length (ceil), tolerant of length = m·dx round-off.
    return int(math.ceil(length / dx - 1e-9)) + 1


# --------------------------------------------------------------------------------------------------
# spectra

def _coefficients(name: str, kind: str) -> tuple[str, float, float, float]:
    """(family, amplitude [m²·rad/m] incl. k for FRA, Ωc, Ωr) for a validated name/kind."""
    if name.startswith("fra"):
        av, aa, _omega_s, omega_c = FRA_TABLE[int(name[3:])]
        a = (av if kind == "vertical" else aa) * _CM2_TO_M2
        return "fra", FRA_K * a, omega_c, 0.0
    av, aa = GERMAN_TABLE[name]
    return "german", (av if kind == "vertical" else aa), GERMAN_OMEGA_C, GERMAN_OMEGA_R


def psd(name: str, kind: str, omega) -> np.ndarray:
    """One-sided PSD S(Ω) [m²/(rad/m)] at spatial frequencies Ω [rad/m] (any shape, Ω > 0).

    name: one of SPECTRA; kind: 'vertical' or 'alignment'. Returns an array of Ω's shape.
    """
    _check_spectrum(name)
    _check_kind(kind)
    w = np.asarray(omega, dtype=float)
    bad = ~(np.isfinite(w) & (w > 0.0))
    if np.any(bad):
        raise InputError("track.omega", float(w[bad].ravel()[0]),
                         "finite spatial frequencies Ω > 0 rad/m")
    family, a, wc, wr = _coefficients(name, kind)
    w2 = w * w
    if family == "fra":
        return a * wc * wc / (w2 * (w2 + wc * wc))
    return a * wc * wc / ((w2 + wr * wr) * (w2 + wc * wc))


def _antiderivative(name: str, kind: str, w: np.ndarray) -> np.ndarray:
    """Closed-form ∫ S dΩ (partial fractions), so bin weights are exact however coarse the bins."""
    family, a, wc, wr = _coefficients(name, kind)
    if family == "fra":
        # Ωc²/(Ω²(Ω²+Ωc²)) = 1/Ω² − 1/(Ω²+Ωc²)
        return a * (-1.0 / w - np.arctan(w / wc) / wc)
    # Ωc²/((Ω²+Ωr²)(Ω²+Ωc²)) = Ωc²/(Ωc²−Ωr²)·[1/(Ω²+Ωr²) − 1/(Ω²+Ωc²)]
    return a * wc * wc / (wc * wc - wr * wr) * (np.arctan(w / wr) / wr - np.arctan(w / wc) / wc)


def band_variance(name: str, kind: str, band_m=DEFAULT_BAND_M) -> float:
    """∫ S(Ω) dΩ [m²] over the wavelength band band_m = (λmin, λmax) [m]: the profile variance."""
    _check_spectrum(name)
    _check_kind(kind)
    lo, hi = _check_band(band_m, 0.0, math.inf)
    f = _antiderivative(name, kind, np.array([2.0 * math.pi / hi, 2.0 * math.pi / lo]))
    return float(f[1] - f[0])


# --------------------------------------------------------------------------------------------------
# realisation

def _harmonics(name, kind, length_m, seed, band_m, dx, x0, n_harmonics):
    """Validated inputs → (n grid points, Ω_k, a_k, φ_k, FFT bin index or None)."""
    _check_spectrum(name)
    _check_kind(kind)
    length = _finite_float("track.length_m", length_m, "a track length > 0 m", positive=True)
    dx = _finite_float("track.dx_m", dx, "a grid step > 0 m", positive=True)
    x0 = _finite_float("track.x0_m", x0, "a finite start position in m")
    if dx >= length:
        raise InputError("track.dx_m", dx, f"a grid step < track length {length:g} m")
    lam_min, lam_max = _check_band(band_m, dx, length)
    if n_harmonics is not None and (isinstance(n_harmonics, bool)
                                    or not isinstance(n_harmonics, numbers.Integral)
                                    or n_harmonics < 1):
        raise InputError("track.n_harmonics", n_harmonics, "None (FFT grid) or an integer ≥ 1")
    rng = _rng(seed)
    n = _grid_n(length, dx)
    w_lo, w_hi = 2.0 * math.pi / lam_max, 2.0 * math.pi / lam_min

    if n_harmonics is None:
        # FFT grid over the record itself: ΔΩ = 2π/(n·dx) ≤ 2π/length, and the harmonics are
        # orthogonal on the n grid points, so the sample variance equals Σ a_k²/2.
        d_w = 2.0 * math.pi / (n * dx)
        k = np.arange(1, n // 2 + 1)
        centres = k * d_w
        lo = np.maximum(centres - 0.5 * d_w, w_lo)
        hi = np.minimum(centres + 0.5 * d_w, w_hi)
        keep = hi > lo
        k, centres, lo, hi = k[keep], centres[keep], lo[keep], hi[keep]
    else:
        edges = np.linspace(w_lo, w_hi, int(n_harmonics) + 1)
        lo, hi = edges[:-1], edges[1:]
        centres = 0.5 * (lo + hi)
        k = None
    # Each harmonic carries the exact spectral mass of its bin (∩ band), ≈ S(Ω_k)·ΔΩ inside the band;
    # the exact mass keeps the variance right at the steep low-Ω edge where a bin straddles the band.
    mass = _antiderivative(name, kind, hi) - _antiderivative(name, kind, lo)
    amp = np.sqrt(2.0 * np.maximum(mass, 0.0))
    phase = rng.uniform(0.0, 2.0 * math.pi, size=centres.size)
    return n, centres, amp, phase, k


def harmonics(name: str, kind: str, length_m: float, seed, band_m=DEFAULT_BAND_M, dx=0.05, x0=0.0,
              n_harmonics=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The harmonics behind ``realise`` with the same arguments: Ω_k [rad/m], a_k [m], φ_k [rad], each (K,).

    r(x) = Σ a_k·cos(Ω_k·x + φ_k) with x the absolute position [m]. Same seed → same harmonics.
    """
    _, w, a, phi, _ = _harmonics(name, kind, length_m, seed, band_m, dx, x0, n_harmonics)
    return w, a, phi


def harmonic_sum(omega, amp, phase, x) -> tuple[np.ndarray, np.ndarray]:
    """Σ a·cos(Ω·x + φ) and its analytic derivative at x [m] (any shape), chunked over x."""
    omega, amp, phase = (np.asarray(v, dtype=float).ravel() for v in (omega, amp, phase))
    xs = np.asarray(x, dtype=float)
    flat = xs.ravel()
    r = np.empty(flat.size)
    dr = np.empty(flat.size)
    slope_amp = -amp * omega
    step = max(1, _CHUNK_ELEMENTS // max(1, omega.size))
    for s in range(0, flat.size, step):
        arg = np.outer(flat[s:s + step], omega)
        arg += phase
        r[s:s + step] = np.cos(arg) @ amp
        dr[s:s + step] = np.sin(arg) @ slope_amp
    return r.reshape(xs.shape), dr.reshape(xs.shape)


def _grid_sum(omega, amp, phase, x0: float, dx: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """harmonic_sum on x_j = x0 + j·dx, j < n: same result, a fraction of the transcendental calls."""
    # On a uniform grid e^{i(Ω x_j + φ)} = e^{i(Ω x_s + φ)}·e^{iΩ dx b} for a block starting at x_s:
    # the block's rotation table is computed once and each block needs only K exponentials.
    block = max(1, min(n, (_CHUNK_ELEMENTS // 2) // max(1, omega.size)))
    rotation = np.exp(1j * np.outer(dx * np.arange(block), omega))
    slope_amp = amp * omega
    r = np.empty(n)
    dr = np.empty(n)
    for s in range(0, n, block):
        m = min(block, n - s)
        z = rotation[:m] * np.exp(1j * (omega * (x0 + s * dx) + phase))
        r[s:s + m] = z.real @ amp
        dr[s:s + m] = -(z.imag @ slope_amp)
    return r, dr


def realise(name: str, kind: str, length_m: float, seed, band_m=DEFAULT_BAND_M, dx=0.05, x0=0.0,
            n_harmonics=None) -> tuple[np.ndarray, np.ndarray]:
    """Random profile r(x) and slope dr/dx on the grid by harmonic superposition r(x)=Σ √(2S(Ω_k)ΔΩ)·cos(Ω_k x + φ_k), φ_k uniform on [0,2π).

    Grid x_i = x0 + i·dx, i = 0..n-1, n = ceil(length_m/dx) + 1; returns r [m] and dr/dx [-], each (n,).
    band_m = (λmin, λmax) [m] with 4·dx ≤ λmin < λmax ≤ length_m. n_harmonics=None puts the harmonics
    on the record's FFT grid (ΔΩ = 2π/(n·dx)) and sums them with an inverse real FFT; an integer puts
    that many on uniform bins across the band and sums them directly (chunked). In both cases
    √(2S(Ω_k)ΔΩ) is taken as √(2·∫_bin S dΩ) (closed form) and the slope is the analytic derivative
    of the sum, not a finite difference.
    """
    n, w, a, phi, k = _harmonics(name, kind, length_m, seed, band_m, dx, x0, n_harmonics)
    if k is None:
        return _grid_sum(w, a, phi, float(x0), float(dx), n)
    # irfft(X)[j] = (1/n)·[X_0 + 2·Re Σ X_k e^{2πi kj/n} + …]; DC and Nyquist are never in the band,
    # so X_k = (n/2)·a_k·e^{i(φ_k + Ω_k x0)} gives Σ a_k cos(Ω_k x_j + φ_k) exactly.
    spec = np.zeros(n // 2 + 1, dtype=complex)
    spec[k] = (0.5 * n) * a * np.exp(1j * (phi + w * x0))
    r = np.fft.irfft(spec, n=n)
    spec[k] *= 1j * w
    dr = np.fft.irfft(spec, n=n)
    return r, dr


# --------------------------------------------------------------------------------------------------
# profile

_RAIL_FIELDS = ("z_left", "z_right", "y_left", "y_right", "dz_left", "dz_right", "dy_left", "dy_right")


@dataclass(frozen=True, eq=False)
class RailProfile:
    """Both rails on a uniform grid x_i = x0 + i·dx [m]: vertical z (positive up) and lateral y (positive left) deviations [m] and their slopes d/dx [-], each shape (n,).

    Arrays are stored as read-only float64 copies (n ≥ 2). Between grid points the profile is the
    cubic Hermite interpolant of the stored values and slopes, see ``evaluate``.
    """

    x0: float
    dx: float
    z_left: np.ndarray
    z_right: np.ndarray
    y_left: np.ndarray
    y_right: np.ndarray
    dz_left: np.ndarray
    dz_right: np.ndarray
    dy_left: np.ndarray
    dy_right: np.ndarray

    def __post_init__(self):
        object.__setattr__(self, "x0", _finite_float("profile.x0", self.x0, "a finite start in m"))
        object.__setattr__(self, "dx", _finite_float("profile.dx", self.dx, "a grid step > 0 m",
                                                     positive=True))
        n = None
        for name in _RAIL_FIELDS:
            arr = np.array(getattr(self, name), dtype=float)
            if arr.ndim != 1 or arr.size < 2:
                raise InputError(f"profile.{name}", arr.shape, "a 1-D array of ≥ 2 values")
            if n is None:
                n = arr.size
            elif arr.size != n:
                raise InputError(f"profile.{name}", arr.shape, f"shape ({n},) like z_left")
            if not np.all(np.isfinite(arr)):
                raise InputError(f"profile.{name}", "non-finite values", "finite values")
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    @property
    def x(self) -> np.ndarray:
        """Grid positions x_i = x0 + i·dx [m], shape (n,)."""
        return self.x0 + self.dx * np.arange(self.z_left.size)

    @property
    def length(self) -> float:
        """Grid span (n-1)·dx [m]."""
        return (self.z_left.size - 1) * self.dx

    def evaluate(self, rail: str, quantity: str, x) -> tuple[np.ndarray, np.ndarray]:
        """Value and slope at x [m] by cubic Hermite interpolation between grid points (using the stored values and slopes); rail 'left'/'right', quantity 'z'/'y'. Raises InputError outside the grid.

        Scheme (the one the native contact law reproduces): u = (x - x0)/dx, i = floor(u) clamped to
        [0, n-2], t = u - i, p_i, m_i the stored value and slope at x_i;
            h00 = 2t³-3t²+1, h10 = t³-2t²+t, h01 = -2t³+3t², h11 = t³-t²
            value = h00·p_i + h10·dx·m_i + h01·p_{i+1} + h11·dx·m_{i+1}
            slope = (6t²-6t)·(p_i - p_{i+1})/dx + (3t²-4t+1)·m_i + (3t²-2t)·m_{i+1}
        (the slope is the derivative of the same cubic). u within 1e-9 of an integer is snapped to it,
        so grid points return the stored values exactly. Returns two arrays of x's shape.
        """
        if rail not in ("left", "right"):
            raise InputError("profile.rail", rail, "'left' or 'right'")
        if quantity not in ("z", "y"):
            raise InputError("profile.quantity", quantity, "'z' or 'y'")
        p = getattr(self, f"{quantity}_{rail}")
        m = getattr(self, f"d{quantity}_{rail}")
        xs = np.asarray(x, dtype=float)
        n = p.size
        u = (xs - self.x0) / self.dx
        if xs.size and not (np.all(np.isfinite(u)) and u.min() >= -1e-9 and u.max() <= n - 1 + 1e-9):
            bad = xs.ravel()[np.argmax(~np.isfinite(u.ravel()) | (u.ravel() < -1e-9)
                                       | (u.ravel() > n - 1 + 1e-9))]
            raise InputError("profile.evaluate x", float(bad),
                             f"x within the grid [{self.x0:g}, {self.x0 + self.length:g}] m")
        ur = np.rint(u)
        u = np.where(np.abs(u - ur) < 1e-9, ur, u)
        u = np.clip(u, 0.0, n - 1.0)
        i = np.minimum(np.floor(u).astype(np.intp), n - 2)
        t = u - i
        t2 = t * t
        t3 = t2 * t
        p0, p1 = p[i], p[i + 1]
        m0, m1 = self.dx * m[i], self.dx * m[i + 1]
        value = ((2.0 * t3 - 3.0 * t2 + 1.0) * p0 + (t3 - 2.0 * t2 + t) * m0
                 + (3.0 * t2 - 2.0 * t3) * p1 + (t3 - t2) * m1)
        # Slope terms kept in units of m_i (not dx·m_i/dx) so grid points return stored slopes exactly.
        slope = ((6.0 * t2 - 6.0 * t) * (p0 - p1) / self.dx
                 + (3.0 * t2 - 4.0 * t + 1.0) * m[i] + (3.0 * t2 - 2.0 * t) * m[i + 1])
        return value, slope


def sleeper_sag(x, spacing_m: float, amplitude_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Periodic sag between sleepers at x = j·s: z_s = -a·(1-cos(2πx/s))/2 [m] and its slope [-], x's shape."""
    xs = np.asarray(x, dtype=float)
    k = 2.0 * math.pi / spacing_m
    return -0.5 * amplitude_m * (1.0 - np.cos(k * xs)), -0.5 * amplitude_m * k * np.sin(k * xs)


def make_profile(spectrum: str, length_m: float, seed: int, band_m=DEFAULT_BAND_M, dx=0.05, x0=-20.0,
                 points_n: int = 20, file: str | None = None, file_unit: str = "m",
                 sleeper_spacing_m: float = 0.5, sleeper_amplitude_m: float = 0.0,
                 alignment: bool = True) -> RailProfile:
    """Both rails' profile on x_i = x0 + i·dx, i = 0..ceil(length_m/dx) [m].

    spectrum: one of SPECTRA (independent random realisations per rail and direction, streams as in
    the module docstring); "points" (the 001 paper's recipe: the fra5 realisation of the same
    streams sampled at ``points_n`` grid points i_j = round(linspace(0, n-1, points_n)) and joined
    by a not-a-knot cubic spline, whose derivative is the slope: deliberately coarse); "file"
    (``read_profile_csv(file, file_unit, dx)``; the file sets x0 and length, length_m/seed/band_m
    are ignored); "none" (all zeros). alignment=False zeroes y. With sleeper_amplitude_m = a > 0
    the sleeper sag -a·(1-cos(2πx/s))/2 (s = sleeper_spacing_m, x absolute) and its analytic slope
    are added to both rails' z.
    """
    if spectrum not in PROFILE_KINDS:
        raise InputError("track.spectrum", spectrum, "one of " + ", ".join(PROFILE_KINDS))
    dx = _finite_float("track.dx_m", dx, "a grid step > 0 m", positive=True)
    spacing = _finite_float("track.sleeper_spacing_m", sleeper_spacing_m, "a sleeper spacing > 0 m",
                            positive=True)
    sag = _finite_float("track.sleeper_amplitude_m", sleeper_amplitude_m, "a sag amplitude ≥ 0 m")
    if sag < 0.0:
        raise InputError("track.sleeper_amplitude_m", sleeper_amplitude_m, "a sag amplitude ≥ 0 m")
    if sag > 0.0 and spacing < 4.0 * dx * (1.0 - 1e-12):
        raise InputError("track.sleeper_spacing_m", sleeper_spacing_m,
                         f"a spacing ≥ 4·dx = {4.0 * dx:g} m so the grid resolves the sag")

    if spectrum == "file":
        if file is None:
            raise InputError("track.file", file, 'a CSV path when spectrum is "file"')
        base = read_profile_csv(file, unit=file_unit, dx=dx)
        x0, n = base.x0, base.z_left.size
        arrays = {f: np.array(getattr(base, f)) for f in _RAIL_FIELDS}
    else:
        length = _finite_float("track.length_m", length_m, "a track length > 0 m", positive=True)
        x0 = _finite_float("track.x0_m", x0, "a finite start position in m")
        if dx >= length:
            raise InputError("track.dx_m", dx, f"a grid step < track length {length:g} m")
        n = _grid_n(length, dx)
        arrays = {f: np.zeros(n) for f in _RAIL_FIELDS}
        if spectrum != "none":
            if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or int(seed) < 0:
                raise InputError("track.seed", seed, "a non-negative integer")
            if spectrum == "points":
                if (isinstance(points_n, bool) or not isinstance(points_n, numbers.Integral)
                        or not 4 <= points_n <= n):
                    raise InputError("track.points_n", points_n, f"an integer in [4, {n}]")
            streams = np.random.SeedSequence(int(seed)).spawn(4)
            name = "fra5" if spectrum == "points" else spectrum
            grid = x0 + dx * np.arange(n)
            targets = [("z_left", "vertical"), ("z_right", "vertical"),
                       ("y_left", "alignment"), ("y_right", "alignment")]
            for (field, kind), stream in zip(targets, streams):
                if field.startswith("y") and not alignment:
                    continue
                r, dr = realise(name, kind, length, np.random.default_rng(stream), band_m, dx, x0)
                if spectrum == "points":
                    r, dr = _points_spline(grid, r, points_n)
                arrays[field], arrays["d" + field] = r, dr

    if not alignment:
        for f in ("y_left", "y_right", "dy_left", "dy_right"):
            arrays[f] = np.zeros(n)
    if sag > 0.0:
        zs, dzs = sleeper_sag(x0 + dx * np.arange(n), spacing, sag)
        for rail in ("left", "right"):
            arrays[f"z_{rail}"] = arrays[f"z_{rail}"] + zs
            arrays[f"dz_{rail}"] = arrays[f"dz_{rail}"] + dzs
    return RailProfile(x0=x0, dx=dx, **arrays)


def _points_spline(grid: np.ndarray, r: np.ndarray, points_n: int) -> tuple[np.ndarray, np.ndarray]:
    from scipy.interpolate import CubicSpline

    # Knots on grid points: every grid interval then lies inside one spline piece, so the Hermite
    # interpolant of (value, slope) reproduces the spline exactly between grid points too.
    idx = np.unique(np.rint(np.linspace(0, grid.size - 1, points_n)).astype(np.intp))
    spline = CubicSpline(grid[idx], r[idx])
    out = spline(grid)
    out[idx] = r[idx]  # spline evaluation at its own knots can differ in the last bit
    return out, spline(grid, 1)


# --------------------------------------------------------------------------------------------------
# CSV in / out

def _parse_header(path: str, header: list[str], unit: str) -> dict[str, tuple[int, float]]:
    """Column name → (index, factor to m). A suffix _m/_mm/... overrides ``unit``."""
    cols: dict[str, tuple[int, float]] = {}
    for j, raw in enumerate(header):
        name = raw.strip().lower()
        base, factor = name, _UNITS[unit]
        for suffix, f in _UNITS.items():
            if name.endswith("_" + suffix) and name[: -len(suffix) - 1] in _CSV_COLUMNS:
                base, factor = name[: -len(suffix) - 1], f
                break
        if base in _CSV_COLUMNS:
            if base in cols:
                raise InputError(f"{path}: column {raw.strip()!r}", raw, f"one column for {base}")
            cols[base] = (j, factor)
    for need in ("x", "z_left", "z_right"):
        if need not in cols:
            raise InputError(f"{path}: header", ",".join(header),
                             f"a column {need!r} (or {need}_m, {need}_mm): columns "
                             "x,z_left,z_right[,y_left,y_right]")
    if ("y_left" in cols) != ("y_right" in cols):
        raise InputError(f"{path}: header", ",".join(header), "both y_left and y_right, or neither")
    return cols


def read_profile_csv(path, unit: str = "m", dx: float = 0.05) -> RailProfile:
    """Profile from a CSV with columns x,z_left,z_right[,y_left,y_right] resampled onto x_i = x[0] + i·dx.

    Header names may carry a unit suffix (x_m, x_mm, z_left_mm, …; m, cm, mm, um) that overrides
    ``unit``. Blank lines and lines starting with '#' are skipped. Each column is joined by a scipy
    CubicSpline (not-a-knot); values and slopes on the grid are the spline and its derivative.
    Rows in messages are file line numbers (header = line 1 unless preceded by comments).
    """
    from scipy.interpolate import CubicSpline

    p = str(path)
    if unit not in _UNITS:
        raise InputError("track.file_unit", unit, "one of " + ", ".join(_UNITS))
    dx = _finite_float("track.dx_m", dx, "a grid step > 0 m", positive=True)
    try:
        with open(p, newline="") as fh:
            lines = [(i + 1, row) for i, row in enumerate(csv.reader(fh))]
    except OSError as exc:
        raise InputError("track.file", p, f"a readable CSV file ({exc.strerror})") from None
    lines = [(ln, row) for ln, row in lines
             if row and any(c.strip() for c in row) and not row[0].lstrip().startswith("#")]
    if not lines:
        raise InputError(f"{p}: header", "empty file", "a header x,z_left,z_right[,y_left,y_right]")
    cols = _parse_header(p, lines[0][1], unit)
    rows = lines[1:]
    if len(rows) < 4:
        raise InputError(f"{p}: rows", len(rows), "at least 4 data rows")
    data = {name: np.empty(len(rows)) for name in cols}
    for r, (ln, row) in enumerate(rows):
        for name, (j, factor) in cols.items():
            if j >= len(row):
                raise InputError(f"{p}: row {ln} column {name}", "missing", "a number")
            try:
                v = float(row[j])
            except ValueError:
                raise InputError(f"{p}: row {ln} column {name}", row[j], "a number") from None
            if not math.isfinite(v):
                raise InputError(f"{p}: row {ln} column {name}", row[j], "a finite number")
            data[name][r] = v * factor
    x = data["x"]
    step = np.diff(x)
    if np.any(step <= 0.0):
        r = int(np.argmax(step <= 0.0)) + 1
        raise InputError(f"{p}: row {rows[r][0]} column x", float(x[r]),
                         f"x strictly increasing (previous row has {x[r - 1]:g} m)")
    n = int(math.floor((x[-1] - x[0]) / dx + 1e-9)) + 1
    if n < 2:
        raise InputError(f"{p}: column x", f"span {x[-1] - x[0]:g} m", f"a span ≥ dx = {dx:g} m")
    grid = x[0] + dx * np.arange(n)
    grid[-1] = min(grid[-1], x[-1])  # floor tolerance can overshoot the last sample by round-off
    arrays = {}
    for name in ("z_left", "z_right", "y_left", "y_right"):
        if name in data:
            spline = CubicSpline(x, data[name])
            arrays[name], arrays["d" + name] = spline(grid), spline(grid, 1)
        else:
            arrays[name], arrays["d" + name] = np.zeros(n), np.zeros(n)
    return RailProfile(x0=float(x[0]), dx=dx, **arrays)


def welch_psd(r, dx: float, nperseg: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """One-sided Welch estimate: Ω [rad/m], S_Ω [m²/(rad/m)] (scipy.signal.welch with fs = 1/dx samples per metre, S_Ω = S_f/(2π), Ω = 2πf).

    r: (n,) samples [m] at spacing dx [m]. nperseg=None uses the largest power of two ≤ n/8
    (at least 256, at most n). Hann window, 50 % overlap, mean removed per segment.
    """
    from scipy.signal import welch

    r = np.asarray(r, dtype=float)
    if r.ndim != 1 or r.size < 8 or not np.all(np.isfinite(r)):
        raise InputError("welch_psd.r", getattr(r, "shape", r), "a finite 1-D array of ≥ 8 samples")
    dx = _finite_float("welch_psd.dx", dx, "a sample spacing > 0 m", positive=True)
    if nperseg is None:
        nperseg = min(r.size, max(256, 1 << max(0, int(math.floor(math.log2(max(1, r.size // 8)))))))
    f, s_f = welch(r, fs=1.0 / dx, nperseg=int(nperseg))
    return 2.0 * math.pi * f, s_f / (2.0 * math.pi)


def write_track_outputs(profile: RailProfile, out_dir, spectrum: str | None,
                        band_m=DEFAULT_BAND_M) -> dict:
    """Write out_dir/profile.csv (x_m,z_left_m,z_right_m,y_left_m,y_right_m, %.17g) and out_dir/psd.png.

    The plot shows the Welch PSD of each rail's z (and y if nonzero) over the target spectrum, drawn
    on band_m when ``spectrum`` is one of SPECTRA ("points" draws its fra5 parent). Returns
    {"profile_csv": str path, "psd_png": str path}.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    csv_path = out / "profile.csv"
    png_path = out / "psd.png"
    table = np.column_stack([profile.x, profile.z_left, profile.z_right, profile.y_left,
                             profile.y_right])
    np.savetxt(csv_path, table, delimiter=",", fmt="%.17g",
               header="x_m,z_left_m,z_right_m,y_left_m,y_right_m", comments="")

    fig, ax = plt.subplots(figsize=(7.0, 4.5))
    series = [("z_left", "vertical", "C0"), ("z_right", "vertical", "C1"),
              ("y_left", "alignment", "C2"), ("y_right", "alignment", "C3")]
    for field, kind, colour in series:
        r = getattr(profile, field)
        if field.startswith("y") and not np.any(r):
            continue
        if r.size >= 8 and np.any(r != r[0]):
            w, s = welch_psd(r, profile.dx)
            ax.loglog(w[1:], s[1:], color=colour, lw=0.8, alpha=0.8, label=f"Welch {field}")
    target = "fra5" if spectrum == "points" else spectrum
    if target in SPECTRA:
        lo, hi = (float(b) for b in band_m)
        w = np.geomspace(2.0 * math.pi / hi, 2.0 * math.pi / lo, 200)
        ax.loglog(w, psd(target, "vertical", w), "k--", lw=1.5, label=f"target {target} vertical")
        if np.any(profile.y_left) or np.any(profile.y_right):
            ax.loglog(w, psd(target, "alignment", w), "k:", lw=1.5,
                      label=f"target {target} alignment")
    # Out-of-band leakage sits many decades down; keep the axis on the band's dynamic range.
    lines = [ln.get_ydata() for ln in ax.get_lines()]
    if lines:
        top = 10.0 * max(float(np.max(y)) for y in lines)
        floor = (0.01 * float(np.min(psd(target, "alignment" if np.any(profile.y_left) else "vertical",
                                          w)))
                 if target in SPECTRA else top * 1e-10)
        ax.set_ylim(min(floor, top * 1e-3), top)
    ax.set_xlabel("spatial frequency Ω [rad/m]")
    ax.set_ylabel("one-sided PSD S [m²/(rad/m)]")
    ax.set_title(f"Track irregularity ({spectrum or 'profile'})")
    ax.grid(True, which="both", lw=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(png_path, dpi=100)
    plt.close(fig)
    return {"profile_csv": str(csv_path), "psd_png": str(png_path)}
