"""The elastic-deformation revise method of the 000 paper, as readable numpy, and its impact curve.

Part 1 - the method's steps (SI units, vectorised over any array shape). They are the reference the
tests check the native plugin's "revise" block (csrc/sled.c, `revise_deformation` and the block in
`slider_forces`) against; the plugin evaluates them at `nodes` contact nodes per shoe:

1. theoretical additional deformation: the irregularity r intruding into the node's gap g above the
   rail's base level, δ_t = r - max(g, 0) (0 where the rail stays clear of the node);
2. impact velocity: v_i = |r'·v_x| + |v_z| (irregularity slope times forward speed, plus the node's
   vertical speed);
3. real deformation: δ_r = D(v_i) from the impact-velocity -> deformation curve D (linear through the
   origin below its first point, its last segment extended above its last point);
4. revised deformation: δ = min(δ_t, δ_r) ("the impact speed is not enough to trigger the theoretical
   deformation"), or δ_t unrevised for comparison (mode "theoretical");
5. node force: F_n = max(0, k_n·δ + c_n·(r'·v_x - v_z)) where δ > 0, with the Adams contact friction
   F_x = -μ(v_x)·F_n; k_n, c_n are the whole-sled values shared by 4 shoes x `nodes` nodes.

Part 2 - `make_curve`: the impact-velocity -> deformation curve made the way the paper did: impact
runs of an elastic steel slipper block dropped on the rigid rail top at several vertical speeds, with
a 2D finite-element model (bilinear quads, plane strain or plane stress, lumped mass, explicit central
differences, rigid frictionless kinematic contact at the bottom). The impact stroke (the paper: "the
averaged displacement of the top and bottom surface") is taken as the surface-averaged displacement
of the bottom face minus that of the top face, i.e. the shortening of the block's mean height, at
its maximum during the contact.

Closed form (`bar_stroke`): a 1D elastic bar of length H (wave speed c = √(E/ρ)) hitting a rigid
wall at speed v. The wall stops the bottom face (u_b = 0); a compression wave of strain v/c runs up
and, at t = H/c, reaches the top, which until then moved on at v: the bar is then at rest, uniformly
strained by v/c, and the stroke u_b - u_t = ∫ε dz = v·H/c is at its maximum (energy: ½ρAHv² =
½EAHε²). The unloading wave brings the stroke back to 0 at t = 2H/c when the bar leaves the wall at
+v, unstrained. With ν = 0 the 2D model under a uniform bottom contact moves as that bar exactly, so
the test checks the FE against v·H/c (tests/test_revise.py).
"""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rocketsled_mb.contact import friction_coefficient

SHOES_PER_SLED = 4      # the whole-sled stiffness and damping are shared by 4 shoes x nodes (000 paper)

# the 000 paper's steel (Table 1)
STEEL_E_PA = 2.0e11
STEEL_NU = 0.3
STEEL_RHO = 7850.0


# ------------------------------------------------------------------------------------------------
# 1. the method's steps
# ------------------------------------------------------------------------------------------------

def per_node(whole_sled_value: float, nodes: int) -> float:
    """Stiffness or damping of one contact node: the whole-sled value / (4 shoes x nodes)."""
    return float(whole_sled_value) / (SHOES_PER_SLED * int(nodes))


def theoretical_deformation(gap, irregularity) -> np.ndarray:
    """δ_t = r - max(g, 0), 0 where that is <= 0 [m].

    gap: the node's height above the rail's base level [m] (negative: the shoe presses into the base
    level through the IMPACT contact; counted as 0); irregularity: the rail's irregularity r at the
    node [m] (above the base level positive).
    """
    g = np.asarray(gap, dtype=float)
    r = np.asarray(irregularity, dtype=float)
    theo = r - np.maximum(g, 0.0)
    return np.where(theo > 0.0, theo, 0.0)


def impact_velocity(slope, forward_speed, vertical_speed) -> np.ndarray:
    """v_i = |r'·v_x| + |v_z| [m/s]: the irregularity's slope times the node's forward speed, plus its vertical speed."""
    return np.abs(np.asarray(slope, float) * np.asarray(forward_speed, float)) + np.abs(np.asarray(vertical_speed, float))


def real_deformation(impact_speed, curve_velocity, curve_deformation) -> np.ndarray:
    """δ_r = D(v_i) from the impact-velocity -> deformation curve [m].

    Piecewise linear through the curve's points; below the first point linear through the origin
    (D(0) = 0), above the last point the last segment extended (the plugin's rule).
    """
    v = np.asarray(impact_speed, dtype=float)
    cv = np.asarray(curve_velocity, dtype=float)
    cd = np.asarray(curve_deformation, dtype=float)
    if cv.ndim != 1 or cv.size < 2 or cv.shape != cd.shape or not np.all(np.diff(cv) > 0):
        raise ValueError("the curve needs >= 2 points with strictly increasing velocities")
    inside = np.interp(v, cv, cd)
    below = cd[0] * (v / cv[0] if cv[0] > 0 else np.ones_like(v))
    slope_last = (cd[-1] - cd[-2]) / (cv[-1] - cv[-2])
    above = cd[-1] + slope_last * (v - cv[-1])
    return np.where(v <= cv[0], below, np.where(v >= cv[-1], above, inside))


def revised_deformation(theoretical, real, mode: str = "revised") -> np.ndarray:
    """δ = min(δ_t, δ_r) where δ_t > 0, else 0 ("revised"); δ_t itself ("theoretical")."""
    t = np.asarray(theoretical, dtype=float)
    if mode == "theoretical":
        return np.where(t > 0.0, t, 0.0)
    if mode != "revised":
        raise ValueError(f"mode={mode!r}: 'revised' or 'theoretical'")
    return np.where(t > 0.0, np.minimum(t, np.asarray(real, dtype=float)), 0.0)


def deformation(gap, irregularity, slope, forward_speed, vertical_speed, curve_velocity, curve_deformation,
                mode: str = "revised") -> np.ndarray:
    """Steps 1-4 at once: the revised (or theoretical) additional deformation of contact nodes [m]."""
    theo = theoretical_deformation(gap, irregularity)
    real = real_deformation(impact_velocity(slope, forward_speed, vertical_speed), curve_velocity, curve_deformation)
    return revised_deformation(theo, real, mode)


def node_force(delta, slope, forward_speed, vertical_speed, k_node, c_node) -> np.ndarray:
    """Normal force of contact nodes [N]: max(0, k_n·δ + c_n·(r'·v_x - v_z)) where δ > 0, else 0.

    r'·v_x - v_z is the rate at which the irregularity intrudes into the node (the additional impact
    velocity); the force pushes the shoe up (+z).
    """
    d = np.asarray(delta, dtype=float)
    rate = np.asarray(slope, float) * np.asarray(forward_speed, float) - np.asarray(vertical_speed, float)
    f = k_node * d + c_node * rate
    return np.where((d > 0.0) & (f > 0.0), f, 0.0)


def node_friction(normal, forward_speed, mu_static, mu_dynamic, v_stiction, v_friction) -> np.ndarray:
    """Friction of contact nodes along x [N]: -μ(v_x)·F_n (the Adams contact friction of the IMPACT contact)."""
    return -friction_coefficient(forward_speed, mu_static, mu_dynamic, v_stiction, v_friction) * np.asarray(normal, float)


def node_fractions(nodes: int) -> np.ndarray:
    """Node places along a shoe, as fractions from the rear edge to the front edge: (i + ½)/nodes (cell centres)."""
    return (np.arange(int(nodes)) + 0.5) / int(nodes)


@dataclass(frozen=True)
class ShoeRevise:
    """The revise method on one shoe: totals and per-node values."""
    normal: float              # Σ node normal forces [N] (the plugin's `revise_force`)
    friction: float            # Σ node friction forces [N]
    deformation_max: float     # largest δ of a force-carrying node [m] (the plugin's `revise_deformation`)
    force: np.ndarray          # (3,) total world force [N]
    delta: np.ndarray          # (nodes,) revised deformation [m]
    f_node: np.ndarray         # (nodes,) node normal forces [N]


def shoe_revise(rear, front, v_rear, v_front, base_z, irregularity_at, nodes, k_node, c_node, curve_velocity,
                curve_deformation, mode="revised", friction=(0.5, 0.3, 0.1, 1.0)) -> ShoeRevise:
    """The method on one shoe from its two bottom edge points (world positions and velocities).

    Nodes are evenly spaced between the rear and front edge points at node_fractions(nodes); on a
    rigid shoe their positions and velocities are the same affine combination of the edge points'.
    irregularity_at(x) -> (r, r') is the rail's irregularity above its base level and its slope at
    track positions x (arrays); base_z the base level [m]: a number, or base_z(x) -> heights;
    friction = (μs, μd, vs, vd).
    """
    w = node_fractions(nodes)[:, None]
    rear, front = np.asarray(rear, float), np.asarray(front, float)
    v_rear, v_front = np.asarray(v_rear, float), np.asarray(v_front, float)
    p = rear + (front - rear) * w
    v = v_rear + (v_front - v_rear) * w
    r, dr = irregularity_at(p[:, 0])
    zb = base_z(p[:, 0]) if callable(base_z) else base_z
    delta = deformation(p[:, 2] - zb, r, dr, v[:, 0], v[:, 2], curve_velocity, curve_deformation, mode)
    fn = node_force(delta, dr, v[:, 0], v[:, 2], k_node, c_node)
    fx = node_friction(fn, v[:, 0], *friction)
    carrying = fn > 0
    return ShoeRevise(normal=float(fn.sum()), friction=float(fx.sum()),
                      deformation_max=float(delta[carrying].max()) if carrying.any() else 0.0,
                      force=np.array([fx.sum(), 0.0, fn.sum()]), delta=delta, f_node=fn)


# ------------------------------------------------------------------------------------------------
# 2. the impact-velocity -> deformation curve: an elastic block dropped on a rigid rail top (2D FE)
# ------------------------------------------------------------------------------------------------

def wave_speed(E: float = STEEL_E_PA, rho: float = STEEL_RHO) -> float:
    """Bar wave speed c = √(E/ρ) [m/s]."""
    return math.sqrt(E / rho)


def bar_stroke(v, height, E: float = STEEL_E_PA, rho: float = STEEL_RHO):
    """Closed form: peak stroke v·H/c of a 1D elastic bar of length H hitting a rigid wall at v (module docstring)."""
    return np.asarray(v, dtype=float) * height / wave_speed(E, rho)


def _elasticity(E, nu, plane):
    if plane == "strain":
        f = E / ((1 + nu) * (1 - 2 * nu))
        return f * np.array([[1 - nu, nu, 0], [nu, 1 - nu, 0], [0, 0, 0.5 * (1 - 2 * nu)]])
    if plane == "stress":
        f = E / (1 - nu * nu)
        return f * np.array([[1, nu, 0], [nu, 1, 0], [0, 0, 0.5 * (1 - nu)]])
    raise ValueError(f"plane={plane!r}: 'strain' or 'stress'")


def _quad_stiffness(hx, hz, D, thickness):
    """8x8 stiffness of a hx x hz bilinear rectangle (2x2 Gauss), dofs (x0 z0 x1 z1 x2 z2 x3 z3), nodes CCW from (0,0)."""
    g = 1 / math.sqrt(3)
    xi_n = np.array([-1, 1, 1, -1])
    et_n = np.array([-1, -1, 1, 1])
    K = np.zeros((8, 8))
    for xi in (-g, g):
        for et in (-g, g):
            dN_dxi = 0.25 * xi_n * (1 + et * et_n)
            dN_det = 0.25 * et_n * (1 + xi * xi_n)
            dN_dx, dN_dz = dN_dxi * 2 / hx, dN_det * 2 / hz
            B = np.zeros((3, 8))
            B[0, 0::2] = dN_dx
            B[1, 1::2] = dN_dz
            B[2, 0::2] = dN_dz
            B[2, 1::2] = dN_dx
            K += B.T @ D @ B * (hx * hz / 4) * thickness
    return K


@dataclass
class ImpactResult:
    """One impact run of the block FE."""
    velocity: float            # impact speed [m/s]
    stroke: float              # peak stroke: bottom minus top surface-averaged displacement [m]
    t_peak: float              # time of the peak [s] after first contact
    t_contact: float           # contact duration [s] (last bottom node off the wall), nan if still in contact
    time: np.ndarray           # [s]
    stroke_history: np.ndarray  # [m]
    dt: float                  # time step [s]


class BlockFE:
    """2D elastic block (length L along x, height H along z, width W out of plane) on a rigid wall at z = 0.

    Bilinear quads on a uniform nx x nz mesh, plane strain or plane stress, lumped (row-sum) mass;
    explicit central differences at 0.9 of the stable step (2/ω_max of the lumped system); the
    bottom nodes meet the wall by a frictionless kinematic contact (a node below the wall is put back
    on it with zero normal velocity; it leaves when the block pulls it up; that clamp loses the kinetic
    energy of the bottom nodes' half-row, so the stroke converges from below as O(1/nz): -1.1 % at
    nz = 40, -0.7 % at nz = 80 against the bar's closed form). Gravity is left out (its
    static compression, ρgH²/2E ≈ 2e-9 m for a 0.1 m steel block, is below the strokes here).
    top_mass [kg] adds a mass spread over the top face (the share of a sled behind the slipper; 0 is
    the bare block the paper dropped).
    """

    def __init__(self, length, height, width, E=STEEL_E_PA, nu=STEEL_NU, rho=STEEL_RHO, nx=120, nz=40,
                 plane="strain", top_mass=0.0, courant=0.9):
        from scipy import sparse
        from scipy.sparse.linalg import eigsh
        self.L, self.H, self.W, self.E, self.nu, self.rho = float(length), float(height), float(width), E, nu, rho
        self.nx, self.nz, self.plane = int(nx), int(nz), plane
        hx, hz = self.L / nx, self.H / nz
        nnx = nx + 1
        self.nn = nnx * (nz + 1)
        Ke = _quad_stiffness(hx, hz, _elasticity(E, nu, plane), self.W)
        ii, jj = np.meshgrid(np.arange(nx), np.arange(nz), indexing="xy")
        n0 = (jj * nnx + ii).ravel()
        conn = np.stack([n0, n0 + 1, n0 + 1 + nnx, n0 + nnx], axis=1)           # CCW
        dofs = np.stack([2 * conn, 2 * conn + 1], axis=2).reshape(-1, 8)
        rows = np.repeat(dofs, 8, axis=1).ravel()
        cols = np.tile(dofs, (1, 8)).ravel()
        self.K = sparse.csr_matrix((np.tile(Ke.ravel(), len(dofs)), (rows, cols)), shape=(2 * self.nn, 2 * self.nn))
        m_node = np.zeros(self.nn)
        np.add.at(m_node, conn.ravel(), rho * self.W * hx * hz / 4)
        # surface weights of the top and bottom faces (trapezoid rule = the bilinear shape functions' average)
        wface = np.full(nnx, 1.0)
        wface[[0, -1]] = 0.5
        self.wface = wface / wface.sum()
        self.bottom = np.arange(nnx)
        self.top = nz * nnx + np.arange(nnx)
        m_node[self.top] += float(top_mass) * self.wface
        self.mass = np.repeat(m_node, 2)
        inv_sqrt_m = 1 / np.sqrt(self.mass)
        A = sparse.diags(inv_sqrt_m) @ self.K @ sparse.diags(inv_sqrt_m)
        w2 = float(eigsh(A, k=1, which="LA", return_eigenvectors=False, tol=1e-6)[0])
        self.omega_max = math.sqrt(w2)
        self.dt = courant * 2.0 / self.omega_max

    def impact(self, v: float, t_end: float | None = None, max_steps: int = 200000) -> ImpactResult:
        """Drop at speed v [m/s] (downward), starting at first contact; runs until the block has left the wall
        (and at least 2.5·H/c) or t_end."""
        v = float(v)
        c = wave_speed(self.E, self.rho)
        t_min = 2.5 * self.H / c
        n_dof = 2 * self.nn
        u = np.zeros(n_dof)
        vel = np.zeros(n_dof)
        vel[1::2] = -v
        bz, tz = 2 * self.bottom + 1, 2 * self.top + 1     # vertical dofs of the bottom and top faces
        inv_m = 1 / self.mass
        dt = self.dt
        hist_t, hist_s = [0.0], [0.0]
        in_contact, left_at = True, math.nan
        n = 0
        while n < max_steps:
            a = -(self.K @ u) * inv_m
            vel += dt * a
            u += dt * vel
            below = u[bz] < 0.0
            u[bz[below]] = 0.0
            vel[bz[below]] = 0.0
            n += 1
            t = n * dt
            s = float(self.wface @ u[bz] - self.wface @ u[tz])   # shortening of the mean height
            hist_t.append(t)
            hist_s.append(s)
            touching = bool(np.any(u[bz] <= 0.0))
            if in_contact and not touching:
                in_contact, left_at = False, t
            if t_end is not None and t >= t_end:
                break
            if t_end is None and not in_contact and t >= t_min and t >= left_at + 0.25 * self.H / c:
                break
        ts, ss = np.asarray(hist_t), np.asarray(hist_s)
        phase = ts <= (left_at if math.isfinite(left_at) else ts[-1])
        k = int(np.argmax(np.where(phase, ss, -np.inf)))
        return ImpactResult(velocity=v, stroke=float(ss[k]), t_peak=float(ts[k]), t_contact=left_at,
                            time=ts, stroke_history=ss, dt=dt)


def slipper_block(s) -> dict:
    """Block size of a scenario's slipper: length, height, width [m]."""
    return {"length": s.slipper.length, "height": s.slipper.height, "width": s.slipper.width}


DEFAULT_SPEEDS = (0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0)


def make_curve(speeds_mps=DEFAULT_SPEEDS, out_csv=None, length=0.30, height=0.10, width=0.12, E=STEEL_E_PA,
               nu=STEEL_NU, rho=STEEL_RHO, nx=120, nz=40, plane="strain", top_mass=0.0, png=None,
               histories_at=(0.05,)) -> dict:
    """The impact-velocity -> deformation curve of a slipper block (the 000 paper's recipe, module docstring).

    One FE impact run per speed [m/s]; writes CSV `velocity_mps,deformation_m` (with a `#` comment
    line describing the run) to out_csv and, if png is given (default: out_csv with .png), a plot of
    the curve with the closed-form bar line v·H/c and the stroke histories at `histories_at` speeds.
    Returns {"velocity_mps", "deformation_m", "closed_form_m", "ratio_to_bar", "t_peak_s", "t_contact_s",
    "dt_s", "files"}.
    """
    speeds = np.asarray(sorted(float(v) for v in speeds_mps))
    if speeds.size < 2 or np.any(speeds <= 0) or np.any(np.diff(speeds) <= 0):
        raise ValueError("speeds: >= 2 distinct positive impact speeds in m/s")
    fe = BlockFE(length, height, width, E=E, nu=nu, rho=rho, nx=nx, nz=nz, plane=plane, top_mass=top_mass)
    runs = [fe.impact(v) for v in speeds]
    extra = [fe.impact(v) for v in histories_at if not np.any(np.isclose(speeds, v))]
    dfm = np.array([r.stroke for r in runs])
    bar = bar_stroke(speeds, height, E, rho)
    out = {"velocity_mps": speeds, "deformation_m": dfm, "closed_form_m": bar, "ratio_to_bar": dfm / bar,
           "t_peak_s": np.array([r.t_peak for r in runs]), "t_contact_s": np.array([r.t_contact for r in runs]),
           "dt_s": fe.dt, "bar_time_s": height / wave_speed(E, rho), "files": {}}
    if out_csv is not None:
        out_csv = Path(out_csv)
        out_csv.parent.mkdir(parents=True, exist_ok=True)
        with out_csv.open("w", newline="") as f:
            f.write(f"# revise curve (000 paper): steel block {length:g} x {height:g} x {width:g} m (L x H x W), "
                    f"E {E:g} Pa, nu {nu:g}, rho {rho:g} kg/m^3, top mass {top_mass:g} kg, dropped on a rigid rail top; "
                    f"2D plane-{plane} FE {nx}x{nz} quads, dt {fe.dt:.3e} s; stroke = bottom minus top "
                    f"surface-averaged displacement at maximum compression (rocketsled_mb.revise.make_curve)\n")
            w = csv.writer(f)
            w.writerow(["velocity_mps", "deformation_m"])
            for v, d in zip(speeds, dfm):
                w.writerow([f"{v:.6g}", f"{d:.6e}"])
        out["files"]["csv"] = str(out_csv)
        if png is None:
            png = out_csv.with_suffix(".png")
    if png is not None:
        out["files"]["png"] = _plot_curve(out, runs + extra, histories_at, Path(png),
                                          f"steel block {length:g} x {height:g} x {width:g} m, plane {plane}, "
                                          f"{nx}x{nz} quads")
    return out


def _plot_curve(curve, runs, histories_at, path: Path, title: str) -> str:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(12, 4.8))
    v, d = curve["velocity_mps"], curve["deformation_m"]
    a1.loglog(v * 1e3, d * 1e6, "o-", label="FE: peak stroke (bottom - top averaged displacement)")
    a1.loglog(v * 1e3, curve["closed_form_m"] * 1e6, "k--", lw=1, label="1D bar closed form v·H/c")
    a1.set_xlabel("impact velocity [mm/s]")
    a1.set_ylabel("deformation [µm]")
    a1.set_title("impact velocity → deformation curve", fontsize=10)
    a1.grid(True, which="both", alpha=0.3)
    a1.legend(fontsize=8)
    for r in runs:
        if any(np.isclose(r.velocity, h) for h in histories_at):
            a2.plot(r.time * 1e6, r.stroke_history * 1e6, label=f"FE, v = {r.velocity * 1e3:g} mm/s")
            tb = curve["bar_time_s"]
            t = r.time
            a2.plot(t * 1e6, r.velocity * np.clip(np.minimum(t, 2 * tb - t), 0, None) * 1e6, "k--", lw=1,
                    label="1D bar closed form v·min(t, 2H/c - t)")
    a2.set_xlabel("time after first contact [µs]")
    a2.set_ylabel("stroke [µm]")
    a2.set_title("vertical impact response (stroke history)", fontsize=10)
    a2.grid(True, alpha=0.3)
    a2.legend(fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)


# ------------------------------------------------------------------------------------------------
# 3. a steady-speed probe of the method's speed dependence
# ------------------------------------------------------------------------------------------------

def run_at_speed(s, speed_mps: float, duration: float, modal_basis=None):
    """Run scenario `s` with both sleds starting at `speed_mps` forward (from the rest state) for `duration` [s].

    A probe of the speed dependence (the 000 paper: the revision matters at low speed): thrust and drag
    act from t = 0 and the start is a step in speed, so judge the second half of the record. Put the
    irregularity's fade-in (track.fade_in) short enough that the sled meets it within the run.
    Returns the RunResult.
    """
    from rocketsled_mb import model as mdl
    from rocketsled_mb.simulate import Simulation

    sim = Simulation(s, modal_basis=modal_basis)
    rest = sim.reset

    def reset():
        rest()
        for sled in mdl.SLEDS:
            sim.data.qvel[sim.model.joint(f"{sled}/free").dofadr[0]] += float(speed_mps)

    sim.reset = reset
    return sim.run(duration=duration, progress=False)
