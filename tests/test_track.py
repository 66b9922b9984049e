"""Track irregularity: spectra, realisations, Hermite evaluation, sleepers, CSV I/O, bad input.

References are independent of the module: the closed forms of REFERENCE §3 typed here,
scipy.integrate.quad, scipy.signal.welch, scipy CubicSpline, numpy FFT and a direct cosine sum.
"""

import math

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.interpolate import CubicSpline
from scipy.signal import welch

from rocketsled_mb import track
from rocketsled_mb.errors import InputError

BAND = (1.524, 304.8)
W_LO, W_HI = 2 * math.pi / BAND[1], 2 * math.pi / BAND[0]


def quad_variance(name, kind, band=BAND):
    lo, hi = 2 * math.pi / band[1], 2 * math.pi / band[0]
    # The FRA form goes as Ω⁻² at the low edge: split the range so quad resolves it.
    pts = np.geomspace(lo, hi, 6)
    return sum(quad(lambda w: float(track.psd(name, kind, w)), a, b, epsrel=1e-11, limit=200)[0]
               for a, b in zip(pts[:-1], pts[1:]))


# --------------------------------------------------------------------------------------------- spectra

def test_psd_matches_reference_closed_forms():
    w = np.array([0.03, 0.5, 2.0])
    # REFERENCE §3, class 5 and German high, typed here independently of the module's tables.
    fra5_v = 0.25 * 0.2095e-4 * 0.8245**2 / (w**2 * (w**2 + 0.8245**2))
    fra5_a = 0.25 * 0.0762e-4 * 0.8245**2 / (w**2 * (w**2 + 0.8245**2))
    gh_v = 1.080e-6 * 0.8246**2 / ((w**2 + 0.0206**2) * (w**2 + 0.8246**2))
    gh_a = 6.125e-7 * 0.8246**2 / ((w**2 + 0.0206**2) * (w**2 + 0.8246**2))
    np.testing.assert_allclose(track.psd("fra5", "vertical", w), fra5_v, rtol=1e-12)
    np.testing.assert_allclose(track.psd("fra5", "alignment", w), fra5_a, rtol=1e-12)
    np.testing.assert_allclose(track.psd("german-high", "vertical", w), gh_v, rtol=1e-12)
    np.testing.assert_allclose(track.psd("german-high", "alignment", w), gh_a, rtol=1e-12)
    assert track.psd("fra1", "vertical", w).shape == w.shape
    assert set(track.SPECTRA) == {f"fra{i}" for i in range(1, 7)} | {"german-low", "german-high"}


@pytest.mark.parametrize("name", track.SPECTRA)
def test_band_variance_equals_quad(name):
    for kind in ("vertical", "alignment"):
        assert track.band_variance(name, kind, BAND) == pytest.approx(quad_variance(name, kind),
                                                                      rel=1e-8)


# ------------------------------------------------------------------------------------ realisations

LONG_M, DX = 20_000.0, 0.05
NPERSEG = 16384                                    # Welch resolution 2π/(NPERSEG·DX) ≈ 0.0077 rad/m
RES = 2 * math.pi / (NPERSEG * DX)
SEEDS = (11, 22, 33)


def octaves():
    """Octaves inside the band, kept 8 Welch bins clear of both edges, plus one ending at the top."""
    lo, hi = W_LO + 8 * RES, W_HI - 8 * RES
    out = []
    while 2 * lo <= hi:
        out.append((lo, 2 * lo))
        lo *= 2
    out.append((hi / 2, hi))
    return out


@pytest.mark.parametrize("name", ["fra5", "fra3", "german-high"])
@pytest.mark.parametrize("kind", ["vertical", "alignment"])
def test_welch_psd_and_variance_match_target(name, kind):
    target_var = quad_variance(name, kind)
    estimates = []
    for seed in SEEDS:
        r, _ = track.realise(name, kind, LONG_M, seed, BAND, DX)
        # Independent Welch: scipy with fs in samples per metre, converted to rad/m here.
        f, s_f = welch(r, fs=1 / DX, nperseg=NPERSEG)
        w, s = 2 * math.pi * f, s_f / (2 * math.pi)
        estimates.append(s)
        # On the record's FFT grid the harmonics are orthogonal, so one realisation's variance is the
        # band integral up to round-off; 3 % is the brief's bound and still catches a √2 slip.
        assert np.var(r) == pytest.approx(target_var, rel=0.03)
    mean_est = np.mean(estimates, axis=0)
    worst = 0.0
    for lo, hi in octaves():
        sel = (w >= lo) & (w < hi)
        assert sel.sum() >= 8
        ref = float(np.mean(track.psd(name, kind, w[sel])))
        for s in estimates + [mean_est]:
            db = 10 * math.log10(np.mean(s[sel]) / ref)
            worst = max(worst, abs(db))
            assert abs(db) <= 1.0, (name, kind, lo, hi, db)
    assert len(octaves()) >= 5 and worst < 1.0


def test_direct_sum_variance_over_seeds():
    # Uniform bins (n_harmonics) are not orthogonal on the record, so one realisation's variance
    # scatters by about 3 % (1σ) here; the mean of 12 seeds must be within 3 % of the band integral.
    target = quad_variance("fra5", "vertical")
    v = [np.var(track.realise("fra5", "vertical", 2000.0, s, BAND, DX, n_harmonics=700)[0])
         for s in range(12)]
    assert np.mean(v) == pytest.approx(target, rel=0.03)


def test_realise_equals_direct_cosine_sum_on_grid():
    x0 = -7.0
    for n_h in (None, 300):
        r, dr = track.realise("fra4", "vertical", 400.0, 5, (1.524, 200.0), DX, x0, n_harmonics=n_h)
        w, a, phi = track.harmonics("fra4", "vertical", 400.0, 5, (1.524, 200.0), DX, x0,
                                    n_harmonics=n_h)
        x = x0 + DX * np.arange(r.size)
        arg = np.outer(x, w) + phi
        np.testing.assert_allclose(r, np.cos(arg) @ a, atol=1e-12 * r.std())
        np.testing.assert_allclose(dr, -(np.sin(arg) @ (a * w)), atol=1e-11 * dr.std())
        # Harmonics sit in the band, give or take half an FFT bin (2π/400 m wide) at the edges.
        assert w.min() >= 2 * math.pi / 200.0 - math.pi / 400 and w.max() <= W_HI + math.pi / 400


# ------------------------------------------------------------------------------------- determinism

def test_same_seed_bit_identical_different_seed_and_rails_differ():
    fields = ("z_left", "z_right", "y_left", "y_right", "dz_left", "dz_right", "dy_left", "dy_right")
    a = track.make_profile("fra5", 600.0, 42)
    b = track.make_profile("fra5", 600.0, 42)
    c = track.make_profile("fra5", 600.0, 43)
    for f in fields:
        assert np.array_equal(getattr(a, f), getattr(b, f)), f
        assert not np.allclose(getattr(a, f), getattr(c, f)), f
    assert not np.allclose(a.z_left, a.z_right)
    assert not np.allclose(a.y_left, a.y_right)
    # Vertical and alignment come from different streams: not just a scaled copy.
    assert abs(np.corrcoef(a.z_left, a.y_left)[0, 1]) < 0.99
    # The documented stream contract: SeedSequence(seed).spawn(4) → z_left, z_right, y_left, y_right.
    kids = np.random.SeedSequence(42).spawn(4)
    z, dz = track.realise("fra5", "vertical", 600.0, np.random.default_rng(kids[1]), BAND, 0.05, -20.0)
    assert np.array_equal(a.z_right, z) and np.array_equal(a.dz_right, dz)
    assert a.x[0] == -20.0 and a.length >= 600.0 and a.length < 600.0 + 0.05 + 1e-9
    no_y = track.make_profile("fra5", 600.0, 42, alignment=False)
    assert not np.any(no_y.y_left) and not np.any(no_y.dy_right)
    assert np.array_equal(no_y.z_left, a.z_left)


# ------------------------------------------------------------------------------------ Hermite

def _profile_from_harmonics(length=320.0, seed=3, x0=-20.0):
    z, dz = track.realise("fra3", "vertical", length, seed, BAND, DX, x0)
    zero = np.zeros_like(z)
    prof = track.RailProfile(x0=x0, dx=DX, z_left=z, z_right=-z, y_left=zero, y_right=zero,
                             dz_left=dz, dz_right=-dz, dy_left=zero, dy_right=zero)
    return prof, track.harmonics("fra3", "vertical", length, seed, BAND, DX, x0)


def test_hermite_reproduces_grid_and_analytic_sum_off_grid():
    prof, (w, a, phi) = _profile_from_harmonics()
    v, s = prof.evaluate("left", "z", prof.x)
    assert np.array_equal(v, prof.z_left) and np.array_equal(s, prof.dz_left)
    rng = np.random.default_rng(0)
    x = rng.uniform(prof.x[0], prof.x[-1], 4000)
    v, s = prof.evaluate("left", "z", x)
    arg = np.outer(x, w) + phi
    exact_v, exact_s = np.cos(arg) @ a, -(np.sin(arg) @ (a * w))
    assert np.max(np.abs(v - exact_v)) < 1e-4 * prof.z_left.std()
    assert np.max(np.abs(s - exact_s)) < 1e-3 * prof.dz_left.std()
    vr, _ = prof.evaluate("right", "z", x)
    np.testing.assert_allclose(vr, -v, atol=1e-18)
    assert prof.evaluate("left", "z", 1.234)[0].shape == ()


def test_hermite_is_exact_for_a_cubic():
    # A cubic Hermite interpolant with exact values and slopes reproduces any cubic exactly.
    x0, dx = -1.0, 0.25
    x = x0 + dx * np.arange(13)
    p = 0.3 * x**3 - x**2 + 0.5 * x - 2.0
    dp = 0.9 * x**2 - 2.0 * x + 0.5
    prof = track.RailProfile(x0, dx, p, p, p, p, dp, dp, dp, dp)
    xq = np.linspace(x[0], x[-1], 777)
    v, s = prof.evaluate("right", "y", xq)
    np.testing.assert_allclose(v, 0.3 * xq**3 - xq**2 + 0.5 * xq - 2.0, atol=1e-12)
    np.testing.assert_allclose(s, 0.9 * xq**2 - 2.0 * xq + 0.5, atol=1e-12)
    with pytest.raises(InputError, match="profile.evaluate x"):
        prof.evaluate("left", "z", [0.0, x[-1] + 0.01])
    with pytest.raises(InputError, match="profile.rail"):
        prof.evaluate("middle", "z", 0.0)


# ------------------------------------------------------------------------------------ sleepers

def test_sleeper_sag_peak_frequency_and_values():
    a, s = 2e-3, 0.5
    prof = track.make_profile("none", 100.0, 0, x0=0.0, sleeper_spacing_m=s, sleeper_amplitude_m=a)
    z = prof.z_left - prof.z_left.mean()
    spec = np.abs(np.fft.rfft(z[:-1]))  # 100 m = 200 spans exactly
    omega = 2 * math.pi * np.fft.rfftfreq(z.size - 1, d=prof.dx)
    assert omega[np.argmax(spec)] == pytest.approx(2 * math.pi / s, rel=1e-9)
    w, pw = track.welch_psd(prof.z_right, prof.dx)
    assert abs(w[np.argmax(pw)] - 2 * math.pi / s) <= w[1]
    k = np.arange(1, 150)
    np.testing.assert_allclose(prof.evaluate("left", "z", k * s)[0], 0.0, atol=1e-15)
    np.testing.assert_allclose(prof.evaluate("right", "z", (k + 0.5) * s)[0], -a, rtol=1e-12)
    # Slope: compare with a central difference of the interpolated profile.
    xq = np.linspace(1.0, 90.0, 301)
    h = 1e-5
    fd = (prof.evaluate("left", "z", xq + h)[0] - prof.evaluate("left", "z", xq - h)[0]) / (2 * h)
    _, slope = prof.evaluate("left", "z", xq)
    np.testing.assert_allclose(slope, fd, atol=1e-3 * a * 2 * math.pi / s)
    assert abs(slope).max() > 0.9 * a * math.pi / s
    assert not np.any(prof.y_left) and not np.any(prof.dy_left)


def test_none_is_all_zero():
    prof = track.make_profile("none", 50.0, 1)
    for f in ("z_left", "z_right", "y_left", "y_right", "dz_left", "dz_right", "dy_left", "dy_right"):
        assert not np.any(getattr(prof, f))


def test_points_recipe_passes_through_class5_samples():
    length, seed, n_pts = 800.0, 9, 20
    prof = track.make_profile("points", length, seed, points_n=n_pts)
    kids = np.random.SeedSequence(seed).spawn(4)
    r, _ = track.realise("fra5", "vertical", length, np.random.default_rng(kids[0]), BAND, 0.05, -20.0)
    idx = np.unique(np.rint(np.linspace(0, r.size - 1, n_pts)).astype(int))
    assert idx.size == n_pts
    xk = prof.x[idx]
    v, _ = prof.evaluate("left", "z", xk)
    np.testing.assert_allclose(v, r[idx], rtol=0, atol=1e-15)
    # Between the knots it is the cubic spline through them (scipy, not-a-knot), slope included.
    ref = CubicSpline(xk, r[idx])
    xq = np.linspace(xk[0], xk[-1], 5003)
    v, s = prof.evaluate("left", "z", xq)
    np.testing.assert_allclose(v, ref(xq), atol=1e-12 * r.std())
    np.testing.assert_allclose(s, ref(xq, 1), atol=1e-10 * np.abs(ref(xq, 1)).max())
    # Deliberately coarse: the short waves of the parent realisation are gone.
    assert np.std(np.diff(prof.z_left, 2)) < 0.1 * np.std(np.diff(r, 2))


# ------------------------------------------------------------------------------------------- CSV

def test_csv_round_trip_and_plot(tmp_path):
    prof = track.make_profile("german-low", 400.0, 5, sleeper_amplitude_m=1e-3)
    out = track.write_track_outputs(prof, tmp_path / "out", "german-low")
    with open(out["profile_csv"]) as fh:
        assert fh.readline().strip() == "x_m,z_left_m,z_right_m,y_left_m,y_right_m"
    with open(out["psd_png"], "rb") as fh:
        assert fh.read(8) == b"\x89PNG\r\n\x1a\n"
    back = track.read_profile_csv(out["profile_csv"], dx=prof.dx)
    assert back.x0 == prof.x0 and back.z_left.size == prof.z_left.size
    for f in ("z_left", "z_right", "y_left", "y_right"):
        np.testing.assert_allclose(getattr(back, f), getattr(prof, f), rtol=0, atol=1e-9)
    # Slopes come back as the spline's derivative: close to the analytic ones away from the two
    # ends, where the not-a-knot end condition (values only) cannot know the true end slope.
    inner = slice(20, -20)
    np.testing.assert_allclose(back.dz_left[inner], prof.dz_left[inner],
                               atol=2e-2 * np.abs(prof.dz_left).max())


def test_csv_mm_header_is_converted(tmp_path):
    x_mm = np.linspace(0.0, 50_000.0, 401)            # 0 … 50 m every 125 mm
    z_mm = 2.0 * np.sin(x_mm / 4000.0)                # 2 mm amplitude, 25 m wavelength
    path = tmp_path / "survey.csv"
    with open(path, "w") as fh:
        fh.write("# survey\nx_mm,z_left_mm,z_right_mm\n")
        for a, b in zip(x_mm, z_mm):
            fh.write(f"{a:.6f},{b:.12f},{-b:.12f}\n")
    prof = track.read_profile_csv(path, unit="m", dx=0.1)  # suffixes override unit="m"
    x = prof.x
    assert x[0] == 0.0 and prof.length == pytest.approx(50.0)
    np.testing.assert_allclose(prof.z_left, 2e-3 * np.sin(x / 4.0), atol=1e-9)
    np.testing.assert_allclose(prof.dz_left, 0.5e-3 * np.cos(x / 4.0), atol=1e-7)
    np.testing.assert_allclose(prof.z_right, -prof.z_left, atol=1e-15)
    assert not np.any(prof.y_left)
    # No suffix: the unit argument applies.
    plain = tmp_path / "plain.csv"
    plain.write_text("x,z_left,z_right\n" + "".join(f"{a},{b},{b}\n" for a, b in zip(x_mm, z_mm)))
    p2 = track.read_profile_csv(plain, unit="mm", dx=0.1)
    np.testing.assert_allclose(p2.z_left, prof.z_left, atol=1e-15)
    via = track.make_profile("file", 0.0, 0, file=str(plain), file_unit="mm", dx=0.1)
    np.testing.assert_allclose(via.z_left, prof.z_left, atol=1e-15)


# ------------------------------------------------------------------------------------ bad input

def test_bad_spectrum_and_grid_inputs():
    with pytest.raises(InputError, match="track.spectrum") as e:
        track.make_profile("fra9", 100.0, 1)
    assert "'fra9'" in str(e.value) and "fra5" in str(e.value)
    with pytest.raises(InputError, match="track.spectrum"):
        track.psd("class5", "vertical", np.array([1.0]))
    with pytest.raises(InputError, match="track.kind"):
        track.psd("fra5", "gauge", np.array([1.0]))
    with pytest.raises(InputError, match="track.band_m") as e:
        track.make_profile("fra5", 500.0, 1, band_m=(0.1, 300.0), dx=0.05)
    assert "resolve" in str(e.value)
    with pytest.raises(InputError, match="track.band_m"):
        track.realise("fra5", "vertical", 100.0, 1, band_m=(1.524, 304.8))
    with pytest.raises(InputError, match="track.band_m"):
        track.realise("fra5", "vertical", 500.0, 1, band_m=(10.0, 5.0))
    with pytest.raises(InputError, match="track.length_m"):
        track.make_profile("fra5", -1.0, 1)
    with pytest.raises(InputError, match="track.dx_m"):
        track.make_profile("fra5", 500.0, 1, dx=0.0)
    with pytest.raises(InputError, match="track.seed"):
        track.make_profile("fra5", 500.0, -3)
    with pytest.raises(InputError, match="track.points_n"):
        track.make_profile("points", 500.0, 1, points_n=2)
    with pytest.raises(InputError, match="track.sleeper_amplitude_m"):
        track.make_profile("none", 50.0, 1, sleeper_amplitude_m=-1e-3)
    with pytest.raises(InputError, match="track.file"):
        track.make_profile("file", 50.0, 1)


def _write(path, text):
    path.write_text(text)
    return path


def test_bad_csv_inputs(tmp_path):
    good = "".join(f"{i},{0.001 * i},{0.0}\n" for i in range(6))
    nan = _write(tmp_path / "nan.csv", "x,z_left,z_right\n0,0,0\n1,0,0\n2,nan,0\n3,0,0\n4,0,0\n")
    with pytest.raises(InputError) as e:
        track.read_profile_csv(nan)
    msg = str(e.value)
    assert "nan.csv" in msg and "row 4" in msg and "z_left" in msg and "finite" in msg
    back = _write(tmp_path / "back.csv", "x,z_left,z_right\n0,0,0\n1,0,0\n1,0,0\n3,0,0\n4,0,0\n")
    with pytest.raises(InputError) as e:
        track.read_profile_csv(back)
    msg = str(e.value)
    assert "back.csv" in msg and "row 4" in msg and "column x" in msg and "increasing" in msg
    missing = _write(tmp_path / "missing.csv", "x,z_left\n" + good.replace(",0.0\n", "\n"))
    with pytest.raises(InputError, match="z_right"):
        track.read_profile_csv(missing)
    short = _write(tmp_path / "short.csv", "x,z_left,z_right\n0,0,0\n1,0,0\n2,0,0\n")
    with pytest.raises(InputError, match="at least 4"):
        track.read_profile_csv(short)
    text = _write(tmp_path / "text.csv", "x_m,z_left_m,z_right_m\n" + good + "6,abc,0\n")
    with pytest.raises(InputError, match="row 8 column z_left"):
        track.read_profile_csv(text)


def test_track_command_writes_profile_and_psd(tmp_path):
    """`rocketsled track` with and without a scenario: profile.csv with the documented header, psd.png."""
    from pathlib import Path

    from rocketsled_mb import cli
    out = tmp_path / "spec"
    assert cli.main(["track", "--spectrum", "fra5", "--length", "500", "--seed", "3", "--out", str(out)]) == 0
    header = (out / "profile.csv").read_text().splitlines()[0]
    assert header == "x_m,z_left_m,z_right_m,y_left_m,y_right_m"
    assert (out / "psd.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    ref = Path(__file__).resolve().parents[1] / "models" / "paper_sled.toml"
    out2 = tmp_path / "scen"
    assert cli.main(["track", str(ref), "--set", "track.seed=3", "--out", str(out2)]) == 0
    back = track.read_profile_csv(out2 / "profile.csv")
    assert back.z_left.size > 1000 and np.any(back.z_left != 0)
    assert cli.main(["track", "--spectrum", "fra9", "--out", str(tmp_path / "bad")]) == 2
