"""Tests for rocketsled_mb.loads: thrust spline, piecewise export, burnt mass, pressure, drag."""

from pathlib import Path

import numpy as np
import pytest
from scipy.interpolate import PPoly

from rocketsled_mb.errors import InputError
from rocketsled_mb.loads import (
    DragLaw,
    Motor,
    bernoulli_pressure,
    equivalent_thrust,
    eval_pieces,
    read_motor_csv,
    thrust_pieces,
)

REF_CSV = Path(__file__).resolve().parents[1] / "models" / "motors" / "reference_motor.csv"


def _csv_columns(path):
    """The reference file's columns read with plain numpy, independent of read_motor_csv."""
    data = np.loadtxt(path, delimiter=",", skiprows=1)
    return data[:, 0], data[:, 1]


@pytest.fixture(scope="module")
def ref_motor():
    return read_motor_csv(REF_CSV, ignition_s=0.3)


def test_csv_reader_matches_raw_columns(ref_motor):
    t, f = _csv_columns(REF_CSV)
    assert ref_motor.time_s == tuple(t)
    assert ref_motor.thrust_n == tuple(f)
    assert ref_motor.name == "reference_motor"
    assert ref_motor.ignition_s == 0.3


def test_csv_units_in_header(tmp_path):
    p = tmp_path / "m.csv"
    p.write_text("time_ms,thrust_kN\n0,0\n500,10\n\n1000,4\n")
    m = read_motor_csv(p, name="x")
    assert m.time_s == (0.0, 0.5, 1.0)
    assert m.thrust_n == (0.0, 10000.0, 4000.0)
    assert m.name == "x"


def test_spline_passes_through_every_point(ref_motor):
    t, f = _csv_columns(REF_CSV)
    got = ref_motor.thrust(t + ref_motor.ignition_s)
    np.testing.assert_allclose(got, f, rtol=1e-9, atol=1e-9 * f.max())


def test_impulse_close_to_trapezoid(ref_motor):
    t, f = _csv_columns(REF_CSV)
    trap = float(np.sum(0.5 * (f[1:] + f[:-1]) * np.diff(t)))
    assert abs(ref_motor.impulse() - trap) <= 0.01 * trap


def test_impulse_exact_for_linear_data():
    # Akima reproduces straight lines, so ∫ of F = 1000·t over [0, 3] s is 4500 N·s exactly.
    m = Motor((0.0, 1.0, 2.0, 3.0), (0.0, 1000.0, 2000.0, 3000.0), ignition_s=5.0)
    assert m.impulse() == pytest.approx(4500.0, rel=1e-12)
    assert float(m.thrust(6.5)) == pytest.approx(1500.0, rel=1e-12)


def test_zero_outside_burn_and_continuous_at_ignition(ref_motor):
    ign, T = ref_motor.ignition_s, ref_motor.burn_time
    outside = np.array([-1.0, 0.0, ign - 1e-12, ign + T + 1e-12, ign + T + 1.0, 1e6])
    got = ref_motor.thrust(outside)
    assert np.all(got == 0.0)  # also fails on NaN
    assert float(ref_motor.thrust(ign)) == 0.0
    # The table starts at 0 N: the spline leaves ignition no faster than the steepest data slope
    # times a safety factor, so 1 µs after ignition the thrust is tiny.
    t, f = _csv_columns(REF_CSV)
    steepest = np.max(np.abs(np.diff(f) / np.diff(t)))
    eps = 1e-6
    assert 0.0 <= float(ref_motor.thrust(ign + eps)) <= 3 * steepest * eps
    assert np.isnan(ref_motor.thrust(np.nan))


def test_scalar_in_scalar_out(ref_motor):
    assert np.ndim(ref_motor.thrust(1.0)) == 0
    assert ref_motor.thrust(np.zeros((3, 2))).shape == (3, 2)


def test_reference_curve_is_plausible(ref_motor):
    t, f = _csv_columns(REF_CSV)
    assert 15 <= len(t) <= 25
    assert t[-1] <= 1.95 and f[-1] == 0.0
    assert t[np.argmax(f)] <= 0.1  # quick rise
    # ≈ 15-16 g on the ~3700 kg train at ignition (the curve was scaled by 0.96 so the reference run's
    # CFC60 longitudinal peak, thrust plus friction spikes, is 16 g: models/motors/README.md)
    assert 5.4e5 <= f.max() <= 6.1e5
    dense = ref_motor.spline(np.linspace(0.0, t[-1], 20001))
    assert dense.min() >= -1e-6  # Akima does not dip below 0 on this table
    assert dense.max() <= 1.001 * f.max()  # and hardly overshoots the peak


def test_burn_rate_and_propellant_left():
    m = Motor((0.0, 1.0, 2.0), (0.0, 10.0, 0.0), ignition_s=1.0, propellant_kg=400.0)
    assert m.burn_rate() == pytest.approx(200.0)
    np.testing.assert_allclose(m.propellant_left([0.0, 1.0, 1.5, 2.0, 3.0, 9.0]),
                               [400.0, 400.0, 300.0, 200.0, 0.0, 0.0])
    assert Motor((0.0, 1.0), (1.0, 1.0)).burn_rate() == 0.0


def _second_motor():
    # Progressive then regressive, starting and ending above 0 to exercise the jumps.
    return Motor((0.0, 0.1, 0.35, 0.7, 1.1), (2.0e4, 9.0e4, 1.2e5, 6.0e4, 1.0e4), ignition_s=1.45)


def test_thrust_pieces_equals_sum_of_motors(ref_motor):
    late = Motor((0.0, 0.2, 0.5), (0.0, 3.0e4, 0.0), ignition_s=3.2)  # leaves a gap after the others
    motors = [ref_motor, _second_motor(), late]
    breaks, coef = thrust_pieces(motors)
    assert coef.shape == (len(breaks) - 1, 4)
    assert np.all(np.diff(breaks) > 0)
    assert breaks[0] == 0.0 and breaks[-1] == pytest.approx(3.7)
    # zero piece before the first ignition (0 → 0.3 s) and in the gap (2.55 → 3.2 s)
    assert np.all(coef[0] == 0.0) and breaks[1] == pytest.approx(0.3)
    gap = np.searchsorted(breaks, 2.55 + 1e-9) - 1
    assert breaks[gap] == pytest.approx(2.55) and breaks[gap + 1] == pytest.approx(3.2)
    assert np.all(coef[gap] == 0.0)

    rng = np.random.default_rng(12345)
    t = rng.uniform(-0.5, 4.2, 10_000)
    expected = sum(m.thrust(t) for m in motors)
    scale = 1e-9 * np.max(np.abs(expected))
    got = eval_pieces(breaks, coef, t)
    np.testing.assert_allclose(got, expected, rtol=1e-9, atol=scale)
    # Independent evaluation of the exported coefficients with scipy's generic PPoly.
    inside = (t >= breaks[0]) & (t <= breaks[-1])
    pp = PPoly(coef.T, breaks)
    np.testing.assert_allclose(pp(t[inside]), expected[inside], rtol=1e-9, atol=scale)
    assert np.all(expected[~inside] == 0.0) and np.all(got[~inside] == 0.0)
    # the sum really overlaps: at 1.6 s both the reference motor and the second one burn
    assert eval_pieces(breaks, coef, 1.6) > ref_motor.thrust(1.6) + 1e5


def test_thrust_pieces_single_motor_keeps_its_breaks():
    m = Motor((0.0, 0.5, 1.0, 2.0), (0.0, 4.0, 3.0, 0.0))
    breaks, coef = thrust_pieces([m])
    np.testing.assert_array_equal(breaks, [0.0, 0.5, 1.0, 2.0])
    # the constant term of each piece is the data value at its left break
    np.testing.assert_allclose(coef[:, 3], [0.0, 4.0, 3.0], atol=1e-12)


def test_eval_pieces_closed_form():
    # f = t² on [0, 1), 1 + 2τ on [1, 2]: 0 outside
    breaks = np.array([0.0, 1.0, 2.0])
    coef = np.array([[0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 2.0, 1.0]])
    got = eval_pieces(breaks, coef, [-0.1, 0.0, 0.5, 1.0, 1.5, 2.0, 2.1])
    np.testing.assert_allclose(got, [0.0, 0.0, 0.25, 1.0, 2.0, 3.0, 0.0])


def test_equivalent_thrust_hand_calculation():
    # M = 3000 kg, Mr = 400 kg, k = 200 kg/s, F = 5e5 N:  F_eq = 3000·5e5 / (3400 − 200·t)
    t = np.array([-1.0, 0.0, 0.5, 1.0, 2.0, 3.0])
    hand = np.array([
        1.5e9 / 3400.0,  # before ignition: nothing burnt, 441176.4705882353
        441176.4705882353,  # t = 0
        454545.45454545453,  # 1.5e9 / 3300
        468750.0,  # 1.5e9 / 3200
        500000.0,  # burnout: mass 3000 = M
        500000.0,  # after burnout the burnt mass stays at Mr
    ])
    got = equivalent_thrust(5e5, t, 3000.0, 400.0, 200.0)
    np.testing.assert_allclose(got, hand, rtol=1e-14)


def test_bernoulli_forms():
    assert float(bernoulli_pressure(300.0, chinese_code=True)) == pytest.approx(56250.0, rel=1e-12)
    assert float(bernoulli_pressure(300.0)) == pytest.approx(55125.0, rel=1e-12)
    assert float(bernoulli_pressure(300.0, rho=1.0)) == pytest.approx(45000.0, rel=1e-12)
    np.testing.assert_allclose(bernoulli_pressure([0.0, 40.0], chinese_code=True), [0.0, 1000.0])
    with pytest.raises(InputError) as e:
        bernoulli_pressure(1.0, rho=1.2, chinese_code=True)
    assert e.value.field == "rho"


def test_drag_table_interpolation():
    d = DragLaw(speed_mps=(50.0, 100.0, 200.0), force_n=(1000.0, 3000.0, 10000.0))
    v = [0.0, 25.0, 50.0, 75.0, 150.0, 200.0, 400.0]
    # (0,0) prepended, linear inside, F_last·(v/200)² above: 400 m/s → 4·10000
    np.testing.assert_allclose(d.force(v), [0.0, 500.0, 1000.0, 2000.0, 6500.0, 10000.0, 40000.0])
    assert d.quadratic_coefficient is None
    grid, f = d.as_table(150.0, n=4)
    assert set([50.0, 100.0]) <= set(grid.tolist()) and grid[0] == 0.0 and grid[-1] == 150.0
    np.testing.assert_allclose(np.interp([30.0, 75.0, 120.0], grid, f), [600.0, 2000.0, 4400.0])


def test_drag_cd_area_form():
    d = DragLaw(cd=0.5, area_m2=2.0, rho_kg_m3=1.2)  # k = ½·1.2·0.5·2 = 0.6 N·s²/m²
    assert d.quadratic_coefficient == pytest.approx(0.6)
    np.testing.assert_allclose(d.force([0.0, 10.0, 100.0, 300.0]), [0.0, 60.0, 6000.0, 54000.0])
    # drag = q·cd·A with q from bernoulli_pressure
    assert float(d.force(250.0)) == pytest.approx(float(bernoulli_pressure(250.0, rho=1.2)) * 1.0)
    n, vmax = 256, 300.0
    grid, f = d.as_table(vmax, n=n)
    v = np.linspace(0.0, vmax, 10007)
    err = np.interp(v, grid, f) - 0.6 * v * v
    bound = 0.6 * vmax**2 / (4 * (n - 1) ** 2)  # F''·h²/8 with F'' = 2k, h = vmax/(n−1)
    assert np.all(err >= -1e-9) and err.max() <= bound * (1 + 1e-9)
    assert err.max() > 0.5 * bound  # the stated bound is also tight


def test_drag_negative_speed_is_an_error():
    with pytest.raises(InputError):
        DragLaw(cd=1.0, area_m2=1.0).force([10.0, -1.0])


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(time_s=(0.0, 0.2, 0.1), thrust_n=(0.0, 1.0, 0.0)), "loads.motors[0].time_s"),
        (dict(time_s=(0.1, 0.2), thrust_n=(0.0, 1.0)), "loads.motors[0].time_s"),
        (dict(time_s=(0.0,), thrust_n=(1.0,)), "loads.motors[0].time_s"),
        (dict(time_s=(0.0, 1.0), thrust_n=(0.0, 1.0, 2.0)), "loads.motors[0].thrust_n"),
        (dict(time_s=(0.0, 1.0), thrust_n=(0.0, -5.0)), "loads.motors[0].thrust_n"),
        (dict(time_s=(0.0, 1.0), thrust_n=(0.0, np.nan)), "loads.motors[0].thrust_n"),
        (dict(time_s=(0.0, np.nan), thrust_n=(0.0, 1.0)), "loads.motors[0].time_s"),
        (dict(time_s=(0.0, 1.0), thrust_n=(0.0, 1.0), ignition_s=-0.1), "loads.motors[0].ignition_s"),
        (dict(time_s=(0.0, 1.0), thrust_n=(0.0, 1.0), propellant_kg=-1.0), "loads.motors[0].propellant_kg"),
    ],
)
def test_bad_motor_input(kwargs, field):
    with pytest.raises(InputError) as e:
        Motor(**kwargs, where="loads.motors[0]")
    assert e.value.field == field
    assert field in str(e.value)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(cd=0.5, area_m2=1.0, speed_mps=(0.0, 1.0), force_n=(0.0, 1.0)), "loads.drag"),
        (dict(), "loads.drag"),
        (dict(cd=0.5), "loads.drag.area_m2"),
        (dict(cd=-0.5, area_m2=1.0), "loads.drag.cd"),
        (dict(cd=0.5, area_m2=1.0, rho_kg_m3=0.0), "loads.drag.rho_kg_m3"),
        (dict(speed_mps=(0.0, 1.0)), "loads.drag.force_n"),
        (dict(speed_mps=(0.0, 2.0, 1.0), force_n=(0.0, 1.0, 2.0)), "loads.drag.speed_mps"),
        (dict(speed_mps=(-1.0, 2.0), force_n=(0.0, 1.0)), "loads.drag.speed_mps"),
        (dict(speed_mps=(0.0, 2.0), force_n=(0.0, -1.0)), "loads.drag.force_n"),
    ],
)
def test_bad_drag_input(kwargs, field):
    with pytest.raises(InputError) as e:
        DragLaw(**kwargs, where="loads.drag")
    assert e.value.field == field


def test_bad_csv(tmp_path):
    p = tmp_path / "bad.csv"
    p.write_text("time_min,thrust_n\n0,0\n1,1\n")
    with pytest.raises(InputError) as e:
        read_motor_csv(p, where="loads.motors[1]")
    assert e.value.field == "loads.motors[1].header"
    p.write_text("time_s,thrust_n\n0,0\n0.5,x\n")
    with pytest.raises(InputError) as e:
        read_motor_csv(p)
    assert "row 3" in e.value.field
    p.write_text("time_s,thrust_n\n0,0\n0.5,-3\n")
    with pytest.raises(InputError) as e:
        read_motor_csv(p, where="loads.motors[1]")
    assert e.value.field == "loads.motors[1].thrust_n"


def test_bad_pieces_and_equivalent_input():
    with pytest.raises(InputError):
        thrust_pieces([])
    with pytest.raises(InputError):
        eval_pieces([0.0, 1.0], np.zeros((2, 4)), 0.5)
    with pytest.raises(InputError) as e:
        equivalent_thrust(1.0, 0.0, 0.0, 1.0, 1.0)
    assert e.value.field == "sled_mass_kg"


def test_burn_models_equivalent_and_varying_mass_accelerate_alike():
    """The 000 paper's constant-mass equivalent thrust F·M/(M+Mr−kt) and the true burning mass give the
    same thrust-and-friction acceleration, F/(M+Mr−kt) − μd·g (friction scales with the weight in both);
    they differ only where a force is not rescaled (drag, negligible here). Ignoring the propellant
    ("none": constant mass M, unscaled thrust) overstates the acceleration by the propellant fraction."""
    from rocketsled_mb import model as mdl, scenario
    from rocketsled_mb.simulate import Simulation
    base = ["run.duration='0.4 s'", "track.spectrum='none'", "run.output_rate='2 kHz'"]
    acc = {}
    for bm in ("equivalent", "varying", "none"):
        s = scenario.load(Path(__file__).resolve().parents[1] / "models" / "paper_sled.toml",
                          base + [f"thrust.burn_model='{bm}'"])
        r = Simulation(s).run()
        sel = (r.time > 0.15) & (r.time < 0.35)
        acc[bm] = float(np.mean(np.gradient(r["driver.speed"], r.time)[sel]))
        if bm == "varying":
            M = mdl.system_mass(s, with_propellant=False)
            mo = mdl.motors(s)
            t = r.time[sel]
            F = sum(m.thrust(t) for m in mo)
            Mt = M + sum(m.propellant_left(t) for m in mo)
            expected = float(np.mean(F / Mt)) - s.contact.mu_dynamic * s.environment.gravity
    print(acc, expected)
    assert acc["varying"] == pytest.approx(acc["equivalent"], rel=5e-3)
    assert acc["varying"] == pytest.approx(expected, rel=2e-2)
    assert acc["none"] > 1.08 * acc["equivalent"]
