"""The reference run end to end: the paper's ~35 g vertical and ~16 g longitudinal, from the physics.

All numbers come out of `models/paper_sled.toml` as it is (its assumed values are explained in the
file and the README); nothing here sets or clips them. A single realisation of a random track
scatters by tens of percent, so the vertical peak is judged as a median over 16 track seeds.
"""
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest

from conftest import REFERENCE
from rocketsled_mb import report, scenario, signals
from rocketsled_mb.simulate import Simulation

pytestmark = pytest.mark.reference
SEEDS = tuple(range(1, 17))


def _run(overrides):
    s = scenario.load(REFERENCE, list(overrides))
    r = Simulation(s).run()
    fs = s.run.output_rate
    t = r.time
    v = signals.cfc_filter(r["accel.ref.vertical"], fs, 60)
    # "first" window: the 0.4 s after the whole train is past the smooth start pad and the fade-in
    # (the irregularity is at full amplitude from there), at ~80 m/s; "last": the final 0.4 s at ~230 m/s
    x_full = s.product.slipper_x[1] + s.track.fade_in + s.product.x_front
    t1 = t[np.argmax(r["driver.x"] > x_full)]
    first, last = (t >= t1) & (t < t1 + 0.4), t >= t[-1] - 0.4
    out = report.summarize(r)
    out["rms_vertical_first_g"] = float(np.sqrt(np.mean(v[first] ** 2)))
    out["rms_vertical_last_g"] = float(np.sqrt(np.mean(v[last] ** 2)))
    out["rms_cfc60_g"] = {ax: float(np.sqrt(np.mean(signals.cfc_filter(r[f"accel.ref.{ax}"], fs, 60)[t >= 0.05] ** 2)))
                          for ax in ("vertical", "lateral", "longitudinal")}
    return out


def _many(override_sets):
    with ProcessPoolExecutor(max_workers=2) as ex:
        return list(ex.map(_run, override_sets))


@pytest.fixture(scope="module")
def seeds():
    runs = _many([[f"track.seed={k}"] for k in SEEDS])
    return dict(zip(SEEDS, runs))


@pytest.fixture(scope="module")
def reference_seed():
    return scenario.load(REFERENCE).track.seed


def test_longitudinal_peak_is_16g(seeds, reference_seed):
    ref = seeds[reference_seed]
    assert ref["error"] is None
    assert ref["filter"] == "CFC60"
    assert ref["peaks_g"]["longitudinal"] == pytest.approx(16.0, rel=0.10)


def test_vertical_peak_median_over_16_seeds_is_35g(seeds, reference_seed):
    peaks = np.array([seeds[k]["peaks_g"]["vertical"] for k in SEEDS])
    print("vertical CFC60 peaks over seeds:", np.round(peaks, 1), "median", np.median(peaks))
    assert np.median(peaks) == pytest.approx(35.0, rel=0.15)
    lo, hi = np.percentile(peaks, [10, 90])
    assert lo <= seeds[reference_seed]["peaks_g"]["vertical"] <= hi


def test_speed_distance_and_contacts_are_physical(seeds):
    for k, sm in seeds.items():
        assert sm["error"] is None, (k, sm["error"])
        # from rest under ~16 g for 1.9 s less friction and drag (the README says why not 300 m/s / 500 m)
        assert 180 < sm["final_speed_mps"] < 300
        assert 200 < sm["distance_m"] < 400
        # sub-mm penetrations and MN-class slipper forces; a wedged rigid sled gives mm and GN (REFERENCE §2)
        assert sm["max_penetration_m"] < 1e-3, (k, sm["max_penetration_m"])
        assert sm["max_slipper_force_N"] < 2e7, (k, sm["max_slipper_force_N"])
        # raw and CFC600 are reported beside the CFC60 peaks and are higher
        assert sm["peaks_g_raw"]["vertical"] >= sm["peaks_g_cfc600"]["vertical"] >= sm["peaks_g"]["vertical"]


def test_vibration_grows_with_speed(seeds):
    """On the fully rough track, filtered vertical RMS at ~230 m/s exceeds that at ~80 m/s (the 000 paper)."""
    for k, sm in seeds.items():
        print(k, "vertical CFC60 RMS early", round(sm["rms_vertical_first_g"], 2), "late", round(sm["rms_vertical_last_g"], 2))
        assert sm["rms_vertical_last_g"] > sm["rms_vertical_first_g"], k


def test_smooth_rail_glides_without_vertical_vibration():
    sm = _run(["track.spectrum='none'"])
    assert sm["error"] is None
    assert sm["peaks_g"]["vertical"] < 3.0


def test_time_step_convergence_on_statistics():
    """Halving dt moves the median of 8 seeds' peaks < 5 % and each axis' filtered RMS < 3 %."""
    base = _many([[f"track.seed={k}"] for k in SEEDS[:8]])
    dt = scenario.load(REFERENCE).run.dt
    half = _many([[f"track.seed={k}", f"run.dt='{dt / 2!r} s'"] for k in SEEDS[:8]])
    for ax in ("vertical", "longitudinal"):
        a = np.median([r["peaks_g"][ax] for r in base])
        b = np.median([r["peaks_g"][ax] for r in half])
        print(ax, "median peak dt", a, "dt/2", b)
        assert b == pytest.approx(a, rel=0.05)
    for ax in ("vertical", "lateral", "longitudinal"):
        a = np.median([r["rms_cfc60_g"][ax] for r in base])
        b = np.median([r["rms_cfc60_g"][ax] for r in half])
        print(ax, "median rms dt", a, "dt/2", b)
        assert b == pytest.approx(a, rel=0.03)


def test_both_contact_unit_readings_run():
    """The paper's contact numbers read in metres: a soft 8 mm suspension that cannot give 35 g."""
    sm = _run(["contact.preset='adams-m'"])
    assert sm["error"] is None
    assert sm["max_penetration_m"] > 5e-3          # mm-deep static penetration: the metre reading
    assert sm["peaks_g"]["vertical"] < 20.0
