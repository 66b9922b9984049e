"""Flexible driver sled: FE beams, free-free modes, mean axes, Craig–Bampton, exports.

References are closed forms (Euler–Bernoulli free-free and Timoshenko simply supported beams,
cantilever deflection, section formulas, hand mass properties) or direct dense/sparse solves.
"""

import csv
import math

import numpy as np
import pytest
import scipy.io
import scipy.linalg
import scipy.sparse as sp

from rocketsled_mb.errors import InputError
from rocketsled_mb.modal import (
    BeamSection, FrameSpec, adams_damping, build_beam, build_frame, deformed_nodes, load_external,
    solve_modes, static_deflection_direct, static_deflection_modal, strain_energy,
    top_energy_instants, write_deformed_meshes, write_load_export,
)

E, NU, RHO = 2.0e11, 0.3, 7850.0
G = E / (2 * (1 + NU))
PINS = ["pin_lb", "pin_rb", "pin_lf", "pin_rf"]

# Plausible driver sled: 3 m box side beams 0.2 x 0.3 x 0.01 m, 1.2 m apart at z = 0.25 m,
# four 0.15 x 0.2 x 0.008 m cross members, pins on 0.25 m posts, rocket (300 kg) on a 0.3 m post.
RAIL = BeamSection(0.2, 0.3, 0.01)
CROSS = BeamSection(0.15, 0.2, 0.008)
POST = BeamSection(0.12, 0.12)
CROSS_X = (-0.25, 0.75, 1.75, 2.75)
POINTS = (("pin_lb", (0.0, 0.6, 0.0)), ("pin_rb", (0.0, -0.6, 0.0)),
          ("pin_lf", (2.5, 0.6, 0.0)), ("pin_rf", (2.5, -0.6, 0.0)),
          ("thrust", (-0.25, 0.0, 0.55)), ("rocket_cg", (0.75, 0.0, 0.55)),
          ("damper_l", (2.75, 0.6, 0.25)), ("damper_r", (2.75, -0.6, 0.25)),
          ("acc_mid", (1.25, 0.6, 0.25)))
ROCKET_KG = 300.0


def sled_spec(element_size_m=0.25):
    # 0.25 m elements keep the dense reference solves fast; the Timoshenko elements give the same
    # first six frequencies as a 0.1 m mesh to 4 digits.
    return FrameSpec(x_back_m=-0.25, x_front_m=2.75, half_width_m=0.6, z_m=0.25, cross_x_m=CROSS_X,
                     rail_section=RAIL, cross_section=CROSS, post_section=POST, points=POINTS,
                     lumped=(("rocket_cg", ROCKET_KG),), element_size_m=element_size_m)


@pytest.fixture(scope="module")
def sled():
    return build_frame(sled_spec())


@pytest.fixture(scope="module")
def sled_basis(sled):
    return solve_modes(sled, n_modes=12)


@pytest.fixture(scope="module")
def dense_eigs(sled):
    return scipy.linalg.eigh(sled.K.toarray(), sled.M.toarray(), eigvals_only=True)


def box_props(w, h, t):
    bi, hi = w - 2 * t, h - 2 * t
    return w * h - bi * hi, (w * h ** 3 - bi * hi ** 3) / 12, (h * w ** 3 - hi * bi ** 3) / 12


# ------------------------------------------------------------------------------------------------

def test_section_properties_match_hand_formulas():
    a, iy, iz = box_props(0.2, 0.3, 0.01)
    assert RAIL.area == pytest.approx(a, rel=1e-12)
    assert RAIL.iy == pytest.approx(iy, rel=1e-12) and RAIL.iz == pytest.approx(iz, rel=1e-12)
    # Bredt: 4 A_m² t / s with A_m = 0.19 x 0.29 on the wall centreline.
    assert RAIL.j == pytest.approx(4 * (0.19 * 0.29) ** 2 * 0.01 / (2 * (0.19 + 0.29)), rel=1e-12)
    # Solid rectangles: Saint-Venant's tabulated k1 (J = k1 a b³): 0.141 (1:1), 0.229 (2:1), 0.312 (10:1).
    for ratio, k1 in ((1, 0.1406), (2, 0.229), (10, 0.312)):
        s = BeamSection(0.01 * ratio, 0.01)
        assert s.j / (0.01 * ratio * 0.01 ** 3) == pytest.approx(k1, rel=5e-3)
    with pytest.raises(InputError) as e:
        BeamSection(0.1, 0.1, 0.06)
    assert e.value.field == "flex.section.wall_m"


def test_free_free_euler_bernoulli_beam_first_three_bending():
    # Mesh: 20 equal Euler–Bernoulli elements on a 4 m solid 50 x 80 mm steel bar.
    L, w, h = 4.0, 0.05, 0.08
    fe = build_beam(L, BeamSection(w, h), 20, E=E, rho=RHO, shear=False)
    basis = solve_modes(fe, n_modes=12)
    A = w * h
    beta_l = np.array([4.7300, 7.8532, 10.9956])
    for label, inertia in (("bending-vertical", w * h ** 3 / 12), ("bending-lateral", h * w ** 3 / 12)):
        ref = beta_l ** 2 * np.sqrt(E * inertia / (RHO * A * L ** 4)) / (2 * np.pi)
        got = basis.freq_hz[[i for i, s in enumerate(basis.shape) if s == label][:3]]
        err = got / ref - 1
        print(f"EB free-free {label}: FE {np.round(got, 3)} Hz, closed form {np.round(ref, 3)} Hz, err {err}")
        assert np.all(np.abs(err) < 0.01)


def test_timoshenko_simply_supported_beam_matches_shear_closed_form():
    # Deep box beam (L/h = 5), 32 elements, simply supported at both ends (direct dense solve).
    # Closed form for shear flexibility without rotary inertia: 1/k = 1/(EI k⁴) + 1/(G A_s k²).
    L, sec = 1.5, BeamSection(0.1, 0.3, 0.01)
    fe = build_beam(L, sec, 32, E=E, rho=RHO, nu=NU)
    n = fe.n_nodes
    fixed = [2, 6 * (n - 1) + 2, 1, 6 * (n - 1) + 1, 0, 3]
    free = np.setdiff1d(np.arange(6 * n), fixed)
    lam, vec = scipy.linalg.eigh(fe.K.toarray()[np.ix_(free, free)], fe.M.toarray()[np.ix_(free, free)])
    full = np.zeros((6 * n, len(lam)))
    full[free] = vec
    uz, ut = np.sum(full[2::6] ** 2, 0), sum(np.sum(full[i::6] ** 2, 0) for i in range(3))
    f_fe = (np.sqrt(lam) / (2 * np.pi))[uz > 0.9 * ut][:3]
    A, iy, _ = box_props(0.1, 0.3, 0.01)
    shear_area = 2 * 0.01 * (0.3 - 0.01)
    k = np.arange(1, 4) * np.pi / L
    f_ref = np.sqrt(1 / (1 / (E * iy * k ** 4) + 1 / (G * shear_area * k ** 2)) / (RHO * A)) / (2 * np.pi)
    f_eb = np.sqrt(E * iy * k ** 4 / (RHO * A)) / (2 * np.pi)
    assert np.all(np.abs(f_fe / f_ref - 1) < 5e-3)
    assert np.all(f_fe < 0.95 * f_eb)  # the shear is really there


def test_cantilever_static_direct_matches_closed_form():
    L, sec, P = 2.0, BeamSection(0.05, 0.08), 1000.0
    fe = build_beam(L, sec, 10, E=E, rho=RHO, shear=False)
    u = static_deflection_direct(fe, ["a"], {"b": [0.0, 0.0, -P]})
    assert u[6 * 10 + 2] == pytest.approx(-P * L ** 3 / (3 * E * 0.05 * 0.08 ** 3 / 12), rel=1e-9)


def test_exactly_six_rigid_modes_removed_and_orthonormal(sled, sled_basis, dense_eigs):
    lam = dense_eigs
    assert np.all(np.abs(lam[:6]) < 1e-6 * lam[6]) and lam[6] > 0
    ref = np.sqrt(lam[6:6 + sled_basis.n_modes]) / (2 * np.pi)
    assert sled_basis.freq_hz == pytest.approx(ref, rel=1e-7)
    P = sled_basis.phi
    assert np.abs(P.T @ (sled.M @ P) - np.eye(P.shape[1])).max() < 1e-8
    kr = P.T @ (sled.K @ P)
    assert np.abs(kr - np.diag(sled_basis.omega ** 2)).max() < 1e-8 * sled_basis.omega.max() ** 2
    print("sled frequencies [Hz] and shapes:",
          [(round(f, 1), s) for f, s in zip(sled_basis.freq_hz, sled_basis.shape)])
    print(f"sled total mass {sled_basis.total_mass_kg:.1f} kg, com {np.round(sled_basis.com_m, 4)} m")


def test_disconnected_structure_has_more_than_six_rigid_modes():
    spec = FrameSpec(x_back_m=0.0, x_front_m=1.0, half_width_m=0.5, z_m=0.0, cross_x_m=(),
                     rail_section=RAIL, cross_section=CROSS, post_section=POST, points=(), element_size_m=0.25)
    with pytest.raises(InputError) as e:
        solve_modes(build_frame(spec), n_modes=4)
    assert e.value.field == "flex.rigid_modes"


def test_f_max_keeps_all_modes_below(sled, dense_eigs):
    basis = solve_modes(sled, f_max_hz=300.0)
    f_ref = np.sqrt(np.abs(dense_eigs[6:])) / (2 * np.pi)
    assert basis.n_modes == int(np.sum(f_ref <= 300.0))
    assert basis.freq_hz.max() <= 300.0


def _rigid_fields_by_hand(fe):
    """Unit translations along x, y, z and unit small rotations about the com-free origin, (6n, 6)."""
    n = fe.n_nodes
    R = np.zeros((6 * n, 6))
    for a in range(3):
        R[a::6, a] = 1.0
    x, y, z = fe.nodes.T
    # rotation about X: (0, -z, y); about Y: (z, 0, -x); about Z: (-y, x, 0)
    R[1::6, 3], R[2::6, 3], R[3::6, 3] = -z, y, 1.0
    R[0::6, 4], R[2::6, 4], R[4::6, 4] = z, -x, 1.0
    R[0::6, 5], R[1::6, 5], R[5::6, 5] = -y, x, 1.0
    return R


@pytest.mark.parametrize("cb", [False, True])
def test_mean_axes_uniform_acceleration_excites_no_mode(sled, sled_basis, cb):
    basis = solve_modes(sled, n_modes=4, craig_bampton=True, interface=PINS + ["thrust"]) if cb else sled_basis
    R = _rigid_fields_by_hand(sled)
    for a in range(3):
        load = -(sled.M @ R[:, a]) * 150.0  # inertial load of a 150 m/s² uniform acceleration
        modal = basis.phi.T @ load
        rigid = R[:, a] @ load
        assert np.abs(modal).max() < 1e-6 * abs(rigid)
    # Angular mean-axis condition too: the elastic modes carry no angular momentum about the origin.
    for a in range(3, 6):
        h = basis.phi.T @ (sled.M @ R[:, a])
        assert np.abs(h).max() < 1e-6 * math.sqrt(R[:, a] @ (sled.M @ R[:, a]))


def test_total_mass_equals_elements_plus_lumped(sled_basis):
    a_r, _, _ = box_props(0.2, 0.3, 0.01)
    a_c, _, _ = box_props(0.15, 0.2, 0.008)
    a_p = 0.12 * 0.12
    post_len = 4 * 0.25 + 0.30 + 0.30  # four pin posts, thrust post, rocket post
    expected = RHO * (2 * a_r * 3.0 + 4 * a_c * 1.2 + a_p * post_len) + ROCKET_KG
    assert sled_basis.total_mass_kg == pytest.approx(expected, rel=1e-10)
    # left-right symmetric: com on the centreline, no Ixy / Iyz products
    assert abs(sled_basis.com_m[1]) < 1e-12
    assert abs(sled_basis.inertia_kg_m2[0, 1]) < 1e-9 and abs(sled_basis.inertia_kg_m2[1, 2]) < 1e-9


def test_com_and_inertia_of_rectangle_frame_match_hand_calculation():
    xb, xf, b, z, m1, x1 = 0.0, 2.0, 0.5, 0.3, 40.0, 1.5
    spec = FrameSpec(x_back_m=xb, x_front_m=xf, half_width_m=b, z_m=z, cross_x_m=(xb, xf),
                     rail_section=RAIL, cross_section=CROSS, post_section=POST,
                     points=(("m1", (x1, b, z)),), lumped=(("m1", m1),), element_size_m=0.25)
    basis = solve_modes(build_frame(spec), n_modes=2)
    a = xf - xb
    a_r, iy_r, iz_r = box_props(0.2, 0.3, 0.01)
    a_c, iy_c, iz_c = box_props(0.15, 0.2, 0.008)
    # (mass, centroid, axis, length, polar second moment) of each member, then the point mass
    members = [(RHO * a_r * a, np.array([(xb + xf) / 2, s * b, z]), np.array([1.0, 0, 0]), a, iy_r + iz_r)
               for s in (1, -1)]
    members += [(RHO * a_c * 2 * b, np.array([x, 0.0, z]), np.array([0, 1.0, 0]), 2 * b, iy_c + iz_c)
                for x in (xb, xf)]
    mt = sum(m for m, *_ in members) + m1
    com = (sum(m * c for m, c, *_ in members) + m1 * np.array([x1, b, z])) / mt
    J = np.zeros((3, 3))
    for m, c, e, ln, ip in members:
        d = c - com
        # slender member: m ℓ²/12 about axes normal to it, torsional ρ·Ip·ℓ about its own axis
        J += m * ln ** 2 / 12 * (np.eye(3) - np.outer(e, e)) + RHO * ip * ln * np.outer(e, e)
        J += m * (d @ d * np.eye(3) - np.outer(d, d))
    d = np.array([x1, b, z]) - com
    J += m1 * (d @ d * np.eye(3) - np.outer(d, d))
    assert basis.total_mass_kg == pytest.approx(mt, rel=1e-12)
    assert basis.com_m == pytest.approx(com, abs=1e-12)
    assert np.abs(basis.inertia_kg_m2 - J).max() < 1e-9 * np.abs(J).max()


def test_static_thrust_case_modal_vs_direct_with_and_without_craig_bampton(sled):
    # Sled held at its 4 pins (translations clamped: the pins are revolute/spherical supports),
    # 100 kN along +X (thrust direction) at 'thrust'; error = |u_modal − u_direct| / |u_direct|
    # of the translation at 'thrust'.
    load = {"thrust": np.array([1.0e5, 0.0, 0.0])}
    i = sled.named["thrust"]
    ref = static_deflection_direct(sled, PINS, load, clamp="translation")[6 * i:6 * i + 3]
    assert ref[0] > 0

    def err(basis, m=None):
        u = static_deflection_modal(basis, PINS, load, clamp="translation", n_modes=m)[6 * i:6 * i + 3]
        return np.linalg.norm(u - ref) / np.linalg.norm(ref)

    cb = solve_modes(sled, n_modes=4, craig_bampton=True, interface=PINS + ["thrust"])
    e_cb = err(cb)
    plain = solve_modes(sled, n_modes=80)
    errs = np.array([err(plain, m) for m in range(plain.n_modes + 1)])
    ok = np.nonzero(errs < 0.02)[0]
    needed = int(ok[0]) if len(ok) else None
    print(f"static thrust case: Craig-Bampton ({cb.n_modes} modes = 6x5 interface DOFs + 4 fixed-interface "
          f"- 6 rigid) error {e_cb:.2e}; free-free modes needed for 2 %: {needed} "
          f"(error with {cb.n_modes} free-free modes: {errs[cb.n_modes]:.3f})")
    assert e_cb < 0.02
    assert errs[cb.n_modes] > 0.02 and errs[cb.n_modes] > 100 * e_cb
    assert needed is not None and needed > cb.n_modes


def test_adams_damping_bands():
    assert adams_damping([50.0, 500.0, 5000.0]) == pytest.approx([0.01, 0.1, 1.0])
    assert adams_damping([99.9, 100.0, 999.9, 1000.0]) == pytest.approx([0.01, 0.1, 0.1, 1.0])


def test_damping_options(sled):
    b = solve_modes(sled, n_modes=3, damping=0.02)
    assert b.damping == pytest.approx([0.02] * 3)
    b = solve_modes(sled, n_modes=3, damping=[0.01, 0.02, 0.03])
    assert b.damping == pytest.approx([0.01, 0.02, 0.03])
    b = solve_modes(sled, n_modes=30)
    assert b.damping == pytest.approx(np.where(b.freq_hz < 100, 0.01, np.where(b.freq_hz < 1000, 0.1, 1.0)))
    with pytest.raises(InputError) as e:
        solve_modes(sled, n_modes=3, damping=[0.01, 0.02])
    assert e.value.field == "flex.damping"


def test_strain_energy_equals_half_u_k_u(sled, sled_basis):
    rng = np.random.default_rng(1)
    q = rng.normal(size=(5, sled_basis.n_modes)) * 1e-4
    u = sled_basis.phi @ q.T
    ref = 0.5 * np.einsum("it,it->t", u, sled.K @ u)
    assert strain_energy(sled_basis, q) == pytest.approx(ref, rel=1e-9)


def test_top_energy_instants_are_the_largest_separated_peaks(sled_basis):
    t = np.linspace(0.0, 1.0, 2001)
    peaks = [(0.10, 3.0), (0.12, 2.9), (0.40, 2.0), (0.60, 1.5), (0.90, 1.0), (0.93, 0.5)]
    q = np.zeros((len(t), sled_basis.n_modes))
    q[:, 0] = sum(a * np.exp(-((t - tp) / 0.002) ** 2) for tp, a in peaks)
    idx = top_energy_instants(t, q, k=4, min_separation_s=0.05, basis=sled_basis)
    assert t[idx] == pytest.approx([0.10, 0.40, 0.60, 0.90], abs=1e-9)


def test_deformed_nodes_and_meshes(tmp_path, sled, sled_basis):
    import trimesh
    from matplotlib.image import imread

    q0 = np.zeros(sled_basis.n_modes)
    q0[0] = 0.2
    q1 = np.zeros(sled_basis.n_modes)
    q1[2] = -0.2
    scale = 50.0
    xyz = deformed_nodes(sled_basis, q0, scale)
    j = sled.named["damper_l"]
    assert xyz[j] == pytest.approx(sled.nodes[j] + scale * sled_basis.node_phi("damper_l")[:3] @ q0)
    paths = write_deformed_meshes(sled_basis, [q0, q1], [0.5, 1.0], tmp_path, scale)
    assert [p.suffix for p in paths] == [".ply", ".ply", ".png"]
    mesh = trimesh.load(paths[0])
    radius = min(0.25 * min(0.12, 0.15), 0.01 * 3.0)  # drawing radius rule of write_deformed_meshes
    # every deformed node sits on a drawn cylinder's axis end (cap vertices at one radius)
    dist = np.min(np.linalg.norm(mesh.vertices[None, :, :] - xyz[:, None, :], axis=2), axis=1)
    assert np.all(dist < 1.01 * radius)
    moved = np.argmax(np.linalg.norm(xyz - sled.nodes, axis=1))
    assert np.min(np.linalg.norm(mesh.vertices - sled.nodes[moved], axis=1)) > 2 * radius
    img = imread(paths[-1])
    assert img.shape[0] > 100 and img.shape[1] > 200


def test_load_export_csv_sums_and_apdl_lines(tmp_path, sled_basis):
    times = np.array([0.8, 1.6])
    forces = {"thrust": np.array([[1.0e5, 0.0, 0.0], [1.2e5, 0.0, 500.0]]),
              "pin_lb": np.array([[0.0, 0.0, -2.0e4], [0.0, -100.0, -3.0e4]]),
              "damper_r": np.array([[-50.0, 20.0, 0.0], [0.0, 0.0, 0.0]])}
    accel = np.array([[150.0, 0.0, 9.81], [160.0, 0.5, 9.81]])
    out = write_load_export(sled_basis, times, forces, accel, tmp_path)
    with open(out["csv"]) as fh:
        rows = list(csv.DictReader(fh))
    for k, t in enumerate(times):
        got = np.sum([[float(r["fx_N"]), float(r["fy_N"]), float(r["fz_N"])] for r in rows
                      if float(r["time_s"]) == pytest.approx(t)], axis=0)
        assert got == pytest.approx(sum(v[k] for v in forces.values()), abs=1e-6)
    assert len(out["apdl"]) == 2
    for k, p in enumerate(out["apdl"]):
        lines = p.read_text().splitlines()
        f_lines = [ln for ln in lines if ln.startswith("F,")]
        assert len(f_lines) == sum(int(np.count_nonzero(v[k])) for v in forces.values())
        acel = [ln for ln in lines if ln.startswith("ACEL,")]
        assert len(acel) == 1 and [float(x) for x in acel[0].split(",")[1:]] == pytest.approx(accel[k])
        assert sum(ln.startswith("N,") for ln in lines) == sled_basis.fe.n_nodes
        node = sled_basis.fe.named["thrust"] + 1
        assert f"F,{node},FX,{forces['thrust'][k, 0]:.9g}" in "\n".join(f_lines)


# ------------------------------------------------------------------------------------------------
# External matrices and bad input

def _write_external(tmp_path, K, M, nodes):
    kp, mp, npth = tmp_path / "k.mtx", tmp_path / "m.mtx", tmp_path / "nodes.csv"
    scipy.io.mmwrite(str(kp), sp.coo_matrix(K))
    scipy.io.mmwrite(str(mp), sp.coo_matrix(M))
    np.savetxt(npth, nodes, delimiter=",", header="x,y,z", comments="")
    return kp, mp, npth


def test_load_external_roundtrip(tmp_path, sled, sled_basis):
    fe = load_external(*_write_external(tmp_path, sled.K, sled.M, sled.nodes), named=dict(sled.named))
    b = solve_modes(fe, n_modes=6)
    assert b.freq_hz == pytest.approx(sled_basis.freq_hz[:6], rel=1e-9)
    assert b.total_mass_kg == pytest.approx(sled_basis.total_mass_kg, rel=1e-12)


def test_bad_inputs_raise_input_error_naming_the_field(tmp_path):
    fe = build_beam(1.0, BeamSection(0.05, 0.05), 4)
    K, M, nodes = fe.K.tolil(), fe.M.tolil(), fe.nodes
    Kbad = K.copy()
    Kbad[0, 7] += 1e3 * abs(K).max()
    with pytest.raises(InputError) as e:
        load_external(*_write_external(tmp_path, Kbad, M, nodes))
    assert e.value.field == "flex.stiffness_matrix" and "symmetric" in str(e.value)
    Mbad = M.copy()
    Mbad[0, 0] = -1.0
    with pytest.raises(InputError) as e:
        load_external(*_write_external(tmp_path, K, Mbad, nodes))
    assert e.value.field == "flex.mass_matrix" and "not positive definite" in str(e.value)
    with pytest.raises(InputError) as e:
        load_external(*_write_external(tmp_path, K, M, nodes[:-1]))
    assert e.value.field == "flex.external" and "mismatched DOF counts" in str(e.value)
    with pytest.raises(InputError) as e:
        solve_modes(fe, n_modes=fe.K.shape[0])
    assert e.value.field == "flex.n_modes"
    with pytest.raises(InputError) as e:
        solve_modes(fe)
    assert e.value.field == "flex.n_modes"
    with pytest.raises(InputError) as e:
        build_frame(FrameSpec(x_back_m=1.0, x_front_m=0.0, half_width_m=0.5, z_m=0.0, cross_x_m=(),
                              rail_section=RAIL, cross_section=CROSS, post_section=POST, points=()))
    assert e.value.field == "flex.x_front_m"
