"""Run outputs end to end: API example, timeseries.csv, determinism, comparison with a test record,
CLI, and partial outputs of stopped runs.

Expectations are recomputed independently from the written files (peaks from the CSV, closed-form
metric values of scaled or phase-shifted records), not read back from the code under test.
"""
import ast
import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import rocketsled_mb as rs
from rocketsled_mb import compare, report, signals
from rocketsled_mb.errors import InputError

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = "models/paper_sled.toml"
SHORT = ["run.duration='0.2 s'"]          # what tools/example_api.py runs
AXES = ("vertical", "lateral", "longitudinal")
SLIPPERS = [f"{s}/slider_{c}" for s in ("driver", "product") for c in ("lf", "lb", "rf", "rb")]
REQUIRED = ("scenario", "duration_s", "dt_s", "wall_s", "realtime_factor", "filter",
            "reference_accelerometer", "peaks_g", "accelerometers", "final_speed_mps", "distance_m",
            "max_slipper_force_N", "versions")
TIMING_KEYS = ("wall_s", "realtime_factor", "files", "source")
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _cli():
    exe = Path(sys.executable).with_name("rocketsled")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "rocketsled_mb.cli"]


def _load(extra=()):
    return rs.load(ROOT / SCENARIO, SHORT + list(extra))


def _csv_header(path: Path) -> list[str]:
    with Path(path).open() as f:
        return f.readline().strip().split(",")


# --------------------------------------------------------------------------------------------------
# fixtures: one subprocess run of the README example, one in-process run of the same scenario
# --------------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def api_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("api_run") / "out"
    p = subprocess.run([sys.executable, str(ROOT / "tools" / "example_api.py"), str(out)], cwd=ROOT,
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    return out, p.stdout


@pytest.fixture(scope="module")
def inproc(tmp_path_factory):
    out = tmp_path_factory.mktemp("inproc")
    result, summary = rs.run_and_write(_load(), out, record=False, plots=False)
    return result, summary, out


# --------------------------------------------------------------------------------------------------
# (a) the README's headless API script
# --------------------------------------------------------------------------------------------------

def test_example_api_outputs(api_run):
    out, stdout = api_run
    summary = json.loads((out / "summary.json").read_text())
    for k in REQUIRED:
        assert k in summary, k
    assert set(summary["peaks_g"]) == set(AXES)
    assert summary["scenario"] == "paper_sled"
    assert summary["partial"] is False and summary["error"] is None
    assert summary["duration_s"] == pytest.approx(0.2, abs=1e-9)
    assert summary["dt_s"] == pytest.approx(rs.load(ROOT / SCENARIO).run.dt)
    assert summary["filter"] == "CFC60"
    assert summary["reference_accelerometer"] == "ref"
    assert set(summary["accelerometers"]) == {"ref", "product_mid", "payload"}
    assert summary["realtime_factor"] == pytest.approx(summary["duration_s"] / summary["wall_s"])
    assert {"mujoco", "numpy", "python", "rocketsled_mb"} <= set(summary["versions"])
    # the script prints the peaks it got back: the same numbers as in summary.json
    assert ast.literal_eval(stdout.strip().splitlines()[-1]) == summary["peaks_g"]

    # every file listed exists; the plots are real PNGs
    files = summary["files"]
    assert {"timeseries", "summary", "plot_accel", "plot_motion", "plot_slipper_forces", "plot_srs_psd"} <= set(files)
    for key, path in files.items():
        p = Path(path)
        assert p.is_file(), key
        if p.suffix == ".png":
            data = p.read_bytes()
            assert data[:8] == PNG_MAGIC and len(data) > 20_000, key
    assert not list(out.glob("*.tmp*")), "temporary files left behind"

    # the summary numbers recomputed from timeseries.csv
    ts = report.read_timeseries(out / "timeseries.csv")
    fs = summary["output_rate_hz"]
    t = ts["time"]
    assert (t.size - 1) / (t[-1] - t[0]) == pytest.approx(fs, rel=1e-9)
    for ax in AXES:
        x = ts[f"accel.ref.{ax}"]
        assert summary["peaks_g"][ax] == pytest.approx(np.max(np.abs(signals.cfc_filter(x, fs, 60))), rel=1e-6, abs=1e-9)
        assert summary["peaks_g_raw"][ax] == pytest.approx(np.max(np.abs(x)), rel=1e-8)
    assert summary["final_speed_mps"] == pytest.approx(ts["driver.speed"][-1], rel=1e-8)
    assert summary["distance_m"] == pytest.approx(ts["driver.x"][-1] - ts["driver.x"][0], rel=1e-7)
    fmax = max(np.max(ts[f"{n}.normal_top"] + ts[f"{n}.normal_hook"] + ts[f"{n}.normal_side"]) for n in SLIPPERS)
    assert summary["max_slipper_force_N"] == pytest.approx(fmax, rel=1e-7)
    # a rocket sled 0.2 s after ignition: moving forwards, pushed at several g
    assert summary["final_speed_mps"] > 5.0 and summary["peaks_g"]["longitudinal"] > 3.0


# --------------------------------------------------------------------------------------------------
# (b) timeseries.csv round trip, units in the header
# --------------------------------------------------------------------------------------------------

def test_timeseries_roundtrip_and_units(inproc):
    result, _, out = inproc
    path = out / "timeseries.csv"
    header = _csv_header(path)
    names = list(result.channels)
    assert header == [f"{n} [{result.channels[n].unit}]" for n in names]
    units = dict(h[:-1].rsplit(" [", 1) for h in header)
    assert units["time"] == "s" and units["driver.speed"] == "m/s" and units["driver.x"] == "m"
    assert units["accel.ref.vertical"] == "g" and units["driver/slider_lf.normal_top"] == "N"
    assert units["driver/slider_lf.penetration"] == "m"
    back = report.read_timeseries(path)
    assert list(back) == names
    for n in names:
        ref = result.channels[n].data
        assert back[n].shape == ref.shape, n
        # %.9g: 9 significant digits, relative error ≤ 5e-9
        np.testing.assert_allclose(back[n], ref, rtol=1e-8, atol=0, err_msg=n)


# --------------------------------------------------------------------------------------------------
# (c) determinism
# --------------------------------------------------------------------------------------------------

def _strip(summary: dict) -> dict:
    out = {k: v for k, v in summary.items() if k not in TIMING_KEYS and k not in ("files", "recording")}
    if "flex" in out:   # its file paths differ with the output folder; its numbers must not
        out["flex"] = {k: v for k, v in out["flex"].items() if k in ("instants_s", "indices", "strain_energy_j", "scale")}
    return out


def _assert_same_run(r1, s1, r2, s2):
    assert _strip(s1) == _strip(s2)
    assert list(r1.channels) == list(r2.channels)
    for n in r1.channels:
        np.testing.assert_array_equal(r1.channels[n].data, r2.channels[n].data, err_msg=n)


def test_determinism_rigid_sled(tmp_path):
    """Rigid sleds: two runs in this process and one in a fresh interpreter give the same bits."""
    rigid = ["flex.enabled=false"]
    r1, s1 = rs.run_and_write(_load(rigid), tmp_path / "a", record=False, plots=False)
    r2, s2 = rs.run_and_write(_load(rigid), tmp_path / "b", record=False, plots=False)
    _assert_same_run(r1, s1, r2, s2)
    code = ("import sys, rocketsled_mb as rs; s = rs.load(sys.argv[1], sys.argv[3:]); "
            "rs.run_and_write(s, sys.argv[2], record=False, plots=False)")
    p = subprocess.run([sys.executable, "-c", code, str(ROOT / SCENARIO), str(tmp_path / "c")] + SHORT + rigid,
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    csv = (tmp_path / "a" / "timeseries.csv").read_bytes()
    assert csv == (tmp_path / "b" / "timeseries.csv").read_bytes() == (tmp_path / "c" / "timeseries.csv").read_bytes()
    assert _strip(json.loads((tmp_path / "c" / "summary.json").read_text())) == _strip(s1)


def test_determinism_reference_flexible(inproc, api_run, tmp_path):
    result1, summary1, out1 = inproc
    result2, summary2 = rs.run_and_write(_load(), tmp_path, record=False, plots=False)
    _assert_same_run(result1, summary1, result2, summary2)
    # a fresh interpreter (the API example) gives the same bits
    out_api, _ = api_run
    assert (out_api / "timeseries.csv").read_bytes() == (out1 / "timeseries.csv").read_bytes()
    assert _strip(json.loads((out_api / "summary.json").read_text())) == _strip(summary1)


# --------------------------------------------------------------------------------------------------
# (d) comparison with a measured record
# --------------------------------------------------------------------------------------------------

def _write_measured(path, t, cols: dict, header_time="time_s", fmt="%.9g"):
    np.savetxt(path, np.column_stack([t] + list(cols.values())), delimiter=",",
               header=",".join([header_time] + list(cols)), comments="", fmt=fmt)
    return path


def test_compare_with_itself(api_run, tmp_path):
    out, _ = api_run
    ts = report.read_timeseries(out / "timeseries.csv")
    meas = _write_measured(tmp_path / "self.csv", ts["time"],
                           {f"{ax}_g": ts[f"accel.ref.{ax}"] for ax in AXES})
    doc = compare.compare_run(out, meas, out_dir=tmp_path / "cmp")
    assert doc["mapping"] == {ax: f"accel.ref.{ax}" for ax in AXES}
    assert doc["filter"] == "CFC60" and doc["time_base"]["samples"] == ts["time"].size
    for ax in AXES:
        e = doc["channels"][ax]
        assert abs(e["sprague_geers"]["M"]) < 1e-9 and e["sprague_geers"]["P"] < 1e-6
        assert e["sprague_geers"]["C"] < 1e-6 and abs(e["russell"]["RM"]) < 1e-9
        assert abs(e["peak_error"]) < 1e-9 and e["rms_error"] < 1e-9
        # the compared peak is the CFC60 peak of summary.json
        summary = json.loads((out / "summary.json").read_text())
        assert abs(e["peak_g"]["run"]) == pytest.approx(summary["peaks_g"][ax], rel=1e-6)
        png = Path(e["plot"])
        assert png.is_file() and png.read_bytes()[:8] == PNG_MAGIC
    on_disk = json.loads((tmp_path / "cmp" / "comparison.json").read_text())
    assert on_disk["channels"]["vertical"]["sprague_geers"] == doc["channels"]["vertical"]["sprague_geers"]


def test_compare_scaled_record(api_run, tmp_path):
    """m = 1.2·c: M = 1/1.2 − 1 = −1/6, P = 0; Russell r = (1 − 1.44)/1.2; peak error −1/6."""
    out, _ = api_run
    ts = report.read_timeseries(out / "timeseries.csv")
    meas = _write_measured(tmp_path / "scaled.csv", ts["time"],
                           {"accel.ref.vertical [g]": 1.2 * ts["accel.ref.vertical"],
                            "accel.ref.longitudinal [g]": 1.2 * ts["accel.ref.longitudinal"]},
                           header_time="time [s]")
    doc = compare.compare_run(out, meas, out_dir=tmp_path)
    r = (1.0 - 1.44) / 1.2
    rm = -math.log10(1.0 + abs(r))
    for ch in ("accel.ref.vertical", "accel.ref.longitudinal"):
        e = doc["channels"][ch]
        assert e["run_channel"] == ch
        assert e["sprague_geers"]["M"] == pytest.approx(-1.0 / 6.0, abs=1e-7)
        assert e["sprague_geers"]["P"] < 1e-4
        assert e["sprague_geers"]["C"] == pytest.approx(1.0 / 6.0, abs=1e-4)
        assert e["russell"]["RM"] == pytest.approx(rm, abs=1e-7)
        assert e["russell"]["RC"] == pytest.approx(math.sqrt(math.pi / 4) * abs(rm), abs=1e-4)
        assert e["peak_error"] == pytest.approx(-1.0 / 6.0, abs=1e-7)
        assert e["rms_error"] == pytest.approx(1.0 / 6.0, abs=1e-7)


def test_compare_units_rates_and_overlap(api_run, tmp_path):
    """m/s² and ms columns, half the run's rate, a shorter window: compared on the overlap at fs/2."""
    out, _ = api_run
    ts = report.read_timeseries(out / "timeseries.csv")
    t, x = ts["time"], ts["accel.ref.longitudinal"]
    fs = rs.load(ROOT / SCENARIO).run.output_rate
    sel = slice(round(0.05 * fs), round(0.18 * fs) + 1, 2)     # 0.05 … 0.18 s at fs/2
    meas = _write_measured(tmp_path / "m.csv", 1e3 * t[sel], {"long_mps2": signals.G0 * x[sel]},
                           header_time="time_ms")
    doc = compare.compare_run(out, meas, out_dir=tmp_path)
    tb = doc["time_base"]
    assert tb["start_s"] == pytest.approx(0.05, abs=1e-9) and tb["end_s"] == pytest.approx(0.18, abs=1e-9)
    assert doc["rates_hz"]["common"] == pytest.approx(fs / 2, rel=1e-9)
    assert tb["samples"] == round(0.13 * fs / 2) + 1
    e = doc["channels"]["long"]
    assert e["run_channel"] == "accel.ref.longitudinal" and e["measured_unit"] == "mps2"
    # the same physical record (converted from m/s², decimated): nearly perfect agreement
    assert abs(e["sprague_geers"]["M"]) < 2e-3 and e["sprague_geers"]["P"] < 2e-3
    assert abs(e["peak_error"]) < 2e-3


def _synthetic_run(path: Path, t, cols: dict):
    path.mkdir(parents=True, exist_ok=True)
    np.savetxt(path / "timeseries.csv", np.column_stack([t] + list(cols.values())), delimiter=",",
               header=",".join(["time [s]"] + [f"{n} [g]" for n in cols]), comments="", fmt="%.12g")
    (path / "summary.json").write_text(json.dumps({"scenario": "synthetic", "reference_accelerometer": "ref",
                                                   "accelerometers": {"ref": {}, "payload": {}}}))
    return path


def test_compare_phase_metric_and_named_accelerometer(tmp_path):
    """sin vs sin shifted by a quarter period over whole periods: P = 1/2·(π/2)/π = 0.25, M = 0."""
    fs, f = 5000.0, 20.0
    t = np.arange(5000) / fs          # 20 whole periods: Σsin² = Σcos², Σsin·cos = 0 exactly
    run = _synthetic_run(tmp_path / "run", t, {"accel.ref.vertical": np.sin(2 * np.pi * f * t),
                                               "accel.payload.vertical": 3.0 * np.sin(2 * np.pi * f * t)})
    meas = _write_measured(tmp_path / "m.csv", t, {"vertical_g": np.cos(2 * np.pi * f * t),
                                                   "payload_vert_g": 2.0 * np.sin(2 * np.pi * f * t)})
    doc = compare.compare_run(run, meas, out_dir=tmp_path / "cmp")
    assert doc["mapping"] == {"vertical": "accel.ref.vertical", "payload_vert": "accel.payload.vertical"}
    e = doc["channels"]["vertical"]
    assert e["sprague_geers"]["P"] == pytest.approx(0.5, abs=2e-3)   # cos ⟂ sin: arccos(0)/π
    assert e["sprague_geers"]["M"] == pytest.approx(0.0, abs=2e-3)
    e = doc["channels"]["payload_vert"]
    assert e["sprague_geers"]["M"] == pytest.approx(0.5, abs=1e-6) and e["sprague_geers"]["P"] < 1e-4
    # explicit mapping overrides the axis names; --cfc none leaves the records unfiltered
    doc = compare.compare_run(run, meas, channels={"vertical_g": "accel.payload.vertical"}, cfc=None,
                              out_dir=tmp_path / "cmp2")
    assert doc["mapping"] == {"vertical": "accel.payload.vertical"}
    assert doc["unmapped_columns"] == ["payload_vert"] and doc["filter"] == "unfiltered"
    assert doc["channels"]["vertical"]["sprague_geers"]["M"] == pytest.approx(2.0, abs=1e-6)
    assert doc["channels"]["vertical"]["sprague_geers"]["P"] == pytest.approx(0.5, abs=1e-3)


def test_compare_cli_functions(api_run, tmp_path, capsys):
    import argparse
    out, _ = api_run
    ts = report.read_timeseries(out / "timeseries.csv")
    meas = _write_measured(tmp_path / "m.csv", ts["time"], {"a_g": ts["accel.ref.vertical"]})
    p = argparse.ArgumentParser(prog="rocketsled")
    compare.add_compare_parser(p.add_subparsers(dest="command"))
    args = p.parse_args(["compare", str(out), str(meas), "--channel", "a_g=accel.ref.vertical",
                         "--cfc", "180", "--out", str(tmp_path / "o")])
    assert args.func(args) == 0
    text = capsys.readouterr().out
    assert "accel.ref.vertical" in text and "CFC180" in text
    doc = json.loads((tmp_path / "o" / "comparison.json").read_text())
    assert doc["cfc"] == 180 and abs(doc["channels"]["a"]["sprague_geers"]["M"]) < 1e-9
    for bad in (["--channel", "a_g"], ["--channel", "a_g=accel.ref.vertikal"], ["--channel", "nope=accel.ref.vertical"],
                ["--cfc", "fast"], ["--channel", "a_g=driver.speed"]):
        args = p.parse_args(["compare", str(out), str(meas), "--out", str(tmp_path / "o2")] + bad)
        with pytest.raises(InputError):
            args.func(args)


# --------------------------------------------------------------------------------------------------
# (e) bad measured records
# --------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("text, words", [
    ("time [s],vertical [furlong/fortnight^2]\n0,1\n0.001,2\n", ["vertical", "furlong"]),
    ("time [s],vertical\n0,1\n0.001,2\n", ["vertical", "unit"]),
    ("time [h],vertical [g]\n0,1\n0.001,2\n", ["time", "'h'"]),
    ("seconds,vertical [g]\n0,1\n0.001,2\n", ["seconds"]),
    ("vertical [g],lateral [g]\n0,1\n0.001,2\n", ["time column"]),
    ("time [s],vertical [g]\n0,1\n0.001,nan\n0.002,1\n", ["vertical", "line 3", "nan"]),
    ("time [s],vertical [g]\n0,1\n0.001,2\n0.001,3\n", ["time", "line 4", "increasing"]),
    ("time [s],vertical [g]\n0,1\n0.002,2\n0.001,3\n", ["time", "line 4", "increasing"]),
    ("time [s],vertical [g]\n0,1\n0.001,abc\n", ["vertical", "abc"]),
    ("time [s],vertical [g]\n0,1\n0.001\n", ["line 3", "fields"]),
    ("time [s],vertical [g]\n0,1\n", ["data rows"]),
    ("", ["header"]),
])
def test_bad_measured_csv(tmp_path, text, words):
    path = tmp_path / "bad_record.csv"
    path.write_text(text)
    with pytest.raises(InputError) as ei:
        compare.read_measured(path)
    msg = str(ei.value)
    assert "bad_record.csv" in msg and "\n" not in msg
    for w in words:
        assert w.lower() in msg.lower(), (w, msg)


def test_measured_units_converted(tmp_path):
    path = tmp_path / "ok.csv"
    path.write_text("# logged by the test rig\ntime [ms],vertical [m/s^2],lat_mps2,accel.ref.longitudinal (g)\n"
                    "0,9.80665,0,1\n0.5,19.6133,-4.903325,2\n1.0,0,0,3\n")
    m = compare.read_measured(path)
    np.testing.assert_allclose(m["time"], [0, 5e-4, 1e-3])
    np.testing.assert_allclose(m["columns"]["vertical"], [1, 2, 0])
    np.testing.assert_allclose(m["columns"]["lat"], [0, -0.5, 0])
    np.testing.assert_allclose(m["columns"]["accel.ref.longitudinal"], [1, 2, 3])
    assert m["rate_hz"] == pytest.approx(2000.0) and m["uniform"]


def test_compare_bad_inputs(api_run, tmp_path):
    out, _ = api_run
    with pytest.raises(InputError, match="rocketsled run"):
        compare.compare_run(tmp_path, tmp_path / "x.csv")
    (tmp_path / "r").mkdir()
    shutil.copy(out / "timeseries.csv", tmp_path / "r")
    with pytest.raises(InputError, match="summary.json"):
        compare.compare_run(tmp_path / "r", tmp_path / "x.csv")
    meas = _write_measured(tmp_path / "late.csv", 5.0 + np.arange(50) * 1e-4, {"vertical_g": np.ones(50)})
    with pytest.raises(InputError, match="overlap"):
        compare.compare_run(out, meas, out_dir=tmp_path)
    meas = _write_measured(tmp_path / "nomap.csv", np.arange(10) * 1e-3, {"accel_g": np.ones(10)})
    with pytest.raises(InputError, match="axis"):
        compare.compare_run(out, meas, out_dir=tmp_path)
    meas = _write_measured(tmp_path / "slow.csv", np.arange(200) * 1e-2, {"vertical_g": np.ones(200)})
    with pytest.raises(InputError, match="cfc"):                   # 100 Hz < 10 × CFC60
        compare.compare_run(out, meas, out_dir=tmp_path)


# --------------------------------------------------------------------------------------------------
# (f) the command line
# --------------------------------------------------------------------------------------------------

def test_cli_run_prints_summary_table(tmp_path):
    out = tmp_path / "cli_run"
    p = subprocess.run(_cli() + ["run", SCENARIO, "--duration", "0.1", "--out", str(out), "--no-record", "--quiet"],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["duration_s"] == pytest.approx(0.1, abs=1e-9)
    assert "paper_sled" in p.stdout and "peaks at 'ref' (CFC60)" in p.stdout
    assert f"vertical {summary['peaks_g']['vertical']:.1f} g" in p.stdout
    assert f"{summary['final_speed_mps']:.1f} m/s" in p.stdout
    assert str(out) in p.stdout
    assert "Traceback" not in p.stderr


def test_cli_bad_override_one_line(tmp_path):
    p = subprocess.run(_cli() + ["run", SCENARIO, "--duration", "0.1", "--out", str(tmp_path / "x"), "--no-record",
                                 "--quiet", "--set", "slipper.mass='5 m'"],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert p.returncode != 0
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, p.stderr
    assert "slipper.mass" in lines[0] and "5 m" in lines[0]
    assert "Traceback" not in p.stderr
    assert not (tmp_path / "x" / "summary.json").exists()


# --------------------------------------------------------------------------------------------------
# (g) runs that stop early still write readable outputs
# --------------------------------------------------------------------------------------------------

def _check_partial(out: Path, result):
    summary = json.loads((out / "summary.json").read_text())
    assert summary["partial"] is True
    assert summary["error"] and "t = " in summary["error"]
    ts = report.read_timeseries(out / "timeseries.csv")
    assert ts["time"].size == result.time.size >= 1
    assert summary["duration_s"] == pytest.approx(float(ts["time"][-1]), abs=1e-8)
    for k in REQUIRED:
        assert k in summary, k
    return summary, ts


def test_partial_run_left_the_profile_table(tmp_path):
    """A track too short for the run: stopped mid-run at the table's end, 0.2 s of data kept."""
    s = _load(["run.duration='0.3 s'", "track.length='28 m'", "track.band=['1.524 m', '20 m']"])
    result, summary = rs.run_and_write(s, tmp_path, record=False)
    summary, ts = _check_partial(tmp_path, result)
    assert "profile" in summary["error"] and "x = " in summary["error"]
    t_stop = float(summary["error"].split("t = ")[1].split(" s")[0])
    assert 0.05 < t_stop < 0.3 and ts["time"][-1] == pytest.approx(t_stop, abs=1e-6)
    # the front slipper of the product sled reached the table's end (−20 m + 28 m)
    assert ts["product.x"][-1] + 5.4 + 0.15 == pytest.approx(8.0, abs=0.2)
    for key in ("plot_accel", "plot_motion", "plot_slipper_forces", "plot_srs_psd"):
        assert Path(summary["files"][key]).read_bytes()[:8] == PNG_MAGIC


def test_partial_run_sled_leaving_the_rail(tmp_path):
    """A class-1 track switched on at full amplitude under the resting sled (no fade-in): the sled is
    thrown off its rest height within ~20 ms; the run stops, naming the time and the quantity."""
    s = _load(["track.spectrum='fra1'", "track.fade_in='0 m'", "track.seed=3"])
    result, _ = rs.run_and_write(s, tmp_path, record=False)
    summary, ts = _check_partial(tmp_path, result)
    assert "left the rail" in summary["error"] and "t = 0.0" in summary["error"]


def _interrupt_after(monkeypatch, n_calls):
    import mujoco
    real = mujoco.mj_step
    calls = [0]

    def step(m, d, nstep=1):
        calls[0] += 1
        if calls[0] > n_calls:
            raise KeyboardInterrupt
        return real(m, d, nstep=nstep)

    monkeypatch.setattr(mujoco, "mj_step", step)


def test_interrupted_run_writes_partial_outputs(tmp_path, monkeypatch):
    _interrupt_after(monkeypatch, 400)       # Ctrl-C after 400 output samples
    result, _ = rs.run_and_write(_load(), tmp_path, record=False)
    monkeypatch.undo()
    summary, ts = _check_partial(tmp_path, result)
    assert "interrupted" in summary["error"]
    assert ts["time"].size == 401 and ts["time"][-1] == pytest.approx(400 / rs.load(ROOT / SCENARIO).run.output_rate)


def test_interrupted_run_names_the_time_reached(tmp_path, monkeypatch):
    _interrupt_after(monkeypatch, 400)
    result = rs.run(_load())
    monkeypatch.undo()
    t_stop = float(result.error.split("t = ")[1].split(" s")[0])
    assert t_stop == pytest.approx(result.time[-1], abs=1e-4)


def test_numerically_unstable_run_is_partial(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)              # MuJoCo writes MUJOCO_LOG.TXT into the working folder
    result = rs.run(_load(["run.dt='1e-4 s'", "run.output_rate='10 kHz'"]))
    assert result.partial and "t = " in (result.error or "")
