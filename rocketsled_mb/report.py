"""Run outputs: summary dict, timeseries.csv (units in the header), summary.json, written atomically."""
from __future__ import annotations

import json
import os
import platform
from pathlib import Path

import numpy as np

from rocketsled_mb import contact, model as mdl, signals

REPORT_FILTER_CFC = 60  # see summarize(): the filter behind the reported peaks


def _versions() -> dict:
    import mujoco
    import scipy

    from rocketsled_mb import __version__
    return {"rocketsled_mb": __version__, "mujoco": mujoco.__version__, "numpy": np.__version__,
            "scipy": scipy.__version__, "python": platform.python_version()}


def _peaks(x: np.ndarray, fs: float, cfc) -> float | None:
    """Peak |x| after the filter; None where it cannot be computed (a partial run too short, or NaN)."""
    x = x[np.isfinite(x)]
    if x.size < 8:
        return None
    return float(signals.peaks(x, fs=fs, cfc=cfc))


def _finite_max(x: np.ndarray, default=None):
    x = x[np.isfinite(x)]
    return float(np.max(x)) if x.size else default


def _json_safe(obj):
    """NaN/inf -> null so summary.json is strict JSON."""
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj


def summarize(result) -> dict:
    """The run summary: peaks of every accelerometer after the stated filter, speed, slipper forces.

    Reported peaks are CFC60 (SAE J211 class 60, 100 Hz corner): the paper's ~35 g / ~16 g are peaks
    of test accelerometer records of that class; raw and CFC600 peaks run to hundreds of g at contact
    rates (REFERENCE §2) and are given beside them.
    """
    s = result.scenario
    fs = s.run.output_rate
    ch = result.channels
    per = {}
    for a in s.accelerometers:
        per[a.name] = {}
        for label, cfc in (("cfc60", 60), ("cfc600", 600), ("raw", None)):
            per[a.name][label] = {ax: _peaks(ch[f"accel.{a.name}.{ax}"].data, fs, cfc)
                                  for ax in ("vertical", "lateral", "longitudinal")}
    ref = s.reference_accelerometer
    sliders = [f"{sl}/slider_{c}" for sl in mdl.SLEDS for c in mdl.CORNERS]
    fmax, pmax, who = 0.0, 0.0, ""
    for n in sliders:
        f = _finite_max(ch[f"{n}.normal_top"].data + ch[f"{n}.normal_hook"].data + ch[f"{n}.normal_side"].data, 0.0)
        if f > fmax:
            fmax, who = f, n
        pmax = max(pmax, _finite_max(ch[f"{n}.penetration"].data, 0.0))
    speed, x = ch["driver.speed"].data, ch["driver.x"].data
    n = speed.size
    return {
        "scenario": s.name,
        "source": s.source,
        "duration_s": float(result.sim_s),
        "dt_s": s.run.dt,
        "output_rate_hz": fs,
        "wall_s": float(result.wall_s),
        "realtime_factor": float(result.realtime_factor),
        "partial": bool(result.partial),
        "error": result.error,
        "contact_model": s.contact.model,
        "contact_preset": s.contact.preset,
        "track": {"spectrum": s.track.spectrum, "seed": s.track.seed},
        "filter": f"CFC{REPORT_FILTER_CFC}",
        "gravity": "removed (accelerations relative to free fall minus 1 g at rest: a zeroed test record)",
        "reference_accelerometer": ref,
        "peaks_g": per[ref]["cfc60"],
        "peaks_g_raw": per[ref]["raw"],
        "peaks_g_cfc600": per[ref]["cfc600"],
        "accelerometers": per,
        "final_speed_mps": float(speed[-1]) if n else None,
        "max_speed_mps": _finite_max(speed),
        "distance_m": float(x[-1] - x[0]) if n else None,
        "max_slipper_force_N": fmax,
        "max_slipper_force_at": who,
        "max_penetration_m": max(pmax, 0.0),
        "max_thrust_N": _finite_max(ch["loads.thrust"].data),
        "versions": _versions(),
    }


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def write_timeseries(result, path: Path, names=None) -> None:
    """CSV with one column per channel, header `name [unit]`; written to a temp file then renamed."""
    names = list(result.channels) if names is None else names
    header = ",".join(f"{n} [{result.channels[n].unit}]" for n in names)
    data = np.column_stack([result.channels[n].data for n in names])
    tmp = path.with_name(path.name + ".tmp")
    np.savetxt(tmp, data, delimiter=",", header=header, comments="", fmt="%.9g")
    os.replace(tmp, path)


def read_timeseries(path) -> dict[str, np.ndarray]:
    """Read timeseries.csv back: {name: array} (units dropped from the keys)."""
    path = Path(path)
    with path.open() as f:
        header = f.readline().strip().split(",")
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return {h.rsplit(" [", 1)[0]: data[:, i] for i, h in enumerate(header)}


def write_run(result, out_dir, plots: bool = True, extra: dict | None = None) -> dict:
    """Everything of a run into out_dir: summary.json, timeseries.csv, plots (PNG); `extra` joins the summary."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    summary = summarize(result)
    summary.update(extra or {})
    write_timeseries(result, out / "timeseries.csv")
    files = {"timeseries": str(out / "timeseries.csv"), "summary": str(out / "summary.json")}
    if plots:
        from rocketsled_mb import plots as pl
        files.update(pl.run_plots(result, out))
    summary["files"] = files
    _atomic_write(out / "summary.json", json.dumps(_json_safe(summary), indent=2) + "\n")
    return summary


def summary_table(summary: dict) -> str:
    """A short human-readable table of a run summary."""
    def f(v, fmt, scale=1.0):
        return "n/a" if v is None or (isinstance(v, float) and not np.isfinite(v)) else format(v * scale, fmt)
    p = summary["peaks_g"]
    rows = [
        ("scenario", summary["scenario"]),
        ("simulated / wall", f"{f(summary['duration_s'], '.3f')} s / {f(summary['wall_s'], '.1f')} s "
                             f"({f(summary['realtime_factor'], '.2f')}x real time)"),
        (f"peaks at '{summary['reference_accelerometer']}' ({summary['filter']})",
         f"vertical {f(p['vertical'], '.1f')} g, lateral {f(p['lateral'], '.1f')} g, "
         f"longitudinal {f(p['longitudinal'], '.1f')} g"),
        ("raw / CFC600 vertical", f"{f(summary['peaks_g_raw']['vertical'], '.0f')} g / "
                                  f"{f(summary['peaks_g_cfc600']['vertical'], '.0f')} g"),
        ("final speed, distance", f"{f(summary['final_speed_mps'], '.1f')} m/s, {f(summary['distance_m'], '.1f')} m"),
        ("max slipper force", f"{f(summary['max_slipper_force_N'], '.0f', 1e-3)} kN ({summary['max_slipper_force_at']})"),
        ("max penetration", f"{f(summary['max_penetration_m'], '.3f', 1e3)} mm"),
    ]
    if summary.get("error"):
        rows.append(("STOPPED", summary["error"]))
    w = max(len(a) for a, _ in rows)
    return "\n".join(f"  {a:<{w}}  {b}" for a, b in rows)
