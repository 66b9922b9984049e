"""Sweeps: engines give the lone runs' results bit for bit, resume computes only what is missing,
failures are recorded, statistics are numpy's, motors are compared. Short runs (0.1 s)."""
import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from rocketsled_mb import report, scenario as sc, sweep as swm
from rocketsled_mb.errors import InputError
from rocketsled_mb.simulate import Simulation

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = ROOT / "models" / "paper_sled.toml"
SHORT = "run.duration='0.1 s'"
CLEARANCES = ["2 mm", "5 mm"]
SEEDS = [0, 1, 2, 3]


def write_sweep(path: Path, parameters: str = "", seeds="[0, 1, 2, 3]", overrides=(SHORT,)) -> Path:
    ov = ", ".join(json.dumps(o) for o in overrides)
    path.write_text(f'scenario = "{REFERENCE}"\nname = "t"\nseeds = {seeds}\noverrides = [{ov}]\n'
                    f"[parameters]\n{parameters}\n")
    return path


CLEARANCE_PARAM = '"slipper.vertical_clearance" = ["2 mm", "5 mm"]'


@pytest.fixture(scope="module")
def lone():
    """Each case of the 4 seeds x 2 clearances sweep run alone, the ordinary way (load --set, run, summarize)."""
    out = {}
    for cl in CLEARANCES:
        for seed in SEEDS:
            s = sc.load(REFERENCE, [SHORT, f"slipper.vertical_clearance='{cl}'", f"track.seed={seed}"])
            out[(cl, seed)] = report.summarize(Simulation(s).run())
    return out


@pytest.fixture(scope="module")
def thread_sweep(tmp_path_factory):
    d = tmp_path_factory.mktemp("thread_sweep")
    sw = swm.load_sweep(write_sweep(d / "sweep.toml", CLEARANCE_PARAM))
    res = swm.run_sweep(sw, d / "out", workers=2, engine="thread")
    return sw, res


def _check_identical(res, lone):
    assert res.complete and not res.failed and len(res.records) == 8
    for rec in res.records.values():
        ref = lone[(rec["params"]["slipper.vertical_clearance"], rec["seed"])]
        got = json.loads((res.out_dir / "cases" / f"{rec['case']}.json").read_text())["summary"]
        assert got["accelerometers"] == ref["accelerometers"]          # every peak, every filter: bit for bit
        assert got["peaks_g"] == ref["peaks_g"]
        for k in ("max_slipper_force_N", "final_speed_mps", "distance_m", "max_penetration_m"):
            assert got[k] == ref[k], k
    # the seeds are different realisations (the peaks differ between seeds)
    assert len({r["summary"]["peaks_g"]["longitudinal"] for r in res.records.values()}) == 8


def test_thread_engine_matches_lone_runs(thread_sweep, lone):
    _check_identical(thread_sweep[1], lone)
    assert thread_sweep[1].engine == "thread"


def test_process_engine_matches_lone_runs(tmp_path, lone):
    sw = swm.load_sweep(write_sweep(tmp_path / "sweep.toml", CLEARANCE_PARAM))
    res = swm.run_sweep(sw, tmp_path / "out", workers=2, engine="process")
    assert res.engine == "process"
    _check_identical(res, lone)
    assert os.getpid() not in {r["pid"] for r in res.records.values()}   # ran in worker processes


def test_dask_local_cluster_matches_lone_runs(tmp_path, lone):
    pytest.importorskip("distributed", reason='dask is optional: pip install "dask[distributed]" to test --dask')
    sw = swm.load_sweep(write_sweep(tmp_path / "sweep.toml", CLEARANCE_PARAM))
    res = swm.run_sweep(sw, tmp_path / "out", workers=2, dask="local")
    assert res.engine == "dask"
    _check_identical(res, lone)
    assert {r["pid"] for r in res.records.values()} != {os.getpid()}  # ran in the cluster's workers


def test_dask_missing_says_how_to_install(monkeypatch, tmp_path):
    for m in ("dask", "dask.distributed", "distributed"):
        monkeypatch.setitem(sys.modules, m, None)
    sw = swm.load_sweep(REFERENCE, seeds=1, overrides=[SHORT])
    with pytest.raises(InputError, match=r'pip install "rocketsled-mb\[dask\]"'):
        swm.run_sweep(sw, tmp_path / "out", dask="local")


def test_failures_recorded_and_resume_runs_only_missing(tmp_path, monkeypatch):
    # case order (seeds innermost): 3 mm x (420 m, 25.5 m: the run stops at once) x seeds 0, 1, then -1 mm
    # (InputError at the scenario check) x the same
    params = ('"slipper.vertical_clearance" = ["3 mm", "-1 mm"]\n'
              '"track.length" = ["420 m", "25.5 m"]\n')
    sw = swm.load_sweep(write_sweep(tmp_path / "sweep.toml", params, seeds="[0, 1]",
                                    overrides=(SHORT, "track.band=['1.524 m', '20 m']")))
    assert len(sw.cases()) == 8
    calls = []
    real = swm.run_case

    def counting(task):
        calls.append(task["case"])
        return real(task)
    monkeypatch.setattr(swm, "run_case", counting)
    out = tmp_path / "out"
    first = swm.run_sweep(sw, out, workers=1, engine="thread", max_cases=5)   # "interrupted" after 5 cases
    assert len(first.computed) == 5 and len(first.missing) == 3 and not first.complete
    assert first.summary["n_missing"] == 3 and not first.summary["complete"]
    recs = {r["index"]: r for r in first.records.values()}
    assert recs[0]["status"] == recs[1]["status"] == "ok"
    assert recs[2]["status"] == "failed" and "left the rail-profile table" in recs[2]["error"]
    assert recs[2]["summary"] is not None                                  # a stopped run keeps its partial summary
    assert recs[4]["error_type"] == "InputError" and "slipper.vertical_clearance" in recs[4]["error"]
    stamps = {p.name: (p.stat().st_mtime_ns, p.read_bytes()) for p in (out / "cases").glob("*.json")}
    assert len(stamps) == 5

    with pytest.raises(InputError, match="--resume"):      # results there and no --resume: refused
        swm.run_sweep(sw, out, workers=1, engine="thread")
    calls.clear()
    second = swm.run_sweep(sw, out, workers=2, engine="thread", resume=True)
    assert sorted(calls) == sorted(second.computed) and len(calls) == 3   # only the missing cases ran
    assert set(second.skipped) == {p[:-5] for p in stamps}
    assert second.complete and len(second.records) == 8
    for name, (mtime, data) in stamps.items():                             # finished cases untouched
        p = out / "cases" / name
        assert p.stat().st_mtime_ns == mtime and p.read_bytes() == data
    assert second.summary["n_failed"] == 6 and second.summary["n_ok"] == 2
    assert sorted(f["case"] for f in second.summary["failed"]) == sorted(second.failed)
    calls.clear()
    third = swm.run_sweep(sw, out, workers=1, engine="thread", resume=True)
    assert calls == [] and third.computed == []
    rows = list(csv.DictReader((out / "sweep.csv").open()))
    assert len(rows) == 8 and sum(r["status"] == "failed" for r in rows) == 6


def test_process_engine_records_a_crashed_case(tmp_path, monkeypatch):
    real = swm.run_case

    def crash_seed_1(task):   # inherited by the forked case processes
        if task["seed"] == 1:
            import faulthandler
            faulthandler.disable()          # no "Fatal Python error" dump from the deliberate crash
            os.kill(os.getpid(), signal.SIGSEGV)
        return real(task)
    monkeypatch.setattr(swm, "run_case", crash_seed_1)
    sw = swm.load_sweep(REFERENCE, seeds=[0, 1, 2], overrides=[SHORT])
    res = swm.run_sweep(sw, tmp_path / "out", workers=2, engine="process", plots=False)
    by_seed = {r["seed"]: r for r in res.records.values()}
    assert by_seed[1]["status"] == "failed" and "SIGSEGV" in by_seed[1]["error"]
    assert by_seed[0]["status"] == by_seed[2]["status"] == "ok"


def _wait_files(d: Path, n: int, proc, timeout=60.0):
    t0 = time.time()
    while time.time() - t0 < timeout and proc.poll() is None:
        if d.is_dir() and len(list(d.glob("case-*.json"))) >= n:
            return
        time.sleep(0.02)


@pytest.mark.parametrize("how", ["SIGKILL-thread", "SIGINT-thread", "SIGINT-process"])
def test_killed_sweep_resumes_where_it_stopped(tmp_path, how):
    sig, engine = how.split("-")
    f = write_sweep(tmp_path / "sweep.toml", seeds=10)
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "rocketsled_mb.sweep", str(f), "--out", str(out), "--threads",
           "1" if sig == "SIGKILL" else "2", "--engine", engine, "--no-plots", "--quiet"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _wait_files(out / "cases", 2, proc)
    os.kill(proc.pid, getattr(signal, sig))
    _, err = proc.communicate(timeout=60)
    if sig == "SIGINT":
        assert proc.returncode == 130 and "--resume" in err, err
    else:
        assert proc.returncode == -signal.SIGKILL
    done = {p.name: p.read_bytes() for p in (out / "cases").glob("case-*.json")}
    assert 2 <= len(done) < 10
    for data in done.values():
        assert json.loads(data)["status"] == "ok"                  # whole records only (atomic writes)
    sw = swm.load_sweep(f)
    res = swm.run_sweep(sw, out, workers=2, engine="thread", resume=True, plots=False)
    assert len(res.computed) == 10 - len(done) and res.complete and not res.failed
    assert not list((out / "cases").glob(".*.tmp"))
    for name, data in done.items():
        assert (out / "cases" / name).read_bytes() == data


def test_summary_percentiles_are_numpys_and_plots_exist(thread_sweep, monkeypatch):
    sw, res = thread_sweep
    out = res.out_dir
    summ = json.loads((out / "sweep_summary.json").read_text())
    rows = list(csv.DictReader((out / "sweep.csv").open()))
    assert len(rows) == 8
    key = "slipper.vertical_clearance"
    assert rows[0][f"{key} [m]"] == repr(0.002)
    metrics = summ["metrics"]
    for m in ("peak_ref_vertical_g", "peak_ref_longitudinal_g", "peak_payload_vertical_g", "max_slipper_force_N",
              "final_speed_mps", "distance_m", "wall_s"):
        assert m in metrics
    for m in metrics:
        col = np.array([float(r[m]) for r in rows])
        assert summ["overall"][m]["p95"] == np.percentile(col, 95)
        assert summ["overall"][m]["p50"] == np.percentile(col, 50)
        assert summ["overall"][m]["max"] == col.max()
        assert summ["overall"][m]["mean"] == pytest.approx(col.mean(), rel=1e-14)
        for lab in CLEARANCES:
            sel = np.array([float(r[m]) for r in rows if r[key] == lab])
            assert sel.size == 4
            st = summ["by_parameter"][key][lab][m]
            assert st["p95"] == np.percentile(sel, 95) and st["max"] == sel.max() and st["n"] == 4
    # the table's peaks are the case files' peaks
    for r in rows:
        rec = json.loads((out / "cases" / f"{r['case']}.json").read_text())
        assert float(r["peak_ref_vertical_g"]) == rec["summary"]["peaks_g"]["vertical"]
    for name in ("peaks_hist.png", "peaks_cdf.png", f"peak_vs_{key}.png"):
        p = out / "plots" / name
        assert p.is_file() and p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    pq = pytest.importorskip("pyarrow.parquet")
    table = pq.read_table(out / "sweep.parquet").to_pylist()
    assert [t["peak_ref_vertical_g"] for t in table] == [float(r["peak_ref_vertical_g"]) for r in rows]
    assert summ["parquet"] == "written"
    # without a parquet writer: CSV only, and the summary says so
    for m in ("pyarrow", "pyarrow.parquet", "fastparquet"):
        monkeypatch.setitem(sys.modules, m, None)
    (out / "sweep.parquet").unlink()
    s2 = swm.collect(sw, out, plots=False)
    assert "not written" in s2["parquet"] and "pyarrow" in s2["parquet"]
    assert not (out / "sweep.parquet").exists() and (out / "sweep.csv").is_file()


def test_motor_sweep_compares_motors(tmp_path):
    mdir = tmp_path / "motors"
    mdir.mkdir()
    lines = (ROOT / "models" / "motors" / "reference_motor.csv").read_text().splitlines()
    (mdir / "full.csv").write_text("\n".join(lines) + "\n")
    weak = [lines[0]] + [f"{t},{float(v) * 0.7:g}" for t, v in (ln.split(",") for ln in lines[1:])]
    (mdir / "weak.csv").write_text("\n".join(weak) + "\n")
    f = write_sweep(tmp_path / "sweep.toml", '"thrust.motors" = ["motors/full.csv", "motors/weak.csv"]', seeds="[0, 1]")
    sw = swm.load_sweep(f)
    assert sw.scenario(sw.cases()[2]).thrust.motors[0].file == str(mdir / "weak.csv")
    res = swm.run_sweep(sw, tmp_path / "out", workers=2, engine="thread")
    assert res.complete and not res.failed
    rows = list(csv.DictReader((tmp_path / "out" / "motors.csv").open()))
    assert [r["motor"] for r in rows] == ["motors/full.csv", "motors/weak.csv"]
    full, weak_r = rows
    assert int(full["n_ok"]) == int(weak_r["n_ok"]) == 2
    assert float(weak_r["peak_ref_longitudinal_g_mean"]) < 0.8 * float(full["peak_ref_longitudinal_g_mean"])
    assert float(weak_r["final_speed_mps_mean"]) < float(full["final_speed_mps_mean"])
    for k in ("peak_ref_vertical_g_mean", "max_slipper_force_N_max"):
        assert np.isfinite(float(full[k]))
    lone = report.summarize(Simulation(sw.scenario(sw.cases()[3])).run())      # weak motor, seed 1
    assert float(weak_r["peak_ref_longitudinal_g_max"]) >= lone["peaks_g"]["longitudinal"]
    assert (tmp_path / "out" / "plots" / "motors.png").is_file()
    assert res.summary["motors"][1]["file"] == str(mdir / "weak.csv")


def test_sweep_files(tmp_path):
    f = write_sweep(tmp_path / "s.toml", '"slipper.vertical_clearance" = {start = "2 mm", stop = "0.5 cm", num = 4}\n'
                                         '"flex.n_modes" = {start = 4, stop = 8, num = 3}\n'
                                         '"contact.mu_dynamic" = [0.2, 0.3]', seeds=3)
    sw = swm.load_sweep(f)
    assert sw.parameters[0].labels == ("2 mm", "3 mm", "4 mm", "5 mm")
    assert sw.parameters[1].values == (4, 6, 8)
    assert sw.seeds == (0, 1, 2) and len(sw.cases()) == 4 * 3 * 2 * 3
    c = sw.cases()[-1]
    s = sw.scenario(c)
    assert (s.slipper.vertical_clearance, s.flex.n_modes, s.contact.mu_dynamic, s.track.seed) == (0.005, 8, 0.3, 2)
    assert s.run.duration == 0.1
    # keys are stable: more seeds keep the finished cases' keys
    more = swm.load_sweep(f, seeds=5)
    assert {x.key for x in sw.cases()} < {x.key for x in more.cases()}
    assert len({x.key for x in more.cases()}) == len(more.cases())
    # a scenario file is a seeds-only sweep
    plain = swm.load_sweep(REFERENCE, seeds=[7, 9], overrides=[SHORT])
    assert [x.seed for x in plain.cases()] == [7, 9] and plain.parameters == ()
    bad = {
        '"slipper.vertical_clearence" = ["2 mm"]': "did you mean 'slipper.vertical_clearance'",
        '"track.seed" = [1, 2]': "seeds",
        '"slipper" = [1]': "not a whole section",
        '"accelerometers" = [1]': "not sweepable",
        '"thrust.motors" = ["nope.csv"]': "existing motor CSV",
        '"slipper.vertical_clearance" = {start = "2 mm", stop = "5 mm"}': "range",
        '"slipper.vertical_clearance" = []': "non-empty",
    }
    for text, msg in bad.items():
        with pytest.raises(InputError, match=msg):
            swm.load_sweep(write_sweep(tmp_path / "b.toml", text))
    (tmp_path / "k.toml").write_text(f'scenario = "{REFERENCE}"\nseed = 3\n')
    with pytest.raises(InputError, match="did you mean 'seeds'"):
        swm.load_sweep(tmp_path / "k.toml")
    # the example sweep files load
    ex = swm.load_sweep(ROOT / "models" / "sweeps" / "reference_seeds.toml")
    assert len(ex.cases()) == 32
    gm = swm.load_sweep(ROOT / "models" / "sweeps" / "gap_motor.toml")
    assert gm.parameters[0].labels == ("2 mm", "3 mm", "4 mm", "5 mm")
    assert gm.scenario(gm.cases()[0]).thrust.motors[0].file == str(ROOT / "models" / "motors" / "reference_motor.csv")


def test_cli_sweep(tmp_path, capsys):
    import argparse
    p = argparse.ArgumentParser(prog="rocketsled")
    swm.add_sweep_parser(p.add_subparsers(dest="command", required=True))
    args = p.parse_args(["sweep", str(REFERENCE), "--seeds", "2", "--duration", "0.05", "--out", str(tmp_path / "o"),
                         "--threads", "2", "--engine", "thread", "--no-plots"])
    assert args.func is swm.cmd_sweep
    assert args.func(args) == 0
    text = capsys.readouterr().out
    assert "[2/2]" in text and "2 ok, 0 failed" in text and "P95" in text
    summ = json.loads((tmp_path / "o" / "sweep_summary.json").read_text())
    assert summ["n_ok"] == 2 and summ["seeds"] == [0, 1]


def test_sweep_throughput_one_and_two_workers():
    one = swm.sweep_throughput(1, duration_s=0.1, cases_per_worker=2)
    two = swm.sweep_throughput(2, duration_s=0.1, cases_per_worker=2)
    print(f"\nsweep throughput ({swm.DEFAULT_ENGINE} engine): 1 worker {one:.3f}, 2 workers {two:.3f} "
          f"simulated s per wall s: {two / one:.2f}x (load average {os.getloadavg()[0]:.1f})")
    assert one > 0 and two > 0 and np.isfinite(one) and np.isfinite(two)
