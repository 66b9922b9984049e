"""Run plots (PNG): reference accelerometer, motion, slipper forces, SRS and PSD.

Figures are drawn on matplotlib's Agg canvas directly (no pyplot, no global backend state), so a
headless run and an interactive session in the same process do not disturb each other. Raw traces
are thinned for drawing only (a min/max envelope per bin keeps every peak visible); filters,
peaks, SRS and PSD are always computed from the full-rate data.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from rocketsled_mb import model as mdl, signals

AXES = ("vertical", "lateral", "longitudinal")
SLIPPER_FORCES = ("normal_top", "normal_hook", "normal_side")
PLOT_CFC = 60            # the class of the reported peaks (report.REPORT_FILTER_CFC)
SRS_Q = 10.0
SRS_FMIN_HZ = 10.0
SRS_PER_OCTAVE = 12      # 1/12-octave natural frequencies
MAX_PLOT_POINTS = 5000   # per trace, after envelope thinning
DPI = 110


def _figure(nrows, ncols, size, **kw):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    fig = Figure(figsize=size, dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    axs = fig.subplots(nrows, ncols, squeeze=False, **kw)
    return fig, axs


def _save(fig, path: Path) -> str:
    tmp = path.with_name(path.stem + ".tmp" + path.suffix)
    fig.savefig(tmp, format="png")
    tmp.replace(path)
    return str(path)


def envelope(t: np.ndarray, x: np.ndarray, max_points: int = MAX_PLOT_POINTS):
    """(t, x) thinned for drawing: per bin the min and the max sample, in time order.

    Records of at most max_points samples come back unchanged. Every local extreme that decides
    how a trace looks (peaks included) survives; the data themselves are never thinned.
    """
    n = x.size
    if n <= max_points:
        return t, x
    b = int(math.ceil(n / (max_points // 2)))
    m = n // b
    xb = x[: m * b].reshape(m, b)
    i_lo = np.argmin(xb, axis=1) + np.arange(m) * b
    i_hi = np.argmax(xb, axis=1) + np.arange(m) * b
    idx = np.sort(np.concatenate([i_lo, i_hi, np.arange(m * b, n)]))
    return t[idx], x[idx]


def _finite_len(*arrays) -> int:
    """Samples before the first non-finite one in any of the arrays (a diverged run's tail)."""
    n = min(a.size for a in arrays)
    for a in arrays:
        bad = np.flatnonzero(~np.isfinite(a[:n]))
        if bad.size:
            n = int(bad[0])
    return n


def _title(s, what: str, result) -> str:
    t = f"{s.name}: {what}"
    if result.partial:
        t += f"\n(partial run: {result.error})"
    return t


def _note(ax, text: str) -> None:
    ax.text(0.5, 0.5, text, transform=ax.transAxes, ha="center", va="center", color="0.4")


def _can_filter(fs: float, n: int, cfc: float) -> bool:
    return n >= 2 and fs >= signals.CFC_MIN_FS_RATIO * cfc


def plot_accelerometer(result, path: Path, name: str | None = None) -> str:
    """Vertical, lateral, longitudinal acceleration [g] of one accelerometer: raw and CFC60."""
    s = result.scenario
    name = name or s.reference_accelerometer
    fs = s.run.output_rate
    t_all = result.time
    fig, axs = _figure(3, 1, (10, 8), sharex=True)
    for ax, axis in zip(axs[:, 0], AXES):
        x_all = result.channels[f"accel.{name}.{axis}"].data
        n = _finite_len(t_all, x_all)
        t, x = t_all[:n], x_all[:n]
        if n == 0:
            _note(ax, "no finite samples")
        else:
            ax.plot(*envelope(t, x), color="0.7", lw=0.6, label="raw")
            if _can_filter(fs, n, PLOT_CFC):
                y = signals.cfc_filter(x, fs, PLOT_CFC)
                ax.plot(*envelope(t, y), color="C0", lw=1.2, label=f"CFC{PLOT_CFC}")
                i = int(np.argmax(np.abs(y)))
                ax.plot(t[i], y[i], "o", color="C3", ms=6, label=f"CFC{PLOT_CFC} peak")
                ax.annotate(f"{y[i]:+.2f} g at {t[i]:.4f} s", (t[i], y[i]), xytext=(8, 8),
                            textcoords="offset points", color="C3", fontsize=9,
                            bbox=dict(boxstyle="round", fc="white", ec="C3", alpha=0.85))
                # keep the filtered trace readable: raw contact spikes may run to hundreds of g
                lo, hi = float(np.min(y)), float(np.max(y))
                pad = 0.25 * max(hi - lo, 0.5)
                rlo, rhi = float(np.min(x)), float(np.max(x))
                ax.set_ylim(max(rlo, lo - pad) - 0.05 * pad, min(rhi, hi + pad) + 0.05 * pad)
            else:
                _note(ax, f"record too short or fs = {fs:g} Hz too low for CFC{PLOT_CFC}")
            ax.legend(loc="upper left", fontsize=8)
        ax.set_ylabel(f"{axis} [g]")
        ax.grid(True, alpha=0.3)
    axs[-1, 0].set_xlabel("time [s]")
    fig.suptitle(_title(s, f"accelerometer '{name}' (sled frame, gravity removed; "
                           f"raw clipped to the CFC{PLOT_CFC} range)", result))
    return _save(fig, path)


def plot_motion(result, path: Path) -> str:
    """Speed [m/s] and track position [m] of both sleds vs time."""
    s = result.scenario
    t = result.time
    fig, axs = _figure(2, 1, (10, 6), sharex=True)
    for sled in mdl.SLEDS:
        v = result.channels[f"{sled}.speed"].data
        x = result.channels[f"{sled}.x"].data
        axs[0, 0].plot(*envelope(t, v), lw=1.2, label=sled)
        axs[1, 0].plot(*envelope(t, x), lw=1.2, label=sled)
    axs[0, 0].set_ylabel("speed [m/s]")
    axs[1, 0].set_ylabel("position x [m]")
    axs[1, 0].set_xlabel("time [s]")
    for ax in axs[:, 0]:
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper left", fontsize=8)
    fig.suptitle(_title(s, "speed and track position (sled frame origins)", result))
    return _save(fig, path)


def plot_slipper_forces(result, path: Path) -> str:
    """Top, hook and side normal forces [kN] of the 8 slippers (rows: sled, columns: corner)."""
    s = result.scenario
    t = result.time
    fig, axs = _figure(len(mdl.SLEDS), len(mdl.CORNERS), (14, 6.5), sharex=True, sharey=True)
    for r, sled in enumerate(mdl.SLEDS):
        for c, corner in enumerate(mdl.CORNERS):
            ax = axs[r, c]
            for k, f in enumerate(SLIPPER_FORCES):
                data = result.channels[f"{sled}/slider_{corner}.{f}"].data / 1e3
                ax.plot(*envelope(t, data), lw=0.8, color=f"C{k}", label=f.replace("normal_", ""))
            ax.set_title(f"{sled}/slider_{corner}", fontsize=10)
            ax.grid(True, alpha=0.3)
            if c == 0:
                ax.set_ylabel("normal force [kN]")
            if r == len(mdl.SLEDS) - 1:
                ax.set_xlabel("time [s]")
    axs[0, 0].legend(loc="upper left", fontsize=8)
    fig.suptitle(_title(s, "slipper normal forces (top, hook, side)", result))
    return _save(fig, path)


def srs_frequencies(fs: float, fmin: float = SRS_FMIN_HZ, per_octave: int = SRS_PER_OCTAVE) -> np.ndarray:
    """Log-spaced natural frequencies [Hz] from fmin to fs/10 (both included); empty if fs/10 ≤ fmin."""
    fmax = fs / 10.0
    if fmax <= fmin:
        return np.empty(0)
    n = int(math.ceil(per_octave * math.log2(fmax / fmin))) + 1
    f = np.geomspace(fmin, fmax, n)
    f[-1] = min(f[-1], fmax)
    return f


def plot_srs_psd(result, path: Path, name: str | None = None) -> str:
    """SRS (Q = 10, maximax over the record) and PSD [g²/Hz] of one accelerometer's three axes."""
    s = result.scenario
    name = name or s.reference_accelerometer
    fs = s.run.output_rate
    fig, axs = _figure(1, 2, (13, 5.5))
    ax_s, ax_p = axs[0]
    freqs = srs_frequencies(fs)
    for k, axis in enumerate(AXES):
        x_all = result.channels[f"accel.{name}.{axis}"].data
        x = x_all[:_finite_len(x_all)]
        if x.size >= 2 and freqs.size:
            ax_s.plot(freqs, signals.srs(x, fs, freqs, q=SRS_Q), color=f"C{k}", lw=1.2, label=axis)
        if x.size >= 2:
            f, p = signals.psd(x, fs, units_in_g=False)   # x is in g already → g²/Hz
            ax_p.plot(f[1:], p[1:], color=f"C{k}", lw=1.0, label=axis)
    for ax in (ax_s, ax_p):
        ax.set_xscale("log")
        ax.set_yscale("log", nonpositive="mask")
        ax.set_xlabel("frequency [Hz]")
        ax.grid(True, which="both", alpha=0.3)
        if ax.lines:
            ax.legend(fontsize=8)
        else:
            _note(ax, "record too short")
    ax_s.set_ylabel("peak absolute acceleration [g]")
    ax_s.set_title(f"SRS, Q = {SRS_Q:g}, maximax over the record (raw, no residual)", fontsize=10)
    ax_p.set_ylabel("PSD [g²/Hz]")
    ax_p.set_title("PSD (Welch, Hann, 50 % overlap; raw)", fontsize=10)
    fig.suptitle(_title(s, f"accelerometer '{name}' shock response spectrum and PSD", result))
    return _save(fig, path)


def run_plots(result, out_dir) -> dict[str, str]:
    """All run plots into out_dir: {file key: path} for summary["files"]."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ref = result.scenario.reference_accelerometer
    if result.time.size == 0:
        return {}
    return {
        "plot_accel": plot_accelerometer(result, out / f"accel_{ref}.png", ref),
        "plot_motion": plot_motion(result, out / "motion.png"),
        "plot_slipper_forces": plot_slipper_forces(result, out / "slipper_forces.png"),
        "plot_srs_psd": plot_srs_psd(result, out / f"srs_psd_{ref}.png", ref),
    }
