"""Rerun recordings: written headless, read back with rr.chunk.RrdReader and checked against the run."""
from __future__ import annotations

import copy
import dataclasses
import subprocess
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from rocketsled_mb import contact, model as mdl, record, report, scenario, signals
from rocketsled_mb.simulate import Channel, Simulation

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "models" / "paper_sled.toml"

rr = pytest.importorskip("rerun")


# ------------------------------------------------------------------------------------------------
# fixtures: one 0.2 s run and its recording for the whole module
# ------------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def run():
    s = scenario.load(SCENARIO, ["run.duration='0.2 s'"])
    sim = Simulation(s)
    result = sim.run(progress=False)
    assert result.error is None, result.error
    return sim, result


@pytest.fixture(scope="module")
def rec(run, tmp_path_factory):
    sim, result = run
    path = tmp_path_factory.mktemp("rec") / record.RECORDING_NAME
    info = record.write_recording(result, sim, path)
    return info, read_rrd(path)


def read_rrd(path) -> dict:
    """{entity path: {"static": [record batches], "temporal": [record batches]}} of the first recording."""
    reader = rr.chunk.RrdReader(path)
    out: dict = {"_blueprints": reader.blueprints()}
    for chunk in reader.stream():
        e = out.setdefault(chunk.entity_path.lstrip("/"), {"static": [], "temporal": [], "rows": 0})
        if chunk.is_static:
            e["static"].append(chunk.to_record_batch())
        else:
            e["temporal"].append(chunk.to_record_batch())
            e["rows"] += chunk.num_rows
    return out


def column(entity: dict, component: str, static: bool = False) -> list:
    """All rows of one component of an entity (time-sorted for temporal data), as python lists."""
    rows, times = [], []
    for rb in entity["static" if static else "temporal"]:
        if component not in rb.schema.names:
            continue
        rows += rb.column(component).to_pylist()
        if not static:
            times += rb.column(record.TIMELINE).cast("int64").to_pylist()
    if static:
        return rows
    order = np.argsort(times, kind="stable")
    return [rows[i] for i in order], np.asarray(times)[order]


def sample_index(result, times_ns) -> np.ndarray:
    t_ns = np.rint(result.time * 1e9).astype(np.int64)
    i = np.searchsorted(t_ns, times_ns)
    assert np.array_equal(t_ns[i], times_ns), "recorded times are not output sample times"
    return i


def expected_series(sim) -> list[str]:
    s = sim.scenario
    out = []
    for a in s.accelerometers:
        for axis in ("longitudinal", "lateral", "vertical"):
            out += [f"plots/accel/{a.name}/{axis}/raw", f"plots/accel/{a.name}/{axis}/cfc60"]
    for sled in mdl.SLEDS:
        out += [f"plots/speed/{sled}", f"plots/position/{sled}"]
    for nm in record.slider_names():
        out += [f"plots/contact/normal_force_N/{nm}", f"plots/contact/penetration_m/{nm}", f"plots/contact/gap_m/{nm}"]
    out += ["plots/loads/thrust_N", "plots/loads/drag_N", "plots/loads/coupling_N"]
    if sim.built.modal is not None:
        out += [f"plots/modes/mode_{j + 1:02d}" for j in range(len(sim.built.modal.freq_hz))]
    return out


# ------------------------------------------------------------------------------------------------
# entities, rows, values
# ------------------------------------------------------------------------------------------------

def test_expected_entities_and_blueprint(run, rec):
    sim, result = run
    info, data = rec
    names = record.entity_names()
    assert names["rails"].endswith("_zx200") and names["contacts"].endswith("100kN_per_m")
    for p in (names["rails"], names["sleepers"], names["contacts"], names["notes"]):
        assert p in data, p
    assert data["world/track"]["rows"] == info["scene_samples"]
    for body in ("driver/frame", "driver/rocket", "product/frame", "product/turntable"):
        assert f"world/sleds/{body}" in data
    for nm in record.slider_names():
        sled, part = nm.split("/")
        for c in (part, part.replace("slider", "pin")):
            ent = f"world/sleds/{sled}/{c}"
            assert data[ent]["rows"] == info["scene_samples"], ent          # pose every scene sample
            assert column(data[f"{ent}/{c}"], "Mesh3D:vertex_positions", static=True), ent
    for p in expected_series(sim):
        assert p in data, p
    notes = column(data[names["notes"]], "TextDocument:text", static=True)[0][0]
    assert "x200" in notes and "100 kN per metre" in notes
    assert data["_blueprints"], "no default blueprint saved in the recording"
    if sim.built.modal is not None:
        assert data[names["fe"]]["rows"] == info["scene_samples"]
    # sleepers every track.sleeper_spacing over the simulated stretch (36 unmerged vertices a box)
    sv = np.asarray(column(data[names["sleepers"]], "Mesh3D:vertex_positions", static=True)[0]).reshape(-1, 36, 3)
    xc = np.sort(sv[..., 0].mean(1))
    np.testing.assert_allclose(np.diff(xc), sim.scenario.track.sleeper_spacing, atol=1e-4)
    rails = np.asarray(column(data[names["rails"]], "Mesh3D:vertex_positions", static=True)[0])
    x_first = result.channels["driver.x"].data[0] + sim.scenario.driver.x_back
    x_last = result.channels["product.x"].data[-1] + sim.scenario.product.x_front
    assert rails[:, 0].min() < x_first and rails[:, 0].max() > x_last
    assert rails[:, 0].min() <= xc[0] < xc[-1] <= rails[:, 0].max()
    # the mesh sizes come from the compiled model
    deck = np.asarray(column(data["world/sleds/driver/frame/deck"], "Mesh3D:vertex_positions", static=True)[0])
    size = sim.model.geom("driver/deck").size
    np.testing.assert_allclose(deck.max(0) - deck.min(0), 2 * size, rtol=1e-6)


def test_every_series_has_every_output_sample(run, rec):
    sim, result = run
    _, data = rec
    n = len(result.time)
    plots = [p for p in data if p.startswith("plots/") and data[p]["temporal"]]
    assert set(expected_series(sim)) <= set(plots)
    for p in plots:
        assert data[p]["rows"] == n, (p, data[p]["rows"], n)
        names = column(data[p], "SeriesLines:names", static=True)
        assert names and all("[" in nm and "]" in nm for nm in names[0]), (p, names)   # unit in every name
    rows, t = column(data["plots/accel/ref/vertical/raw"], "Scalars:scalars")
    np.testing.assert_array_equal(sample_index(result, t), np.arange(n))


def test_accelerations_equal_channels_and_csv(run, rec, tmp_path):
    sim, result = run
    _, data = rec
    fs = sim.scenario.run.output_rate
    names = [f"accel.{a.name}.{ax}" for a in sim.scenario.accelerometers for ax in ("longitudinal", "lateral", "vertical")]
    csv = tmp_path / "timeseries.csv"
    report.write_timeseries(result, csv, ["time"] + names)
    table = report.read_timeseries(csv)
    for name in names:
        _, a, ax = name.split(".")
        ref = result.channels[name].data
        scale = max(1e-6, float(np.max(np.abs(ref))))
        rows, _ = column(data[f"plots/accel/{a}/{ax}/raw"], "Scalars:scalars")
        got = np.asarray(rows, float)[:, 0]
        np.testing.assert_allclose(got, ref, rtol=1e-6, atol=1e-6 * scale, err_msg=name)        # float32 precision
        np.testing.assert_allclose(got, table[name], rtol=1e-6, atol=1e-6 * scale, err_msg=name)
        rows, _ = column(data[f"plots/accel/{a}/{ax}/cfc60"], "Scalars:scalars")
        np.testing.assert_allclose(np.asarray(rows, float)[:, 0], signals.cfc_filter(ref, fs=fs, cfc=60),
                                   rtol=1e-6, atol=1e-6 * scale, err_msg=name)
    rows, _ = column(data["plots/contact/normal_force_N/driver/slider_lb"], "Scalars:scalars")
    got = np.asarray(rows)
    for k, kind in enumerate(record.KINDS):
        np.testing.assert_allclose(got[:, k], result.channels[f"driver/slider_lb.normal_{kind}"].data, rtol=1e-6)


def check_arrows(sim, result, entity, force_scale=record.DEFAULT_FORCE_SCALE):
    """Arrows exactly at the (sample, slipper, point, kind) with force > 0, and state bit set there."""
    cls_rows, t = column(entity, "Arrows3D:class_ids")
    vec_rows, _ = column(entity, "Arrows3D:vectors")
    idx = sample_index(result, t)
    ch = result.channels
    sliders = record.slider_names()
    bits = {"top": contact.STATE_TOP, "hook": contact.STATE_HOOK, "side": contact.STATE_SIDE}
    n_arrows = 0
    for row, (i, cls, vec) in enumerate(zip(idx, cls_rows, vec_rows)):
        cls = [] if cls is None else cls
        expected = {record.contact_slot(si, kind, pt)
                    for si, nm in enumerate(sliders) for kind in record.KINDS for pt in record.POINTS
                    if ch[f"{nm}.{kind}_{pt}"].data[i] > 0}
        assert set(cls) == expected and len(cls) == len(expected), (i, sorted(cls), sorted(expected))
        for c, v in zip(cls, vec):
            si, rem = divmod(c, 6)
            kind, pt = record.KINDS[rem // 2], record.POINTS[rem % 2]
            state = int(ch[f"{sliders[si]}.state"].data[i])
            assert state & bits[kind], (i, sliders[si], kind, pt, state)
            f = ch[f"{sliders[si]}.{kind}_{pt}"].data[i]
            assert np.linalg.norm(v) == pytest.approx(f * force_scale, rel=1e-5)
            if kind == "top":
                assert v[2] > 0
            elif kind == "hook":
                assert v[2] < 0
        n_arrows += len(cls)
    return idx, n_arrows, [len(c or []) for c in cls_rows]


def test_contact_arrows_only_where_contact(run, rec):
    sim, result = run
    info, data = rec
    entity = data[record.entity_names()["contacts"]]
    idx, n_arrows, _ = check_arrows(sim, result, entity)
    assert len(idx) == info["scene_samples"] and n_arrows > 0
    # and some point is out of contact somewhere (otherwise the test proves little)
    on = np.stack([result.channels[f"{nm}.{k}_{p}"].data[idx] > 0 for nm in record.slider_names()
                   for k in record.KINDS for p in record.POINTS])
    assert on.any() and not on.all()


# ------------------------------------------------------------------------------------------------
# display transforms, flexible sled, empty contact samples
# ------------------------------------------------------------------------------------------------

def _rot(axis, ang):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(ang) * K + (1 - np.cos(ang)) * K @ K


def test_display_transform_exaggerates_vertical_deviation_only():
    rng = np.random.default_rng(3)
    f = 200.0
    R0 = _rot([0, 1, 0], 0.002)
    p0 = np.array([0.3, 0.6, 0.05])
    R = _rot(rng.normal(size=3), 1e-3) @ R0
    p = p0 + np.array([150.0, 1e-4, 2e-4])
    x_follow = np.array([149.5])
    t, M = record.display_transforms(p[None, None], R[None, None], p0[None], R0[None], x_follow, f)
    for r in rng.normal(size=(5, 3)):
        w, w0 = p + R @ r, p0 + R0 @ r
        disp = t[0, 0] + M[0, 0] @ r
        assert disp[0] == pytest.approx(w[0] - x_follow[0], abs=1e-12)
        assert disp[1] == pytest.approx(w[1], abs=1e-12)
        assert disp[2] == pytest.approx(w0[2] + f * (w[2] - w0[2]), abs=1e-12)


def _fake_basis(sim):
    """Small stand-in for a ModalBasis: a 5-node beam along the driver deck, 2 modes."""
    nodes = np.stack([np.linspace(-0.2, 2.6, 5), np.zeros(5), np.full(5, 0.4)], 1)
    elements = np.stack([np.arange(4), np.arange(1, 5)], 1)
    phi = np.zeros((30, 2))
    phi[2::6, 0] = np.sin(np.pi * np.arange(5) / 4)           # vertical bending
    phi[1::6, 1] = np.cos(np.pi * np.arange(5) / 4)           # lateral
    fe = SimpleNamespace(nodes=nodes, elements=elements, dof_per_node=6)
    return SimpleNamespace(fe=fe, phi=phi, freq_hz=np.array([80.0, 95.0]),
                           node_phi=lambda i: phi[6 * i:6 * i + 6])


def test_fe_mesh_and_empty_contact_samples(run, tmp_path):
    sim, result = run
    basis = _fake_basis(sim)
    fake_sim = copy.copy(sim)
    fake_sim.built = dataclasses.replace(sim.built, modal=basis)
    ch = dict(result.channels)
    t = result.time
    q = np.stack([1e-3 * np.sin(2 * np.pi * 80 * t), 5e-4 * np.cos(2 * np.pi * 95 * t)], 1)
    for j in range(2):
        ch[f"driver.mode_{j + 1:02d}"] = Channel(f"driver.mode_{j + 1:02d}", "m*kg^0.5", q[:, j])
    gap = slice(1000, 1100)                    # no contact anywhere in these samples
    for nm in record.slider_names():
        for k in record.KINDS:
            for p in record.POINTS:
                d = ch[f"{nm}.{k}_{p}"].data.copy()
                d[gap] = 0.0
                ch[f"{nm}.{k}_{p}"] = Channel(f"{nm}.{k}_{p}", "N", d)
        st = ch[f"{nm}.state"].data.copy()
        st[gap] = 0
        ch[f"{nm}.state"] = Channel(f"{nm}.state", "-", st)
    fake = dataclasses.replace(result, channels=ch)
    path = tmp_path / "flex.rrd"
    info = record.write_recording(fake, fake_sim, path, scene_rate=None, exaggerate_modes=50.0)
    data = read_rrd(path)
    fe_path = record.entity_names(exaggerate_modes=50.0)["fe"]
    assert fe_path.endswith("fe_modes_x50")
    strips, ts = column(data[fe_path], "LineStrips3D:strips")
    idx = sample_index(result, ts)
    assert len(strips) == info["scene_samples"] == len(result.time)
    assert all(len(row) == len(basis.fe.elements) for row in strips)
    assert data["plots/modes/mode_02"]["rows"] == len(result.time)
    # the deflection between a sample's strips and the same pose undeformed is 50 × R·Φq
    kin = record._Kinematics(sim, result.raw["qpos"][idx], [sim.model.body("driver").id], [])
    tr, M = record.display_transforms(kin.xpos, kin.xmat, kin.xpos0, kin.xmat0, result.channels["driver.x"].data[idx], 200.0)
    # the recorded driver transform is that display transform (mat3x3 stored column-major)
    mats, tm = column(data["world/sleds/driver/frame"], "Transform3D:mat3x3")
    trans, _ = column(data["world/sleds/driver/frame"], "Transform3D:translation")
    assert np.array_equal(tm, ts)
    i = len(idx) - 1
    np.testing.assert_allclose(np.asarray(mats[i][0]).reshape(3, 3).T, M[i, 0], atol=1e-6)
    np.testing.assert_allclose(trans[i][0], tr[i, 0], atol=1e-6)
    i = int(np.argmax(np.abs(q[idx, 0])))
    got = np.asarray(strips[i], float).reshape(-1, 3)                       # element endpoints
    base = tr[i, 0] + basis.fe.nodes[basis.fe.elements.reshape(-1)] @ M[i, 0].T
    u = (basis.phi @ q[idx[i]]).reshape(5, 6)[:, :3][basis.fe.elements.reshape(-1)]
    np.testing.assert_allclose(got, base + 50.0 * u @ kin.xmat[i, 0].T, atol=2e-5)
    assert np.max(np.abs(got - base)) > 1e-3                                 # deformation visible
    # contact arrows: empty partitions where there is no contact, exact elsewhere
    idx_a, _, counts = check_arrows(fake_sim, fake, data[record.entity_names()["contacts"]])
    counts = np.asarray(counts)
    assert np.all(counts[(idx_a >= gap.start) & (idx_a < gap.stop)] == 0)
    assert np.all(counts[idx_a < gap.start] > 0)


# ------------------------------------------------------------------------------------------------
# file-level checks, cost, replay, snapshot
# ------------------------------------------------------------------------------------------------

def _rerun_cli() -> list[str]:
    return record.rerun_executable().split()


def test_rrd_verify(rec):
    info, _ = rec
    cli = _rerun_cli()
    help_ = subprocess.run(cli + ["rrd", "--help"], capture_output=True, text=True, timeout=60)
    if "verify" not in help_.stdout:
        pytest.skip("this rerun CLI has no `rrd verify` subcommand")
    out = subprocess.run(cli + ["rrd", "verify", info["path"]], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stdout + out.stderr


def test_recording_cost_share_and_size(run, tmp_path):
    sim, result = run
    t0 = time.perf_counter()
    info = record.write_recording(result, sim, tmp_path / "cost.rrd")
    wall = time.perf_counter() - t0
    assert info["seconds"] <= wall and info["bytes"] == (tmp_path / "cost.rrd").stat().st_size
    share = info["seconds"] / (info["seconds"] + result.wall_s)
    per_s = info["bytes"] / result.sim_s
    print(f"\nrecording of a {result.sim_s:.3f} s run ({len(result.time)} samples, scene {info['scene_samples']}): "
          f"{info['seconds']:.3f} s wall vs simulation {result.wall_s:.3f} s -> {100 * share:.0f} % of the run's wall time "
          f"({info['seconds'] / result.wall_s:.2f}x the simulation); {info['bytes'] / 1e6:.2f} MB = "
          f"{per_s / 1e6:.1f} MB per simulated second")
    assert info["bytes_per_sim_s"] == pytest.approx(per_s)
    assert share < 0.9


def test_replay_without_display_or_server(tmp_path, monkeypatch, capsys):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(record.InputError):
        record.replay(tmp_path)
    (tmp_path / record.RECORDING_NAME).write_bytes(b"")
    out = record.replay(tmp_path)
    assert out["action"] == "printed"
    assert f"rerun {tmp_path / record.RECORDING_NAME}" in capsys.readouterr().out
    web = record.replay(tmp_path, web=True, port=9123, dry_run=True)          # dry run: no server started
    cmd = web["command"]
    assert cmd[cmd.index("--bind") + 1] == "127.0.0.1" and "0.0.0.0" not in cmd and "--serve-web" in cmd
    monkeypatch.setenv("DISPLAY", ":0")
    assert record.replay(tmp_path, dry_run=True)["action"] == "viewer"
    import argparse
    p = argparse.ArgumentParser()
    sub = p.add_subparsers(dest="command")
    record.add_replay_parser(sub)
    args = p.parse_args(["replay", str(tmp_path), "--web"])
    assert args.web and args.func is record.cmd_replay and args.run_dir == str(tmp_path)


@pytest.mark.parametrize("backend", ["auto", "matplotlib"])
def test_render_snapshot(run, tmp_path, backend):
    sim, result = run
    i = int(np.argmax(np.abs(result.channels["accel.ref.vertical"].data)))
    out = record.render_snapshot(sim, result, i, tmp_path / "snap.png", width=480, height=270, backend=backend)
    import matplotlib.image as mpimg
    img = mpimg.imread(out["path"])
    assert img.shape[:2] == (270, 480)
    assert float(np.std(img[..., :3])) > 0.02, out                           # not a blank image
    print(f"\nsnapshot backend: {out['backend']}")
    if backend == "matplotlib":
        assert out["backend"] == "matplotlib"
