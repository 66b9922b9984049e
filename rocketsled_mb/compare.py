"""A run compared with a measured test record: Sprague–Geers, Russell, peak and RMS error per channel.

Measured record: a CSV with a time column and acceleration columns, units in the header, either
`name [unit]` (also `name (unit)`) or `name_unit`: `time [s],accel.ref.vertical [g]` or
`time_s,vertical_g,longitudinal_mps2`. Time in s or ms; accelerations in g or m/s² (converted to g).
Lines starting with `#` before the header are skipped.

Method (written into comparison.json): each record is CFC-filtered at its own sample rate (the
filter doubles as the anti-alias filter, so the high-rate record's contact spikes cannot alias
when it is brought to the lower rate), then both are interpolated linearly onto a common uniform
time base — the overlap of the two records at the lower of the two sample rates — and compared
there with `signals.compare` (measured m, computed c).
"""
from __future__ import annotations

import difflib
import json
import math
import os
import re
from pathlib import Path

import numpy as np

from rocketsled_mb import report, signals
from rocketsled_mb.errors import InputError

G0 = signals.G0
AXES = ("vertical", "lateral", "longitudinal")
# axis words (and the usual abbreviations) in a measured column name
_AXIS_WORDS = {"vertical": "vertical", "vert": "vertical", "lateral": "lateral", "lat": "lateral",
               "longitudinal": "longitudinal", "long": "longitudinal", "lon": "longitudinal"}
_TIME_NAMES = ("time", "t")
# accepted spellings (lower case, spaces removed) → factor to s / to g
_TIME_UNITS = {"s": 1.0, "sec": 1.0, "ms": 1e-3, "us": 1e-6, "µs": 1e-6}
_ACCEL_UNITS = {"g": 1.0, "g0": 1.0, "gn": 1.0,
                "m/s^2": 1.0 / G0, "m/s²": 1.0 / G0, "m/s2": 1.0 / G0, "m/s/s": 1.0 / G0,
                "m*s^-2": 1.0 / G0, "ms^-2": 1.0 / G0, "m·s^-2": 1.0 / G0, "m_s2": 1.0 / G0,
                "mps2": 1.0 / G0, "mpss": 1.0 / G0}
_UNIT_HELP = "a unit in the header ('name [unit]' or 'name_unit'): s or ms for time, g or m/s^2 for accelerations"
MIN_SAMPLES = 16
NONUNIFORM_TOL = 1e-3   # relative spread of the time step above which a record is first made uniform


# --------------------------------------------------------------------------------------------------
# measured records
# --------------------------------------------------------------------------------------------------

def _split_header(h: str):
    """'name [unit]' / 'name (unit)' / 'name_unit' → (name, unit or None)."""
    h = h.strip().strip('"').strip()
    m = re.fullmatch(r"(.*?)\s*[\[(]\s*(.*?)\s*[\])]", h)
    if m:
        return m.group(1).strip(), m.group(2)
    low = h.lower()
    for u in sorted(list(_TIME_UNITS) + list(_ACCEL_UNITS), key=len, reverse=True):
        if low.endswith("_" + u) and len(h) > len(u) + 1:
            return h[: -len(u) - 1], h[-len(u):]
    return h, None


def _norm_unit(u: str) -> str:
    return u.replace(" ", "").lower()


def _header_line(path: Path, lines) -> tuple[int, str]:
    for i, line in enumerate(lines):
        s = line.strip()
        if s and not s.startswith("#"):
            return i, s
    raise InputError(str(path), "no header line", "a CSV with a header line naming the columns with units")


def read_measured(path) -> dict:
    """A measured record: {"path", "time" [s], "columns" {name: accel [g]}, "headers", "units",
    "time_column", "rate_hz", "uniform"}.

    Raises InputError naming the file and the column (and row) for a missing file, missing or
    unknown units, a missing time column, non-numeric cells, NaN/inf, non-increasing time, or
    fewer than 2 rows.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise InputError("measured record", str(path), f"a readable CSV file ({e.strerror})") from None
    lines = text.splitlines()
    hl, header = _header_line(path, lines)
    heads = [h.strip() for h in header.split(",")]
    names, factors, units = [], [], []
    time_col = None
    for j, h in enumerate(heads):
        name, unit = _split_header(h)
        if not name:
            raise InputError(f"{path}: column {j + 1}", h, "a column name with a unit")
        if unit is None:
            raise InputError(f"{path}: column {h!r}", h, _UNIT_HELP)
        u = _norm_unit(unit)
        if name.lower() in _TIME_NAMES:
            if time_col is not None:
                raise InputError(f"{path}: column {h!r}", h, "one time column only")
            if u not in _TIME_UNITS:
                raise InputError(f"{path}: column {name!r} unit", unit, "s or ms (a time unit)")
            time_col = j
            factors.append(_TIME_UNITS[u])
        else:
            if u not in _ACCEL_UNITS:
                raise InputError(f"{path}: column {name!r} unit", unit, "g or m/s^2 (an acceleration unit)")
            factors.append(_ACCEL_UNITS[u])
        if name in names:
            raise InputError(f"{path}: column {h!r}", name, "column names that appear once")
        names.append(name)
        units.append(unit)
    if time_col is None:
        raise InputError(f"{path}: header", header, "a time column ('time [s]' or 'time_s')")
    if len(heads) < 2:
        raise InputError(f"{path}: header", header, "a time column and at least one acceleration column")

    rows = []
    for k, line in enumerate(lines[hl + 1:], start=hl + 2):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        cells = s.split(",")
        if len(cells) != len(heads):
            raise InputError(f"{path}: line {k}", f"{len(cells)} fields", f"{len(heads)} fields as in the header")
        row = []
        for j, c in enumerate(cells):
            try:
                v = float(c)
            except ValueError:
                raise InputError(f"{path}: column {names[j]!r}, line {k}", c.strip(), "a number") from None
            if not math.isfinite(v):
                raise InputError(f"{path}: column {names[j]!r}, line {k}", c.strip(), "a finite number (no NaN/inf)")
            row.append(v)
        rows.append((k, row))
    if len(rows) < 2:
        raise InputError(str(path), f"{len(rows)} data rows", "at least 2 data rows")
    data = np.array([r for _, r in rows]) * np.array(factors)
    t = data[:, time_col]
    dt = np.diff(t)
    if np.any(dt <= 0):
        i = int(np.flatnonzero(dt <= 0)[0])
        raise InputError(f"{path}: column {names[time_col]!r}, line {rows[i + 1][0]}",
                         f"t = {t[i + 1]:.9g} s after {t[i]:.9g} s", "strictly increasing times")
    mean_dt = (t[-1] - t[0]) / (t.size - 1)
    return {
        "path": str(path),
        "time": t,
        "time_column": heads[time_col],
        "columns": {n: data[:, j] for j, n in enumerate(names) if j != time_col},
        "headers": {n: heads[j] for j, n in enumerate(names) if j != time_col},
        "units": {n: units[j] for j, n in enumerate(names) if j != time_col},
        "rate_hz": 1.0 / mean_dt,
        "uniform": bool(np.max(np.abs(dt - mean_dt)) <= NONUNIFORM_TOL * mean_dt),
    }


# --------------------------------------------------------------------------------------------------
# run records
# --------------------------------------------------------------------------------------------------

def _run_units(path: Path) -> dict[str, str]:
    with path.open() as f:
        header = f.readline().strip().split(",")
    out = {}
    for h in header:
        name, _, unit = h.partition(" [")
        out[name] = unit.rstrip("]")
    return out


def _load_run(run_dir: Path):
    ts_path, sm_path = run_dir / "timeseries.csv", run_dir / "summary.json"
    for p in (ts_path, sm_path):
        if not p.is_file():
            raise InputError("run folder", str(run_dir), f"a run folder written by `rocketsled run` (no {p.name})")
    try:
        summary = json.loads(sm_path.read_text())
    except json.JSONDecodeError as e:
        raise InputError(str(sm_path), f"invalid JSON ({e.msg}, line {e.lineno})", "the summary.json of a run") from None
    ts = report.read_timeseries(ts_path)
    if "time" not in ts:
        raise InputError(str(ts_path), "no 'time [s]' column", "a run time series")
    return ts, _run_units(ts_path), summary


def _axis_of(name: str):
    toks = [t for t in re.split(r"[^a-z0-9]+", name.lower()) if t]
    found = {_AXIS_WORDS[t] for t in toks if t in _AXIS_WORDS}
    return found.pop() if len(found) == 1 else None


def _accelerometer_of(name: str, accelerometers, default: str) -> str:
    low = name.lower()
    for a in sorted(accelerometers, key=len, reverse=True):
        if re.search(rf"(^|[^a-z0-9]){re.escape(a.lower())}($|[^a-z0-9])", low):
            return a
    return default


def map_channels(measured: dict, run_channels, run_units: dict, summary: dict, channels=None) -> tuple[dict, list]:
    """{measured column: run channel} and the measured columns left unmapped.

    Without `channels`: a column named like a run channel maps to it; otherwise the one axis word
    in its name (vertical/lateral/longitudinal, or vert/lat/long) maps it to that axis of the
    accelerometer it names, else of the reference accelerometer. With `channels` ({test column:
    run channel}, the column given by name or by its full header): exactly those.
    """
    cols = measured["columns"]
    by_header = {h: n for n, h in measured["headers"].items()}
    ref = summary.get("reference_accelerometer", "ref")
    accs = list(summary.get("accelerometers", {}) or [ref])
    mapping: dict[str, str] = {}
    if channels:
        for test, run_ch in channels.items():
            col = test if test in cols else by_header.get(test)
            if col is None:
                raise InputError(f"--channel {test}={run_ch}", test,
                                 f"a column of {measured['path']}: {sorted(cols)}")
            if run_ch not in run_channels:
                near = difflib.get_close_matches(run_ch, list(run_channels), n=1)
                hint = f" (did you mean '{near[0]}'?)" if near else ""
                raise InputError(f"--channel {test}={run_ch}", run_ch, f"a channel of the run's timeseries.csv{hint}")
            mapping[col] = run_ch
        unmapped = [c for c in cols if c not in mapping]
    else:
        unmapped = []
        for col in cols:
            if col in run_channels:
                mapping[col] = col
                continue
            axis = _axis_of(col)
            run_ch = f"accel.{_accelerometer_of(col, accs, ref)}.{axis}" if axis else None
            if run_ch in run_channels:
                mapping[col] = run_ch
            else:
                unmapped.append(col)
        if not mapping:
            raise InputError(f"{measured['path']}: columns", sorted(cols),
                             "acceleration columns named by axis (vertical, lateral, longitudinal) or by run "
                             "channel, or --channel TEST_COLUMN=RUN_CHANNEL")
    for col, run_ch in mapping.items():
        if run_units.get(run_ch) != "g":
            raise InputError(f"--channel {col}={run_ch}", f"unit {run_units.get(run_ch)!r}",
                             "a run acceleration channel in g (accel.<name>.<axis>)")
    return mapping, unmapped


# --------------------------------------------------------------------------------------------------
# comparison
# --------------------------------------------------------------------------------------------------

def _rate(t: np.ndarray) -> float:
    return (t.size - 1) / (t[-1] - t[0])


def _uniform(t: np.ndarray, x: np.ndarray):
    """(t, x) on a uniform grid at the record's mean rate (unchanged if already uniform)."""
    mean_dt = (t[-1] - t[0]) / (t.size - 1)
    if np.max(np.abs(np.diff(t) - mean_dt)) <= NONUNIFORM_TOL * mean_dt:
        return t, x
    tu = t[0] + mean_dt * np.arange(t.size)
    tu[-1] = min(tu[-1], t[-1])
    return tu, signals.resample(t, x, tu)


def _filter(x: np.ndarray, fs: float, cfc):
    return x if cfc is None else signals.cfc_filter(x, fs, cfc)


def _clean(obj):
    """JSON-safe: NaN/inf → None, numpy scalars → float."""
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def _safe_name(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("_") or "channel"


def plot_overlay(t, m, c, col, run_ch, metrics, title, path: Path, cfc_label: str) -> str:
    """Sim vs test on the common time base, the metrics printed on the plot."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    fig = Figure(figsize=(10, 5), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    ax.plot(t, m, color="k", lw=1.2, label=f"test: {col}")
    ax.plot(t, c, color="C3", lw=1.2, ls="--", label=f"simulation: {run_ch}")
    sg, ru = metrics["sprague_geers"], metrics["russell"]
    text = (f"Sprague–Geers  M = {sg['M']:+.3f}   P = {sg['P']:.3f}   C = {sg['C']:.3f}\n"
            f"Russell  RM = {ru['RM']:+.3f}   RC = {ru['RC']:.3f}\n"
            f"peak error {metrics['peak_error'] * 100:+.1f} %   RMS error {metrics['rms_error'] * 100:.1f} %")
    ax.text(0.99, 0.02, text, transform=ax.transAxes, ha="right", va="bottom", multialignment="left",
            fontsize=9, family="monospace",
            bbox=dict(boxstyle="round", fc="white", ec="0.6", alpha=0.9))
    ax.set_xlabel("time [s]")
    ax.set_ylabel(f"acceleration [g] ({cfc_label})")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper left", fontsize=9)
    tmp = path.with_name(path.stem + ".tmp" + path.suffix)
    fig.savefig(tmp, format="png")
    tmp.replace(path)
    return str(path)


def compare_run(run_dir, measured_csv, channels=None, cfc=60, out_dir=None, plots: bool = True) -> dict:
    """Compare a run folder with a measured CSV; writes comparison.json and compare_<column>.png.

    channels: {test column: run channel} or None to map by axis name (see map_channels). cfc: the
    SAE J211 class applied to both records (None: unfiltered). out_dir: default the run folder.
    Returns the content of comparison.json (plus "files").
    """
    run_dir = Path(run_dir)
    out = Path(out_dir) if out_dir is not None else run_dir
    if cfc is not None:
        cfc = _cfc_arg(cfc)
    ts, run_units, summary = _load_run(run_dir)
    meas = read_measured(measured_csv)
    mapping, unmapped = map_channels(meas, ts, run_units, summary, channels)

    tr, tm = ts["time"], meas["time"]
    if tr.size < 2:
        raise InputError(str(run_dir / "timeseries.csv"), f"{tr.size} samples", "a run with at least 2 samples")
    fs_r, fs_m = _rate(tr), meas["rate_hz"]
    if cfc is not None:
        for what, fs in (("run", fs_r), ("measured record", fs_m)):
            if fs < signals.CFC_MIN_FS_RATIO * cfc:
                raise InputError("cfc", cfc, f"a class ≤ fs/{signals.CFC_MIN_FS_RATIO:g} of both records "
                                             f"(the {what} is sampled at {fs:.6g} Hz)")
    lo, hi = max(tr[0], tm[0]), min(tr[-1], tm[-1])
    fs_c = min(fs_r, fs_m)
    n = int(math.floor((hi - lo) * fs_c + 1e-6)) + 1 if hi > lo else 0
    if n < MIN_SAMPLES:
        raise InputError(f"{meas['path']}: time span", f"[{tm[0]:.6g}, {tm[-1]:.6g}] s",
                         f"an overlap of at least {MIN_SAMPLES} samples with the run's "
                         f"[{tr[0]:.6g}, {tr[-1]:.6g}] s")
    tc = lo + np.arange(n) / fs_c
    tc[-1] = min(tc[-1], hi)

    cfc_label = f"CFC{cfc:g}" if cfc is not None else "unfiltered"
    out.mkdir(parents=True, exist_ok=True)
    results, files = {}, {}
    for col, run_ch in mapping.items():
        c = signals.resample(tr, _filter(ts[run_ch], fs_r, cfc), tc)
        tmu, xm = _uniform(tm, meas["columns"][col])
        m = signals.resample(tmu, _filter(xm, _rate(tmu), cfc), tc)
        try:
            metrics = signals.compare(m, c)
        except InputError as e:
            raise InputError(f"channel {col} vs {run_ch}", e.value, e.expected) from None
        im, ic = int(np.argmax(np.abs(m))), int(np.argmax(np.abs(c)))
        entry = {
            "run_channel": run_ch,
            "measured_header": meas["headers"][col],
            "measured_unit": meas["units"][col],
            **metrics,
            "peak_g": {"measured": float(m[im]), "run": float(c[ic])},
            "peak_time_s": {"measured": float(tc[im]), "run": float(tc[ic])},
            "rms_g": {"measured": float(np.sqrt(np.mean(m * m))), "run": float(np.sqrt(np.mean(c * c)))},
        }
        if plots:
            title = f"{summary.get('scenario', run_dir.name)}: {run_ch} vs test {col} ({cfc_label})"
            png = out / f"compare_{_safe_name(col)}.png"
            entry["plot"] = plot_overlay(tc, m, c, col, run_ch, metrics, title, png, cfc_label)
            files[f"plot_{col}"] = entry["plot"]
        results[col] = entry

    doc = {
        "scenario": summary.get("scenario"),
        "run_dir": str(run_dir),
        "run_partial": bool(summary.get("partial", False)),
        "measured_file": meas["path"],
        "filter": cfc_label,
        "cfc": cfc,
        "rates_hz": {"run": fs_r, "measured": fs_m, "common": fs_c},
        "time_base": {"start_s": float(tc[0]), "end_s": float(tc[-1]), "samples": int(n)},
        "method": ("each record CFC-filtered at its own rate (also the anti-alias filter), then linearly "
                   "interpolated onto the overlap of both records at the lower rate; metrics of "
                   "signals.compare with the test as measured m and the run as computed c"),
        "mapping": dict(mapping),
        "unmapped_columns": unmapped,
        "channels": results,
    }
    doc = _clean(doc)
    path = out / "comparison.json"
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(doc, indent=2) + "\n")
    os.replace(tmp, path)
    files["comparison"] = str(path)
    doc["files"] = files
    return doc


# --------------------------------------------------------------------------------------------------
# command line (wired into rocketsled_mb.cli by its owner)
# --------------------------------------------------------------------------------------------------

def _cfc_arg(text):
    """A CFC class from the command line or an argument: a positive number, or None (0/'none': raw)."""
    if text is None or str(text).strip().lower() in ("0", "0.0", "none", "raw", "off"):
        return None
    try:
        v = float(text)
    except ValueError:
        raise InputError("--cfc", text, "a CFC class in Hz (60, 180, 600, 1000) or 'none'") from None
    if not math.isfinite(v) or v <= 0:
        raise InputError("--cfc", text, "a positive CFC class (60, 180, 600, 1000) or 'none'")
    return v


def _channel_args(items) -> dict | None:
    if not items:
        return None
    out = {}
    for it in items:
        test, sep, run_ch = it.partition("=")
        if not sep or not test.strip() or not run_ch.strip():
            raise InputError("--channel", it, "TEST_COLUMN=RUN_CHANNEL, e.g. vertical_g=accel.ref.vertical")
        out[test.strip()] = run_ch.strip()
    return out


def format_table(doc: dict) -> str:
    rows = [("test column", "run channel", "SG M", "SG P", "SG C", "Russ RM", "Russ RC", "peak err", "RMS err")]
    for col, e in doc["channels"].items():
        sg, ru = e["sprague_geers"], e["russell"]
        rows.append((col, e["run_channel"], f"{sg['M']:+.3f}", f"{sg['P']:.3f}", f"{sg['C']:.3f}",
                     f"{ru['RM']:+.3f}", f"{ru['RC']:.3f}", f"{e['peak_error'] * 100:+.1f} %",
                     f"{e['rms_error'] * 100:.1f} %"))
    w = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    tb = doc["time_base"]
    head = (f"  {doc['scenario']} vs {doc['measured_file']} ({doc['filter']}, "
            f"{tb['start_s']:.4f}–{tb['end_s']:.4f} s at {doc['rates_hz']['common']:.6g} Hz)")
    lines = [head] + ["  " + "  ".join(c.ljust(w[i]) for i, c in enumerate(r)) for r in rows]
    if doc["unmapped_columns"]:
        lines.append(f"  not compared (no run channel): {', '.join(doc['unmapped_columns'])}")
    return "\n".join(lines)


def cmd_compare(args) -> int:
    """`rocketsled compare RUN_DIR MEASURED.csv [--channel TEST=RUN ...] [--cfc 60] [--out DIR]`."""
    doc = compare_run(args.run_dir, args.measured, channels=_channel_args(args.channel), cfc=_cfc_arg(args.cfc),
                      out_dir=args.out)
    print(format_table(doc))
    print(f"wrote {doc['files']['comparison']}")
    return 0


def add_compare_parser(subparsers):
    """Add the `compare` sub-command to an argparse subparsers object; returns its parser."""
    p = subparsers.add_parser("compare", help="compare a run with a measured test record (Sprague–Geers, Russell)")
    p.add_argument("run_dir", help="run output folder (summary.json, timeseries.csv)")
    p.add_argument("measured", help="measured CSV: time and acceleration columns, units in the header")
    p.add_argument("--channel", action="append", metavar="TEST_COLUMN=RUN_CHANNEL",
                   help="compare this measured column with this run channel (repeatable; default: by axis name "
                        "of the reference accelerometer)")
    p.add_argument("--cfc", default="60", metavar="CFC",
                   help="SAE J211 class applied to both records (default 60; 'none' for unfiltered)")
    p.add_argument("--out", help="output folder (default: the run folder)")
    p.set_defaults(func=cmd_compare)
    return p
