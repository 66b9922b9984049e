"""Flexible driver sled: beam-frame FE model, free-free modes, mean-axis modal basis, post-processing.

Everything here is plain numpy/scipy; the MuJoCo side consumes a `ModalBasis`:
the reference body carries `total_mass_kg`, `com_m`, `inertia_kg_m2`; each kept elastic mode is a
1-DOF oscillator (unit modal mass, stiffness omega², damping 2·zeta·omega) driven by Φ_pᵀF.

Modelling choices (stated once, here):
- Elements: 3D two-node 12-DOF Timoshenko beams (shear-flexible stiffness, Φ = 12EI/(G·A_s·L²));
  ``shear=False`` gives Euler–Bernoulli. Mass is consistent: translational inertia integrated from
  the interdependent (exact static Timoshenko) shape functions, which reduce to the Hermite cubics
  for Φ = 0, plus torsional inertia ρ·(Iy+Iz)·L; rotary inertia of the section in bending is
  neglected (it is small against shear for these members).
- DOF layout: 6 per node (ux, uy, uz, rx, ry, rz), node-major; SI units.
- Section axes: width along the element's local y, height along local z. Local z is the global Z
  projected normal to the element, or global X for (near-)vertical elements.
- Lumped masses add translational mass only (no rotational inertia) at their node.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np
import scipy.io
import scipy.linalg
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.spatial import cKDTree

from rocketsled_mb.errors import InputError

__all__ = [
    "BeamSection", "FrameSpec", "FEModel", "ModalBasis",
    "build_frame", "build_beam", "load_external", "solve_modes", "rigid_body_fields",
    "static_deflection_direct", "static_deflection_modal", "adams_damping", "deformed_nodes",
    "strain_energy", "top_energy_instants", "write_deformed_meshes", "write_load_export",
]

SHAPES = ("bending-vertical", "bending-lateral", "torsion", "axial")
# An eigenvalue counts as rigid when below this fraction of the first elastic eigenvalue
# (i.e. frequency below 1e-3 of the first elastic one).
_RIGID_REL = 1e-6
_ON_MEMBER_TOL_M = 1e-6


def _finite_positive(field_name: str, value, allow_zero: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(field_name, value, "a finite number") from None
    if not math.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        raise InputError(field_name, value, "a finite number >= 0" if allow_zero else "a finite number > 0")
    return v


# --------------------------------------------------------------------------------------------
# Sections and frame description
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class BeamSection:
    """Solid rectangle (``wall_m=None``) or rectangular box tube; dimensions in m.

    Width lies along the element's local y, height along local z.
    Torsion constant `j`: Bredt–Batho thin-wall formula for the box (J = 4·A_m²·t / s on the wall
    centreline); Roark's approximation J = a·b³·(1/3 − 0.21·(b/a)·(1 − (b/a)⁴/12)), a ≥ b, for the
    solid rectangle. Shear areas: webs/flanges on the centreline for the box, 5/6·A for solid.
    """

    width_m: float
    height_m: float
    wall_m: float | None = None

    def __post_init__(self):
        _finite_positive("flex.section.width_m", self.width_m)
        _finite_positive("flex.section.height_m", self.height_m)
        if self.wall_m is not None:
            t = _finite_positive("flex.section.wall_m", self.wall_m)
            if t >= 0.5 * min(self.width_m, self.height_m):
                raise InputError("flex.section.wall_m", self.wall_m,
                                 f"< half the smaller side ({0.5 * min(self.width_m, self.height_m)} m)")

    @property
    def _inner(self) -> tuple[float, float]:
        if self.wall_m is None:
            return 0.0, 0.0
        return self.width_m - 2 * self.wall_m, self.height_m - 2 * self.wall_m

    @property
    def area(self) -> float:
        """Cross-section area, m²."""
        bi, hi = self._inner
        return self.width_m * self.height_m - bi * hi

    @property
    def iy(self) -> float:
        """Second moment about local y (bending in the x–z plane, 'vertical'), m⁴."""
        bi, hi = self._inner
        return (self.width_m * self.height_m ** 3 - bi * hi ** 3) / 12.0

    @property
    def iz(self) -> float:
        """Second moment about local z (bending in the x–y plane, 'lateral'), m⁴."""
        bi, hi = self._inner
        return (self.height_m * self.width_m ** 3 - hi * bi ** 3) / 12.0

    @property
    def j(self) -> float:
        """Saint-Venant torsion constant, m⁴ (Bredt for box, Roark approximation for solid)."""
        if self.wall_m is not None:
            t = self.wall_m
            bm, hm = self.width_m - t, self.height_m - t
            return 4.0 * (bm * hm) ** 2 * t / (2.0 * (bm + hm))
        a, b = max(self.width_m, self.height_m), min(self.width_m, self.height_m)
        r = b / a
        return a * b ** 3 * (1.0 / 3.0 - 0.21 * r * (1.0 - r ** 4 / 12.0))

    @property
    def shear_area_y(self) -> float:
        """Effective shear area for shear force along local y, m²."""
        if self.wall_m is None:
            return 5.0 / 6.0 * self.area
        return 2.0 * self.wall_m * (self.width_m - self.wall_m)

    @property
    def shear_area_z(self) -> float:
        """Effective shear area for shear force along local z, m²."""
        if self.wall_m is None:
            return 5.0 / 6.0 * self.area
        return 2.0 * self.wall_m * (self.height_m - self.wall_m)


@dataclass(frozen=True)
class FrameSpec:
    """Driver-sled structure in the sled frame (X forward, Y left, Z up, origin at the midpoint of the two back slippers).

    Two longitudinal side beams from x_back_m to x_front_m at y = ±half_width_m, z = z_m; cross
    members spanning y at each `cross_x_m`. Named points not on a member hang on a post
    (post_section) from the nearest point of a member. Lengths m, masses kg, E Pa, rho kg/m³.
    """

    x_back_m: float
    x_front_m: float
    half_width_m: float
    z_m: float
    cross_x_m: tuple[float, ...]
    rail_section: BeamSection
    cross_section: BeamSection
    post_section: BeamSection
    points: tuple[tuple[str, tuple[float, float, float]], ...]
    lumped: tuple[tuple[str, float], ...] = ()
    element_size_m: float = 0.1
    E_pa: float = 2.0e11
    nu: float = 0.3
    rho_kg_m3: float = 7850.0
    shear: bool = True  # Timoshenko (True) or Euler–Bernoulli (False) members


@dataclass(frozen=True)
class FEModel:
    """Assembled FE model. M is consistent (see module docstring) for built frames.

    nodes (n, 3) m; elements (e, 2) node indices (drawing; may be empty for external models);
    K, M (6n, 6n) CSR in N/m, N/rad, kg, kg·m²; named: point name → node index.
    `element_mass_kg` (e,) and `element_size_m` (e, 2: width, height) when known; `lumped_mass_kg`
    is the total lumped mass added.
    """

    nodes: np.ndarray = field(repr=False)
    elements: np.ndarray = field(repr=False)
    K: sp.csr_matrix = field(repr=False)
    M: sp.csr_matrix = field(repr=False)
    named: dict[str, int] = field(repr=False)
    element_mass_kg: np.ndarray | None = field(default=None, repr=False)
    element_size_m: np.ndarray | None = field(default=None, repr=False)
    lumped_mass_kg: float = 0.0

    def __repr__(self) -> str:
        return f"FEModel({self.n_nodes} nodes, {len(self.elements)} elements, {self.K.shape[0]} DOFs)"

    @property
    def n_nodes(self) -> int:
        return int(self.nodes.shape[0])

    @property
    def dof_per_node(self) -> int:
        return int(self.K.shape[0] // max(self.n_nodes, 1))

    def node_index(self, name_or_index) -> int:
        """Node index of a named point or an integer index (validated)."""
        if isinstance(name_or_index, (int, np.integer)) and not isinstance(name_or_index, bool):
            i = int(name_or_index)
            if not 0 <= i < self.n_nodes:
                raise InputError("flex.node", name_or_index, f"an index in [0, {self.n_nodes})")
            return i
        if name_or_index in self.named:
            return self.named[name_or_index]
        raise InputError("flex.node", name_or_index, f"one of the named points {sorted(self.named)}")


# --------------------------------------------------------------------------------------------
# Beam element
# --------------------------------------------------------------------------------------------

def _element_frames(xa: np.ndarray, xb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lengths (e,) and rotation matrices (e, 3, 3) whose rows are the local x, y, z axes."""
    d = xb - xa
    length = np.linalg.norm(d, axis=1)
    ex = d / length[:, None]
    ref = np.tile(np.array([0.0, 0.0, 1.0]), (len(ex), 1))
    vertical = np.abs(ex[:, 2]) > 0.99
    ref[vertical] = np.array([1.0, 0.0, 0.0])
    ez = ref - np.sum(ref * ex, axis=1)[:, None] * ex
    ez /= np.linalg.norm(ez, axis=1)[:, None]
    ey = np.cross(ez, ex)
    return length, np.stack([ex, ey, ez], axis=1)


_GAUSS_X, _GAUSS_W = np.polynomial.legendre.leggauss(5)
_GAUSS_X = 0.5 * (_GAUSS_X + 1.0)
_GAUSS_W = 0.5 * _GAUSS_W


def _bending_blocks(EI, phi, L, rhoA):
    """Stiffness and translational mass (e, 4, 4) for one bending plane, DOFs (v1, θ1, v2, θ2), θ = +dv/dx sense."""
    c = EI / (L ** 3 * (1.0 + phi))
    k = np.empty((len(L), 4, 4))
    L2 = L * L
    k[:, 0] = np.stack([12 + 0 * L, 6 * L, -12 + 0 * L, 6 * L], axis=1)
    k[:, 1] = np.stack([6 * L, (4 + phi) * L2, -6 * L, (2 - phi) * L2], axis=1)
    k[:, 2] = np.stack([-12 + 0 * L, -6 * L, 12 + 0 * L, -6 * L], axis=1)
    k[:, 3] = np.stack([6 * L, (2 - phi) * L2, -6 * L, (4 + phi) * L2], axis=1)
    k *= c[:, None, None]
    # Interdependent interpolation: the exact static Timoshenko deflection shapes.
    xi = _GAUSS_X[None, :]
    p = phi[:, None]
    Lc = L[:, None]
    n1 = (2 * xi ** 3 - 3 * xi ** 2 - p * xi + 1 + p) / (1 + p)
    n2 = Lc * (xi ** 3 - (2 + p / 2) * xi ** 2 + (1 + p / 2) * xi) / (1 + p)
    n3 = -(2 * xi ** 3 - 3 * xi ** 2 - p * xi) / (1 + p)
    n4 = Lc * (xi ** 3 - (1 - p / 2) * xi ** 2 - (p / 2) * xi) / (1 + p)
    N = np.stack([n1, n2, n3, n4], axis=1)  # (e, 4, g)
    m = np.einsum("eig,ejg,g->eij", N, N, _GAUSS_W) * (rhoA * L)[:, None, None]
    return k, m


def _beam_matrices(xa, xb, E, G, A, Iy, Iz, J, Asy, Asz, rho, shear=True):
    """Global-axis element stiffness and mass (e, 12, 12), plus element masses (e,) kg."""
    L, R = _element_frames(xa, xb)
    ne = len(L)
    kl = np.zeros((ne, 12, 12))
    ml = np.zeros((ne, 12, 12))
    if shear:
        phi_y = 12 * E * Iz / (G * Asy * L ** 2)
        phi_z = 12 * E * Iy / (G * Asz * L ** 2)
    else:
        phi_y = phi_z = np.zeros(ne)

    def put(target, idx, blk):
        idx = np.asarray(idx)
        target[:, idx[:, None], idx[None, :]] += blk

    bar = np.array([[1.0, -1.0], [-1.0, 1.0]])
    bar_m = np.array([[2.0, 1.0], [1.0, 2.0]]) / 6.0
    put(kl, [0, 6], (E * A / L)[:, None, None] * bar)
    put(kl, [3, 9], (G * J / L)[:, None, None] * bar)
    put(ml, [0, 6], (rho * A * L)[:, None, None] * bar_m)
    put(ml, [3, 9], (rho * (Iy + Iz) * L)[:, None, None] * bar_m)
    kb, mb = _bending_blocks(E * Iz, phi_y, L, rho * A)
    put(kl, [1, 5, 7, 11], kb)
    put(ml, [1, 5, 7, 11], mb)
    # x–z plane: ry = -dw/dx, so flip the rotation signs of the same blocks.
    D = np.diag([1.0, -1.0, 1.0, -1.0])
    kb, mb = _bending_blocks(E * Iy, phi_z, L, rho * A)
    put(kl, [2, 4, 8, 10], D @ kb @ D)
    put(ml, [2, 4, 8, 10], D @ mb @ D)
    T = np.zeros((ne, 12, 12))
    for b in range(4):
        T[:, 3 * b:3 * b + 3, 3 * b:3 * b + 3] = R
    kg = np.einsum("eji,ejk,ekl->eil", T, kl, T)
    mg = np.einsum("eji,ejk,ekl->eil", T, ml, T)
    return kg, mg, rho * A * L


def _assemble(nodes, elements, props, lumped_nodes=(), lumped_mass=(), shear=True, named=None):
    """Assemble K, M (COO → CSR). props: dict of per-element arrays E, G, A, Iy, Iz, J, Asy, Asz, rho, w, h."""
    nodes = np.asarray(nodes, float)
    elements = np.asarray(elements, int).reshape(-1, 2)
    n = len(nodes)
    kg, mg, emass = _beam_matrices(nodes[elements[:, 0]], nodes[elements[:, 1]],
                                   props["E"], props["G"], props["A"], props["Iy"], props["Iz"],
                                   props["J"], props["Asy"], props["Asz"], props["rho"], shear)
    dofs = (elements[:, :, None] * 6 + np.arange(6)[None, None, :]).reshape(-1, 12)
    rows = np.repeat(dofs, 12, axis=1).ravel()
    cols = np.tile(dofs, (1, 12)).ravel()
    K = sp.coo_matrix((kg.ravel(), (rows, cols)), shape=(6 * n, 6 * n)).tocsr()
    M = sp.coo_matrix((mg.ravel(), (rows, cols)), shape=(6 * n, 6 * n))
    lumped_total = 0.0
    if len(lumped_nodes):
        ln = np.asarray(lumped_nodes, int)
        lm = np.asarray(lumped_mass, float)
        r = (ln[:, None] * 6 + np.arange(3)[None, :]).ravel()
        M = M + sp.coo_matrix((np.repeat(lm, 3), (r, r)), shape=M.shape)
        lumped_total = float(lm.sum())
    M = M.tocsr()
    # Symmetrise exactly: the transforms leave round-off asymmetry at the 1e-16 level.
    K = ((K + K.T) * 0.5).tocsr()
    M = ((M + M.T) * 0.5).tocsr()
    size = np.stack([props["w"], props["h"]], axis=1)
    return FEModel(nodes=nodes, elements=elements, K=K, M=M, named=dict(named or {}),
                   element_mass_kg=emass, element_size_m=size, lumped_mass_kg=lumped_total)


def _section_props(sec: BeamSection, E: float, nu: float, rho: float, count: int) -> dict:
    G = E / (2.0 * (1.0 + nu))
    vals = dict(E=E, G=G, A=sec.area, Iy=sec.iy, Iz=sec.iz, J=sec.j, Asy=sec.shear_area_y,
                Asz=sec.shear_area_z, rho=rho, w=sec.width_m, h=sec.height_m)
    return {k: np.full(count, v, float) for k, v in vals.items()}


def _check_material(E, nu, rho):
    _finite_positive("flex.E_pa", E)
    _finite_positive("flex.rho_kg_m3", rho)
    if not (isinstance(nu, (int, float)) and -1.0 < nu < 0.5):
        raise InputError("flex.nu", nu, "a Poisson ratio in (-1, 0.5)")


def build_beam(length: float, section: BeamSection, n_elem: int, E: float = 2.0e11,
               rho: float = 7850.0, nu: float = 0.3, shear: bool = True) -> FEModel:
    """Straight free beam along X from (0,0,0) to (length,0,0) with n_elem equal elements; ends named 'a', 'b'."""
    L = _finite_positive("flex.beam.length_m", length)
    if not isinstance(n_elem, (int, np.integer)) or n_elem < 1:
        raise InputError("flex.beam.n_elem", n_elem, "an integer >= 1")
    _check_material(E, nu, rho)
    nodes = np.zeros((n_elem + 1, 3))
    nodes[:, 0] = np.linspace(0.0, L, n_elem + 1)
    elements = np.stack([np.arange(n_elem), np.arange(1, n_elem + 1)], axis=1)
    props = _section_props(section, E, nu, rho, n_elem)
    return _assemble(nodes, elements, props, shear=shear, named={"a": 0, "b": n_elem})


def _closest_on_segment(p, a, b):
    d = b - a
    s = float(np.clip(np.dot(p - a, d) / np.dot(d, d), 0.0, 1.0))
    q = a + s * d
    return s, q, float(np.linalg.norm(p - q))


def build_frame(spec: FrameSpec) -> FEModel:
    """Mesh and assemble the driver-sled frame: side beams, cross members, posts to named points."""
    _check_material(spec.E_pa, spec.nu, spec.rho_kg_m3)
    h = _finite_positive("flex.element_size_m", spec.element_size_m)
    hw = _finite_positive("flex.half_width_m", spec.half_width_m)
    xb, xf, z = float(spec.x_back_m), float(spec.x_front_m), float(spec.z_m)
    if not (math.isfinite(xb) and math.isfinite(xf) and xf > xb):
        raise InputError("flex.x_front_m", spec.x_front_m, f"> x_back_m ({spec.x_back_m})")
    if not math.isfinite(z):
        raise InputError("flex.z_m", spec.z_m, "a finite height in m")
    for cx in spec.cross_x_m:
        if not (xb - 1e-12 <= float(cx) <= xf + 1e-12):
            raise InputError("flex.cross_x_m", cx, f"within [{xb}, {xf}] m")
    names = [p[0] for p in spec.points]
    if len(set(names)) != len(names):
        raise InputError("flex.points", names, "unique point names")
    pts = {}
    for name, xyz in spec.points:
        v = np.asarray(xyz, float)
        if v.shape != (3,) or not np.all(np.isfinite(v)):
            raise InputError(f"flex.points.{name}", xyz, "three finite coordinates in m")
        pts[name] = v
    for name, mass in spec.lumped:
        if name not in pts:
            raise InputError("flex.lumped", name, f"a named point, one of {sorted(pts)}")
        _finite_positive(f"flex.lumped.{name}", mass, allow_zero=True)

    # Members: (start, end, section) — side beams then cross members.
    members = [(np.array([xb, s * hw, z]), np.array([xf, s * hw, z]), spec.rail_section) for s in (1.0, -1.0)]
    members += [(np.array([cx, -hw, z]), np.array([cx, hw, z]), spec.cross_section) for cx in spec.cross_x_m]
    breaks = [[0.0, 1.0] for _ in members]
    for cx in spec.cross_x_m:
        for m in (0, 1):
            breaks[m].append((float(cx) - xb) / (xf - xb))
    posts = []  # (attach point on member, named point)
    for name, p in pts.items():
        best = min(((_closest_on_segment(p, a, b), i) for i, (a, b, _) in enumerate(members)),
                   key=lambda t: t[0][2])
        (s, q, dist), i = best
        if dist > _ON_MEMBER_TOL_M:
            # Points at the same place share one node and one post.
            if any(np.linalg.norm(p - other) <= _ON_MEMBER_TOL_M for _, other, _ in posts):
                continue
            posts.append((q, p, name))
        breaks[i].append(s)

    node_key: dict[tuple, int] = {}
    coords: list[np.ndarray] = []

    def node(p):
        key = tuple(np.round(p / _ON_MEMBER_TOL_M).astype(np.int64))
        if key not in node_key:
            node_key[key] = len(coords)
            coords.append(np.asarray(p, float))
        return node_key[key]

    elems, sections = [], []

    def mesh_line(a, b, params, section):
        params = np.unique(np.round(np.asarray(params), 12))
        for s0, s1 in zip(params[:-1], params[1:]):
            seg = (s1 - s0) * np.linalg.norm(b - a)
            n = max(1, int(math.ceil(seg / h - 1e-9)))
            ss = np.linspace(s0, s1, n + 1)
            ids = [node(a + t * (b - a)) for t in ss]
            for i0, i1 in zip(ids[:-1], ids[1:]):
                elems.append((i0, i1))
                sections.append(section)

    for (a, b, sec), br in zip(members, breaks):
        mesh_line(a, b, br, sec)
    for q, p, _ in posts:
        mesh_line(q, p, [0.0, 1.0], spec.post_section)
    named = {name: node(p) for name, p in pts.items()}
    nodes = np.array(coords)
    ne = len(elems)
    props = {k: np.empty(ne) for k in ("E", "G", "A", "Iy", "Iz", "J", "Asy", "Asz", "rho", "w", "h")}
    for i, sec in enumerate(sections):
        one = _section_props(sec, spec.E_pa, spec.nu, spec.rho_kg_m3, 1)
        for k in props:
            props[k][i] = one[k][0]
    lumped_nodes = [named[n] for n, _ in spec.lumped]
    lumped_mass = [float(m) for _, m in spec.lumped]
    return _assemble(nodes, np.array(elems), props, lumped_nodes, lumped_mass, spec.shear, named)


# --------------------------------------------------------------------------------------------
# External matrices
# --------------------------------------------------------------------------------------------

def _max_abs(A) -> float:
    return float(abs(A).max()) if A.nnz else 0.0


def _is_positive_definite(M: sp.csr_matrix) -> bool:
    n = M.shape[0]
    if n <= 3000:
        try:
            np.linalg.cholesky(M.toarray())
            return True
        except np.linalg.LinAlgError:
            return False
    lo = spla.eigsh(M, k=1, which="SA", return_eigenvectors=False, tol=1e-8, v0=np.ones(M.shape[0]))[0]
    hi = spla.eigsh(M, k=1, which="LA", return_eigenvectors=False, tol=1e-8, v0=np.ones(M.shape[0]))[0]
    return bool(lo > 1e-14 * hi)


def _validate_matrices(K, M, n_nodes: int, dof_per_node: int):
    if K.shape[0] != K.shape[1] or M.shape[0] != M.shape[1] or K.shape != M.shape \
            or K.shape[0] != dof_per_node * n_nodes:
        raise InputError("flex.external",
                         f"mismatched DOF counts: K {K.shape}, M {M.shape}, {n_nodes} nodes x {dof_per_node}",
                         f"square K and M of size {dof_per_node * n_nodes}")
    for fname, A in (("flex.stiffness_matrix", K), ("flex.mass_matrix", M)):
        if not np.all(np.isfinite(A.data)):
            raise InputError(fname, "non-finite entries", "finite values")
        scale = _max_abs(A)
        asym = _max_abs(A - A.T)
        if scale == 0 or asym > 1e-9 * scale:
            raise InputError(fname, f"not symmetric (max |A-Aᵀ|/max|A| = {asym / max(scale, 1e-300):.3g})",
                             "symmetric to 1e-9 relative")
    if not _is_positive_definite(M):
        raise InputError("flex.mass_matrix", "not positive definite", "a positive-definite mass matrix")


def load_external(k_path, m_path, nodes_path, named: dict[str, int] | None = None,
                  dof_per_node: int = 6) -> FEModel:
    """K, M from Matrix Market files and node coordinates (x, y, z in m per row, optional header) from CSV."""
    if dof_per_node not in (3, 6):
        raise InputError("flex.dof_per_node", dof_per_node, "3 (translations) or 6 (ux..rz)")
    K = sp.csr_matrix(scipy.io.mmread(str(k_path)), dtype=float)
    M = sp.csr_matrix(scipy.io.mmread(str(m_path)), dtype=float)
    try:
        nodes = np.loadtxt(nodes_path, delimiter=",", ndmin=2)
    except ValueError:
        nodes = np.loadtxt(nodes_path, delimiter=",", ndmin=2, skiprows=1)
    if nodes.shape[1] != 3 or not np.all(np.isfinite(nodes)):
        raise InputError("flex.external.nodes", f"shape {nodes.shape}", "rows of three finite x, y, z in m")
    _validate_matrices(K, M, len(nodes), dof_per_node)
    named = dict(named or {})
    for k, v in named.items():
        if not (isinstance(v, (int, np.integer)) and 0 <= v < len(nodes)):
            raise InputError(f"flex.external.named.{k}", v, f"a node index in [0, {len(nodes)})")
    K = ((K + K.T) * 0.5).tocsr()
    M = ((M + M.T) * 0.5).tocsr()
    return FEModel(nodes=nodes, elements=np.zeros((0, 2), int), K=K, M=M, named=named)


# --------------------------------------------------------------------------------------------
# Modes
# --------------------------------------------------------------------------------------------

def rigid_body_fields(fe: FEModel, about=(0.0, 0.0, 0.0)) -> np.ndarray:
    """(ndof, 6) small rigid-body displacement fields: translations x, y, z, then rotations about `about`."""
    dpn = fe.dof_per_node
    n = fe.n_nodes
    r = fe.nodes - np.asarray(about, float)
    R = np.zeros((n, dpn, 6))
    for a in range(3):
        R[:, a, a] = 1.0
        e = np.zeros(3)
        e[a] = 1.0
        R[:, 0:3, 3 + a] = np.cross(e, r)
        if dpn >= 6:
            R[:, 3 + a, 3 + a] = 1.0
    return R.reshape(n * dpn, 6)


def _rigid_properties(fe: FEModel):
    R = rigid_body_fields(fe)
    Mr = R.T @ (fe.M @ R)
    m = float(np.trace(Mr[:3, :3]) / 3.0)
    S = -Mr[:3, 3:] / m  # = skew(com) for the fields above
    com = 0.5 * np.array([S[2, 1] - S[1, 2], S[0, 2] - S[2, 0], S[1, 0] - S[0, 1]])
    JO = 0.5 * (Mr[3:, 3:] + Mr[3:, 3:].T)
    Jc = JO - m * (np.dot(com, com) * np.eye(3) - np.outer(com, com))
    return m, com, Jc


def adams_damping(freq_hz) -> np.ndarray:
    """Adams default modal damping ratio: 0.01 below 100 Hz, 0.1 below 1 kHz, 1.0 at and above."""
    f = np.asarray(freq_hz, float)
    if not np.all(np.isfinite(f)) or np.any(f < 0):
        raise InputError("flex.freq_hz", freq_hz, "finite frequencies >= 0 Hz")
    return np.where(f < 100.0, 0.01, np.where(f < 1000.0, 0.1, 1.0))


def _mirror_map(nodes: np.ndarray) -> np.ndarray:
    """Index of each node's mirror image y → −y (itself where there is none)."""
    tree = cKDTree(nodes)
    img = nodes * np.array([1.0, -1.0, 1.0])
    dist, idx = tree.query(img, distance_upper_bound=_ON_MEMBER_TOL_M * max(1.0, np.ptp(nodes)))
    own = np.arange(len(nodes))
    return np.where(np.isfinite(dist), idx, own)


def _classify(fe: FEModel, M: sp.csr_matrix, phi: np.ndarray):
    """Shape labels and (m, 4) kinetic-energy fractions in SHAPES order.

    Kinetic energy is split by DOF type with the diagonal of M as weights; translations are split
    into the parts equal and opposite at mirror nodes (y → −y): uz equal → vertical bending,
    uz opposite → torsion about X, ux equal → axial, ux opposite and all uy → lateral bending;
    rx → torsion, ry → vertical, rz → lateral.
    """
    dpn = fe.dof_per_node
    n = fe.n_nodes
    w = M.diagonal().reshape(n, dpn)
    u = phi.reshape(n, dpn, -1)
    mir = _mirror_map(fe.nodes)
    same = 0.5 * (u[:, :3] + u[mir, :3])
    opp = 0.5 * (u[:, :3] - u[mir, :3])
    # For mirrored pairs, u_p² + u_p'² = 2(same² + opp²): summing over all nodes keeps the split exact.
    es = np.einsum("nd,ndm->dm", w[:, :3], same ** 2)
    eo = np.einsum("nd,ndm->dm", w[:, :3], opp ** 2)
    e = np.zeros((4, phi.shape[1]))
    e[0] += es[2]
    e[1] += es[1] + eo[1] + eo[0]
    e[2] += eo[2]
    e[3] += es[0]
    if dpn >= 6:
        er = np.einsum("nd,ndm->dm", w[:, 3:6], u[:, 3:6] ** 2)
        e[2] += er[0]
        e[0] += er[1]
        e[1] += er[2]
    e = (e / np.maximum(e.sum(axis=0), 1e-300)).T
    return tuple(SHAPES[i] for i in np.argmax(e, axis=1)), e


@dataclass(frozen=True)
class ModalBasis:
    """Mean-axis modal basis of a free-free flexible body.

    freq_hz (m,) Hz; damping (m,) ratios; phi (ndof, m) mass-normalised (phiᵀMphi = I,
    phiᵀKphi = diag(omega²)) and M-orthogonal to the rigid-body fields; shape (m,) labels;
    total_mass_kg, com_m (3,) m, inertia_kg_m2 (3, 3) about the com in sled axes, all from M.
    shape_energy (m, 4) kinetic-energy fractions in SHAPES order; method 'free-free' or 'craig-bampton'.
    """

    fe: FEModel
    freq_hz: np.ndarray
    damping: np.ndarray
    phi: np.ndarray = field(repr=False)
    shape: tuple[str, ...]
    total_mass_kg: float
    com_m: np.ndarray
    inertia_kg_m2: np.ndarray = field(repr=False)
    shape_energy: np.ndarray | None = field(default=None, repr=False)
    method: str = "free-free"

    @property
    def omega(self) -> np.ndarray:
        """(m,) natural circular frequencies, rad/s."""
        return 2.0 * np.pi * self.freq_hz

    @property
    def n_modes(self) -> int:
        return int(self.phi.shape[1])

    def node_phi(self, name_or_index) -> np.ndarray:
        """(dof_per_node, m) mode-shape rows of one node: ux, uy, uz, rx, ry, rz."""
        i = self.fe.node_index(name_or_index)
        d = self.fe.dof_per_node
        return self.phi[i * d:(i + 1) * d, :]


def _resolve_damping(damping, freq_hz: np.ndarray) -> np.ndarray:
    if isinstance(damping, str):
        if damping != "adams":
            raise InputError("flex.damping", damping, "'adams', a ratio, or one ratio per mode")
        return adams_damping(freq_hz)
    if np.isscalar(damping):
        z = _finite_positive("flex.damping", damping, allow_zero=True)
        return np.full(len(freq_hz), z)
    z = np.asarray(damping, float).ravel()
    if len(z) != len(freq_hz):
        raise InputError("flex.damping", f"{len(z)} ratios", f"one per kept mode ({len(freq_hz)})")
    if not np.all(np.isfinite(z)) or np.any(z < 0):
        raise InputError("flex.damping", damping, "finite ratios >= 0")
    return z


def _shift(K, M) -> float:
    # A small negative shift keeps K − σM positive definite (K alone is singular free-free) and
    # sits well below the first elastic eigenvalue: 1e-6 of the typical element eigenvalue.
    dk, dm = K.diagonal(), M.diagonal()
    ok = (dk > 0) & (dm > 0)
    scale = float(np.median(dk[ok] / dm[ok])) if np.any(ok) else 1.0
    return -max(1e-6 * scale, 1e-3)


def _lowest_modes(K, M, k: int):
    """Lowest k eigenpairs of (K, M), ascending; dense when k is too close to the size for ARPACK."""
    n = K.shape[0]
    if k >= n - 1 or n <= 200:
        w, v = scipy.linalg.eigh(K.toarray(), M.toarray(), subset_by_index=[0, min(k, n) - 1])
        return w, v
    # fixed start vector: ARPACK starts from a random one, which breaks bit-for-bit determinism
    w, v = spla.eigsh(K, k=k, M=M, sigma=_shift(K, M), which="LM", v0=np.ones(K.shape[0]))
    order = np.argsort(w)
    return w[order], v[:, order]


def _clean_basis(fe: FEModel, vecs: np.ndarray, rigid_guess: np.ndarray, lam_ref: float):
    """M-orthogonalise vectors to the rigid space, then Rayleigh–Ritz so phiᵀMphi = I, phiᵀKphi = diag."""
    K, M = fe.K, fe.M
    R = rigid_body_fields(fe)
    MR = M @ R
    rq = np.einsum("ij,ij->j", R, K @ R) / np.einsum("ij,ij->j", R, MR)
    # Analytic rigid fields are exact for beam/solid DOF layouts; otherwise trust the eigensolver's.
    if not np.all(np.abs(rq) < _RIGID_REL * lam_ref):
        R = rigid_guess
        MR = M @ R
    coef = np.linalg.solve(R.T @ MR, MR.T @ vecs)
    v = vecs - R @ coef
    Kr = v.T @ (K @ v)
    Mr = v.T @ (M @ v)
    lam, N = scipy.linalg.eigh(0.5 * (Kr + Kr.T), 0.5 * (Mr + Mr.T))
    phi = v @ N
    # Deterministic sign: largest component positive.
    big = np.argmax(np.abs(phi), axis=0)
    phi *= np.sign(phi[big, np.arange(phi.shape[1])])[None, :]
    return lam, phi


def _split_rigid(lam: np.ndarray, where: str):
    """Number of rigid eigenvalues in an ascending list; must be exactly 6."""
    lam_abs = np.abs(lam)
    big = lam_abs > _RIGID_REL * lam_abs.max()
    if not np.any(big):
        raise InputError("flex.rigid_modes", f">= {len(lam)} near-zero modes",
                         "exactly 6 near-zero modes (a free, connected structure without mechanisms)")
    first = int(np.argmax(big))
    n_rigid = int(np.sum(lam_abs < _RIGID_REL * lam[first]))
    if n_rigid != 6:
        raise InputError("flex.rigid_modes", n_rigid,
                         "exactly 6 near-zero modes (a free, connected structure without mechanisms)")
    if np.any(lam[6:] <= 0):
        raise InputError("flex.stiffness_matrix", "negative eigenvalue", "positive semi-definite K")
    return 6


def solve_modes(fe: FEModel, n_modes: int | None = None, f_max_hz: float | None = None,
                damping="adams", craig_bampton: bool = False, interface: Sequence = ()) -> ModalBasis:
    """Free-free modes (shift-invert eigsh), rigid modes removed, mean-axis, mass-normalised.

    Free-free: keep the n_modes lowest elastic modes, or all up to f_max_hz (both: the lower count).
    Craig–Bampton: n_modes / f_max_hz select the fixed-interface normal modes; with the static
    constraint modes of the interface nodes' DOFs the basis is orthonormalised on the reduced
    problem, the 6 near-rigid modes are dropped and all the rest kept.
    """
    ndof = fe.K.shape[0]
    if n_modes is None and f_max_hz is None:
        raise InputError("flex.n_modes", None, "n_modes or f_max_hz (at least one)")
    if f_max_hz is not None:
        f_max_hz = _finite_positive("flex.f_max_hz", f_max_hz)
    if n_modes is not None:
        if not isinstance(n_modes, (int, np.integer)) or isinstance(n_modes, bool) \
                or n_modes < (0 if craig_bampton else 1):
            raise InputError("flex.n_modes", n_modes, "an integer >= 1")
        avail = ndof - 6 if not craig_bampton else ndof - len(_interface_dofs(fe, interface))
        if n_modes > avail:
            raise InputError("flex.n_modes", n_modes, f"<= {avail} (the model's available DOFs)")
    if craig_bampton:
        lam, phi = _craig_bampton(fe, n_modes, f_max_hz, interface)
        method = "craig-bampton"
    else:
        lam, phi = _free_free(fe, n_modes, f_max_hz)
        method = "free-free"
    freq = np.sqrt(lam) / (2 * np.pi)
    zeta = _resolve_damping(damping, freq)
    shape, energy = _classify(fe, fe.M, phi)
    m, com, J = _rigid_properties(fe)
    return ModalBasis(fe=fe, freq_hz=freq, damping=zeta, phi=phi, shape=shape, total_mass_kg=m,
                      com_m=com, inertia_kg_m2=J, shape_energy=energy, method=method)


def _free_free(fe: FEModel, n_modes, f_max_hz):
    ndof = fe.K.shape[0]
    want = n_modes if n_modes is not None else 20
    while True:
        k = min(want + 6 + 2, ndof)
        lam, vec = _lowest_modes(fe.K, fe.M, k)
        n_rigid = _split_rigid(lam, "flex.modes")
        lam_e = lam[n_rigid:]
        if f_max_hz is None or k >= ndof:
            break
        if np.sqrt(max(lam_e[-1], 0.0)) / (2 * np.pi) > f_max_hz or (n_modes is not None and k >= n_modes + 8):
            break
        want *= 2
    keep = len(lam_e) if n_modes is None else min(n_modes, len(lam_e))
    if f_max_hz is not None:
        keep = min(keep, int(np.sum(np.sqrt(lam_e) / (2 * np.pi) <= f_max_hz)))
    if keep < 1:
        raise InputError("flex.f_max_hz", f_max_hz,
                         f">= the first elastic frequency ({np.sqrt(lam_e[0]) / (2 * np.pi):.4g} Hz)")
    lam_c, phi = _clean_basis(fe, vec[:, n_rigid:n_rigid + keep], vec[:, :n_rigid], lam_e[0])
    return lam_c, phi


def _interface_dofs(fe: FEModel, interface: Sequence) -> np.ndarray:
    if not len(interface):
        raise InputError("flex.interface", tuple(interface), "at least one interface node for Craig–Bampton")
    d = fe.dof_per_node
    nodes = sorted({fe.node_index(p) for p in interface})
    return np.concatenate([np.arange(i * d, (i + 1) * d) for i in nodes])


def _craig_bampton(fe: FEModel, n_modes, f_max_hz, interface):
    K, M = fe.K, fe.M
    ndof = K.shape[0]
    b = _interface_dofs(fe, interface)
    i = np.setdiff1d(np.arange(ndof), b)
    Kii, Kib = K[i][:, i].tocsc(), K[i][:, b]
    Mii = M[i][:, i].tocsr()
    # Static constraint modes: unit displacement of each interface DOF, the rest free of load.
    lu = spla.splu(Kii)
    psi = -lu.solve(Kib.toarray())
    cols = [np.vstack([np.eye(len(b)), psi])]
    if n_modes is None or n_modes > 0:
        want = n_modes if n_modes is not None else 20
        while True:
            k = min(want, len(i))
            if k >= len(i) - 1 or len(i) <= 200:
                lam, v = scipy.linalg.eigh(Kii.toarray(), Mii.toarray(), subset_by_index=[0, k - 1])
            else:
                lam, v = spla.eigsh(Kii.tocsr(), k=k, M=Mii, sigma=_shift(Kii, Mii), which="LM",
                                   v0=np.ones(Kii.shape[0]))
                o = np.argsort(lam)
                lam, v = lam[o], v[:, o]
            f = np.sqrt(np.abs(lam)) / (2 * np.pi)
            if f_max_hz is None or f[-1] > f_max_hz or k >= len(i) - 1:
                break
            want *= 2
        keep = len(lam) if n_modes is None else min(n_modes, len(lam))
        if f_max_hz is not None:
            keep = min(keep, int(np.sum(f <= f_max_hz)))
        cols.append(np.vstack([np.zeros((len(b), keep)), v[:, :keep]]))
    Xp = np.hstack(cols)  # rows ordered (b, i)
    X = np.empty_like(Xp)
    X[b] = Xp[:len(b)]
    X[i] = Xp[len(b):]
    Kh = X.T @ (K @ X)
    Mh = X.T @ (M @ X)
    lam, N = scipy.linalg.eigh(0.5 * (Kh + Kh.T), 0.5 * (Mh + Mh.T))
    Y = X @ N
    n_rigid = _split_rigid(lam, "flex.craig_bampton")
    if Y.shape[1] <= n_rigid:
        raise InputError("flex.interface", tuple(interface), "enough interface DOFs or modes to leave an elastic mode")
    lam_c, phi = _clean_basis(fe, Y[:, n_rigid:], Y[:, :n_rigid], lam[n_rigid])
    return lam_c, phi


# --------------------------------------------------------------------------------------------
# Static checks
# --------------------------------------------------------------------------------------------

def _load_vector(fe: FEModel, loads: dict) -> np.ndarray:
    d = fe.dof_per_node
    f = np.zeros(fe.K.shape[0])
    for key, val in loads.items():
        i = fe.node_index(key)
        v = np.asarray(val, float).ravel()
        if v.shape[0] not in (3, d) or not np.all(np.isfinite(v)):
            raise InputError(f"flex.loads.{key}", val, f"3 forces [N] or {d} forces and moments [N, N·m]")
        f[i * d:i * d + len(v)] += v
    return f


def _fixed_dofs(fe: FEModel, fixed_nodes: Sequence, clamp: str) -> np.ndarray:
    if clamp not in ("all", "translation"):
        raise InputError("flex.clamp", clamp, "'all' or 'translation'")
    if not len(fixed_nodes):
        raise InputError("flex.fixed_nodes", tuple(fixed_nodes), "at least one support node")
    d = fe.dof_per_node
    per = d if clamp == "all" else 3
    nodes = sorted({fe.node_index(p) for p in fixed_nodes})
    return np.concatenate([np.arange(i * d, i * d + per) for i in nodes])


def static_deflection_direct(fe: FEModel, fixed_nodes: Sequence, loads: dict, clamp: str = "all") -> np.ndarray:
    """(ndof,) static displacement by a direct sparse solve; fixed nodes' DOFs (all, or translations) clamped."""
    f = _load_vector(fe, loads)
    fixed = _fixed_dofs(fe, fixed_nodes, clamp)
    free = np.setdiff1d(np.arange(fe.K.shape[0]), fixed)
    Kff = fe.K[free][:, free].tocsc()
    u = np.zeros_like(f)
    try:
        u[free] = spla.splu(Kff).solve(f[free])
    except RuntimeError:
        raise InputError("flex.fixed_nodes", tuple(fixed_nodes), "supports that remove all rigid-body motion") from None
    if not np.all(np.isfinite(u)):
        raise InputError("flex.fixed_nodes", tuple(fixed_nodes), "supports that remove all rigid-body motion")
    return u


def static_deflection_modal(basis: ModalBasis, fixed_nodes: Sequence, loads: dict, clamp: str = "all",
                            n_modes: int | None = None) -> np.ndarray:
    """(ndof,) the same supported static case solved in the modal basis.

    Method: the 6 rigid-body fields plus the first `n_modes` kept modes form a Ritz basis V with
    reduced stiffness diag(0, omega²) (phi is K- and M-orthogonal to the rigid fields); the support
    conditions V_s η = 0 are imposed exactly by a null-space basis Z of V_s (equivalent to Lagrange
    multipliers), and (Zᵀ K_r Z) ξ = Zᵀ Vᵀ f is solved; u = V Z ξ. Too few modes for the
    constraints gives u = 0 (the basis cannot move while held).
    """
    fe = basis.fe
    m = basis.n_modes if n_modes is None else int(n_modes)
    if not 0 <= m <= basis.n_modes:
        raise InputError("flex.n_modes", n_modes, f"in [0, {basis.n_modes}]")
    f = _load_vector(fe, loads)
    fixed = _fixed_dofs(fe, fixed_nodes, clamp)
    V = np.hstack([rigid_body_fields(fe), basis.phi[:, :m]])
    kr = np.concatenate([np.zeros(6), basis.omega[:m] ** 2])
    Z = scipy.linalg.null_space(V[fixed], rcond=1e-10)
    if Z.shape[1] == 0:
        return np.zeros_like(f)
    Kz = Z.T @ (kr[:, None] * Z)
    fz = Z.T @ (V.T @ f)
    w, U = np.linalg.eigh(0.5 * (Kz + Kz.T))
    if w[0] <= 1e-9 * max(w[-1], 1e-300):
        raise InputError("flex.fixed_nodes", tuple(fixed_nodes), "supports that remove all rigid-body motion")
    xi = U @ ((U.T @ fz) / w)
    return V @ (Z @ xi)


# --------------------------------------------------------------------------------------------
# Post-processing
# --------------------------------------------------------------------------------------------

def deformed_nodes(basis: ModalBasis, q: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """(n, 3) node positions in m for modal coordinates q (m,), deflection multiplied by `scale`."""
    q = np.asarray(q, float).ravel()
    if q.shape[0] != basis.n_modes:
        raise InputError("flex.q", f"{q.shape[0]} coordinates", f"{basis.n_modes} (one per mode)")
    d = basis.fe.dof_per_node
    u = (basis.phi @ q).reshape(-1, d)[:, :3]
    return basis.fe.nodes + scale * u


def strain_energy(basis: ModalBasis, q_hist: np.ndarray) -> np.ndarray:
    """(T,) elastic strain energy ½ Σ omega² q² in J per sample of q_hist (T, m) (or one (m,) sample)."""
    q = np.atleast_2d(np.asarray(q_hist, float))
    if q.shape[1] != basis.n_modes:
        raise InputError("flex.q_hist", f"shape {np.shape(q_hist)}", f"(T, {basis.n_modes})")
    return 0.5 * (q ** 2) @ (basis.omega ** 2)


def top_energy_instants(t, q_hist, k: int = 4, min_separation_s: float = 0.05,
                        basis: ModalBasis | None = None) -> np.ndarray:
    """Indices (ascending in time) of the k largest strain-energy samples, pairwise ≥ min_separation_s apart.

    t (T,) s. q_hist: (T, m) modal coordinates — energy strain_energy(basis, q_hist) when `basis`
    is given, else ½ Σ q² (coordinates already scaled by omega) — or (T,) energies in J.
    Greedy: highest first, skipping samples closer than min_separation_s to one already taken.
    """
    t = np.asarray(t, float).ravel()
    q = np.asarray(q_hist, float)
    if q.ndim == 1:
        energy = q
    elif basis is not None:
        energy = strain_energy(basis, q)
    else:
        energy = 0.5 * np.sum(q ** 2, axis=1)
    if energy.shape != t.shape:
        raise InputError("flex.q_hist", f"{energy.shape[0]} samples", f"{t.shape[0]} (one per time)")
    if not isinstance(k, (int, np.integer)) or k < 1:
        raise InputError("flex.k", k, "an integer >= 1")
    sep = _finite_positive("flex.min_separation_s", min_separation_s, allow_zero=True)
    chosen: list[int] = []
    for i in np.argsort(-energy, kind="stable"):
        if all(abs(t[i] - t[j]) >= sep for j in chosen):
            chosen.append(int(i))
            if len(chosen) == k:
                break
    return np.array(sorted(chosen, key=lambda j: t[j]), int)


def _frame_mesh(fe: FEModel, xyz: np.ndarray, radius: np.ndarray):
    import trimesh

    parts = []
    for (a, b), r in zip(fe.elements, radius):
        if np.linalg.norm(xyz[b] - xyz[a]) < 1e-9:
            continue
        parts.append(trimesh.creation.cylinder(radius=float(r), sections=8, segment=[xyz[a], xyz[b]]))
    if not parts:
        return trimesh.PointCloud(xyz)
    return trimesh.util.concatenate(parts)


def write_deformed_meshes(basis: ModalBasis, q_list, times, out_dir, scale: float) -> list[Path]:
    """PLY per instant (members as 8-sided cylinders along straight deformed elements, deflection × scale) plus one PNG.

    Returns the PLY paths followed by the PNG path.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from mpl_toolkits.mplot3d.art3d import Line3DCollection

    fe = basis.fe
    q_list = [np.asarray(q, float) for q in q_list]
    times = np.asarray(times, float).ravel()
    if len(q_list) != len(times) or not len(times):
        raise InputError("flex.times", f"{len(times)} times for {len(q_list)} states", "one time per q, at least one")
    scale = _finite_positive("flex.scale", scale)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    extent = float(np.ptp(fe.nodes, axis=0).max()) or 1.0
    if fe.element_size_m is not None and len(fe.element_size_m):
        radius = np.minimum(0.25 * fe.element_size_m.min(axis=1), 0.01 * extent)
    else:
        radius = np.full(len(fe.elements), 0.005 * extent)
    paths = []
    shapes = []
    for k, (q, t) in enumerate(zip(q_list, times)):
        xyz = deformed_nodes(basis, q, scale)
        shapes.append(xyz)
        p = out / f"deformed_{k:02d}_t{t:.4f}s.ply"
        _frame_mesh(fe, xyz, radius).export(p)
        paths.append(p)

    fig = Figure(figsize=(4.5 * len(times), 4.5))
    FigureCanvasAgg(fig)
    for k, (xyz, t) in enumerate(zip(shapes, times)):
        ax = fig.add_subplot(1, len(times), k + 1, projection="3d")
        if len(fe.elements):
            ax.add_collection3d(Line3DCollection(fe.nodes[fe.elements], colors="0.6", linewidths=1.0,
                                                 linestyles="--"))
            ax.add_collection3d(Line3DCollection(xyz[fe.elements], colors="tab:red", linewidths=1.6))
        else:
            ax.scatter(*fe.nodes.T, s=2, c="0.6")
            ax.scatter(*xyz.T, s=2, c="tab:red")
        allp = np.vstack([fe.nodes, xyz])
        lo, hi = allp.min(axis=0), allp.max(axis=0)
        c, half = 0.5 * (lo + hi), 0.5 * float((hi - lo).max()) or 1.0
        ax.set_xlim(c[0] - half, c[0] + half)
        ax.set_ylim(c[1] - half, c[1] + half)
        ax.set_zlim(c[2] - half, c[2] + half)
        ax.set_xlabel("X [m]")
        ax.set_ylabel("Y [m]")
        ax.set_zlabel("Z [m]")
        ax.set_title(f"t = {t:.4f} s")
    fig.suptitle(f"Driver sled: undeformed (grey dashed) and deformed (red), deflection x {scale:g}")
    png = out / "deformed_frames.png"
    fig.savefig(png, dpi=90)
    paths.append(png)
    return paths


def write_load_export(basis: ModalBasis, times, nodal_forces: dict, accel: np.ndarray, out_dir) -> dict:
    """Loads at the chosen instants: CSV (time, node, fx, fy, fz [N]) and an ANSYS APDL input file per instant.

    times (T,) s; nodal_forces: node name or index → (T, 3) forces [N] or (T, 6) forces and moments
    [N, N·m], sled axes; accel (T, 3) m/s². APDL convention: ACEL is the acceleration of the
    reference frame, and ANSYS applies the inertial loads −ρ·ACEL; so pass the sled's actual
    acceleration (a forward-accelerating sled has ax > 0), and to include gravity add +9.81 to az
    (ANSYS simulates gravity as an upward frame acceleration). Each file writes N for every node
    (APDL node number = index + 1), F per nonzero component, ACEL, and a static solve with inertia
    relief (IRLF,1) to absorb any residual imbalance. Returns {'csv': Path, 'apdl': [Path, ...]}.
    """
    fe = basis.fe
    times = np.asarray(times, float).ravel()
    T = len(times)
    accel = np.asarray(accel, float)
    if accel.shape == (3,) and T == 1:
        accel = accel[None, :]
    if accel.shape != (T, 3) or not np.all(np.isfinite(accel)):
        raise InputError("flex.export.accel", f"shape {accel.shape}", f"({T}, 3) finite m/s²")
    forces = {}
    for key, val in nodal_forces.items():
        idx = fe.node_index(key)
        v = np.asarray(val, float)
        if v.ndim == 1 and T == 1:
            v = v[None, :]
        if v.ndim != 2 or v.shape[0] != T or v.shape[1] not in (3, 6) or not np.all(np.isfinite(v)):
            raise InputError(f"flex.export.nodal_forces.{key}", f"shape {np.shape(val)}", f"({T}, 3) or ({T}, 6) finite")
        name = key if isinstance(key, str) else next((n for n, i in fe.named.items() if i == idx), str(idx))
        forces[idx] = (name, v)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    csv_path = out / "loads.csv"
    labels = ("FX", "FY", "FZ", "MX", "MY", "MZ")
    with open(csv_path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["time_s", "node", "fx_N", "fy_N", "fz_N", "mx_Nm", "my_Nm", "mz_Nm", "apdl_node"])
        for k, t in enumerate(times):
            for idx, (name, v) in forces.items():
                row = np.zeros(6)
                row[:v.shape[1]] = v[k]
                w.writerow([f"{t:.9g}", name] + [f"{x:.9g}" for x in row] + [idx + 1])
    apdl = []
    for k, t in enumerate(times):
        p = out / f"loads_{k:02d}_t{t:.4f}s.inp"
        lines = [f"! rocketsled_mb load export: t = {t:.9g} s, SI units (m, N, N*m, m/s^2), sled axes",
                 "! ACEL = frame acceleration; ANSYS applies inertia loads -rho*ACEL (gravity: +9.81 on z)",
                 "/PREP7"]
        lines += [f"N,{i + 1},{x:.9g},{y:.9g},{z:.9g}" for i, (x, y, z) in enumerate(fe.nodes)]
        lines += ["FINISH", "/SOLU", "ANTYPE,STATIC", "IRLF,1"]
        for idx, (name, v) in forces.items():
            for c, val in enumerate(v[k]):
                if val != 0.0:
                    lines.append(f"F,{idx + 1},{labels[c]},{val:.9g}   ! {name}")
        ax, ay, az = accel[k]
        lines += [f"ACEL,{ax:.9g},{ay:.9g},{az:.9g}", "SOLVE", "FINISH"]
        p.write_text("\n".join(lines) + "\n")
        apdl.append(p)
    return {"csv": csv_path, "apdl": apdl}
