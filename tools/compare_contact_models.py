"""IMPACT contact (001 paper) against the elastic-deformation revise method (000 paper) on one track.

    .venv/bin/python tools/compare_contact_models.py                       # full 2 s runs -> runs/compare_contact_models/
    .venv/bin/python tools/compare_contact_models.py --duration 0.3 --out /tmp/cmp    # shortened (CI)
    .venv/bin/python tools/compare_contact_models.py --theoretical --set "track.band=['1.524 m','6 m']"

Runs the IMPACT reference (models/paper_sled.toml) and the revise scenario (models/paper_sled_revise.toml)
on the same track realisation (both get the same track.seed and any --set overrides; the script checks
that their rail profiles are identical) and, with --theoretical, the revise scenario with
revise_mode = "theoretical" (the method without the revision). Writes into --out:

- compare_contact_models.csv: one row per metric (section, quantity, axis, window/frequency, mean speed,
  one column per model, ratio revise/impact);
- compare_contact_models.md: the same as markdown tables, and which window differs most;
- accel_overlay.png (reference accelerometer, the three axes, CFC60, models overlaid; vertical raw too),
  srs_overlay.png (vertical SRS, Q = 10) and rms_windows.png (vertical CFC60 RMS per window vs speed).

Metrics: final speed, distance, largest slipper and revise forces; at the reference accelerometer peaks
CFC60 and raw per axis; RMS of the CFC60 signal per
--window (0.5 s) with the window's mean speed; SRS (maximax, Q = 10, raw) of the vertical axis at
1/3-octave frequencies from 10 Hz to fs/10. "Differs most" = the window with the largest
|log(revise/impact)| of the vertical CFC60 RMS.
"""
from __future__ import annotations

import argparse
import csv
import math
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rocketsled_mb import scenario, signals  # noqa: E402
from rocketsled_mb.simulate import Simulation  # noqa: E402

AXES = ("vertical", "lateral", "longitudinal")
CFC = 60
SRS_Q = 10.0


def _profiles_equal(a, b) -> bool:
    fields = ("z_left", "z_right", "y_left", "y_right")
    return a.x0 == b.x0 and a.dx == b.dx and all(np.array_equal(getattr(a, f), getattr(b, f)) for f in fields)


def run_models(impact_toml, revise_toml, seed=None, duration=None, overrides=(), theoretical=False):
    """{label: RunResult} of the IMPACT reference, the revise scenario and (optionally) its theoretical mode."""
    s_imp = scenario.load(impact_toml, list(overrides))
    seed = s_imp.track.seed if seed is None else int(seed)
    common = [f"track.seed={seed}"] + list(overrides)
    cases = [("impact", impact_toml, []), ("revise", revise_toml, [])]
    if theoretical:
        cases.append(("theoretical", revise_toml, ["contact.revise_mode='theoretical'"]))
    out, sims = {}, {}
    for label, path, extra in cases:
        s = scenario.load(path, common + extra)
        sim = Simulation(s)
        sims[label] = sim
        out[label] = sim.run(duration=duration, progress=False)
    ref = sims["impact"].built.profile
    for label, sim in sims.items():
        if not _profiles_equal(ref, sim.built.profile):
            raise RuntimeError(f"{label}: its rail profile differs from the IMPACT reference's (same seed and track needed)")
    return out


def _srs_freqs(fs: float) -> np.ndarray:
    fmax = fs / 10.0
    n = int(math.floor(3 * math.log2(fmax / 10.0))) + 1
    return 10.0 * 2.0 ** (np.arange(n) / 3.0)


def metrics(results: dict, window: float = 0.5) -> list[dict]:
    """Rows {section, quantity, axis, where, speed_mps, <label>: value} at each run's reference accelerometer."""
    labels = list(results)
    r0 = results[labels[0]]
    s0 = r0.scenario
    fs = s0.run.output_rate
    ref = s0.reference_accelerometer
    n = min(len(r.time) for r in results.values())
    sig = {lb: {ax: r[f"accel.{ref}.{ax}"][:n] for ax in AXES} for lb, r in results.items()}
    filt = {lb: {ax: signals.cfc_filter(x, fs, CFC) for ax, x in d.items()} for lb, d in sig.items()}
    t = r0.time[:n]
    speed = {lb: r["driver.speed"][:n] for lb, r in results.items()}
    rows = []
    for ax in AXES:
        for kind, src in ((f"peak CFC{CFC}", filt), ("peak raw", sig)):
            rows.append({"section": "peak", "quantity": kind, "axis": ax, "where": "whole run",
                         "speed_mps": float(speed[labels[0]].max()), "unit": "g",
                         **{lb: float(np.max(np.abs(src[lb][ax]))) for lb in labels}})
    sliders = [n[: -len(".revise_force")] for n in r0.channels if n.endswith(".revise_force")]
    run_rows = (("final speed", "m/s", lambda r: float(r["driver.speed"][n - 1])),
                ("distance", "m", lambda r: float(r["driver.x"][n - 1] - r["driver.x"][0])),
                ("max slipper normal force (top + hook)", "N",
                 lambda r: max(float(np.max(r[f"{sl}.normal_top"][:n] + r[f"{sl}.normal_hook"][:n])) for sl in sliders)),
                ("max revise force per shoe", "N", lambda r: max(float(np.max(r[f"{sl}.revise_force"][:n])) for sl in sliders)),
                ("max revise deformation", "m", lambda r: max(float(np.max(r[f"{sl}.revise_deformation"][:n])) for sl in sliders)))
    for name, unit, fn in run_rows:
        rows.append({"section": "run", "quantity": name, "axis": "", "where": "whole run",
                     "speed_mps": float("nan"), "unit": unit, **{lb: fn(r) for lb, r in results.items()}})
    edges = np.arange(0.0, t[-1] + 1e-12, window)
    if edges[-1] < t[-1] - 1e-9 or len(edges) == 1:
        edges = np.append(edges, t[-1] + 1e-12)
    for ax in AXES:
        for a, b in zip(edges[:-1], edges[1:]):
            k = (t >= a) & (t < b)
            if k.sum() < 2:
                continue
            rows.append({"section": "rms", "quantity": f"RMS CFC{CFC}", "axis": ax,
                         "where": f"{a:.2f}-{min(b, t[-1]):.2f} s", "speed_mps": float(speed[labels[0]][k].mean()),
                         "unit": "g", **{lb: float(np.sqrt(np.mean(filt[lb][ax][k] ** 2))) for lb in labels}})
    freqs = _srs_freqs(fs)
    srs = {lb: signals.srs(sig[lb]["vertical"], fs, freqs, q=SRS_Q) for lb in labels}
    for j, f in enumerate(freqs):
        rows.append({"section": "srs", "quantity": f"SRS Q={SRS_Q:g} raw", "axis": "vertical", "where": f"{f:.1f} Hz",
                     "speed_mps": float("nan"), "unit": "g", **{lb: float(srs[lb][j]) for lb in labels}})
    for row in rows:
        a, b = row.get("impact"), row.get("revise")
        row["revise/impact"] = b / a if a else float("nan")
    return rows


def differs_most(rows: list[dict]) -> dict | None:
    """The vertical RMS window with the largest |log(revise/impact)|, and the last window for contrast."""
    win = [r for r in rows if r["section"] == "rms" and r["axis"] == "vertical" and r["impact"] > 0 and r["revise"] > 0]
    if not win:
        return None
    worst = max(win, key=lambda r: abs(math.log(r["revise"] / r["impact"])))
    return {"window": worst, "last": win[-1], "first": win[0]}


def _fmt(v) -> str:
    if isinstance(v, str):
        return v
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return ""
    return f"{v:.4g}"


def write_table(rows: list[dict], labels, out: Path) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    cols = ["section", "quantity", "axis", "where", "speed_mps", "unit", *labels, "revise/impact"]
    csv_path = out / "compare_contact_models.csv"
    with csv_path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow([c.replace("/", "_to_") if c == "revise/impact" else c for c in cols])
        for r in rows:
            w.writerow([_fmt(r[c]) for c in cols])
    md = ["# IMPACT (001 paper) vs elastic-deformation revise method (000 paper)", ""]
    d = differs_most(rows)
    if d:
        wr = d["window"]
        md += [f"**Differs most:** vertical CFC{CFC} RMS in {wr['where']} (mean speed {wr['speed_mps']:.0f} m/s): "
               f"revise {wr['revise']:.3g} g vs IMPACT {wr['impact']:.3g} g (ratio {wr['revise/impact']:.3g}); "
               f"last window {d['last']['where']} ({d['last']['speed_mps']:.0f} m/s): ratio "
               f"{d['last']['revise/impact']:.3g}.", ""]
    titles = {"run": "Runs (driver sled; slipper forces over all 8 shoes)",
              "peak": "Peaks at the reference accelerometer [g]", "rms": f"RMS of the CFC{CFC} signal per window [g]",
              "srs": f"Vertical shock response spectrum (Q = {SRS_Q:g}, raw, maximax) [g]"}
    for sec, title in titles.items():
        sub = [r for r in rows if r["section"] == sec]
        if not sub:
            continue
        md += [f"## {title}", "", "| quantity | unit | axis | where | speed [m/s] | " + " | ".join(labels) + " | revise/impact |",
               "|---|---|---|---|---|" + "---|" * (len(labels) + 1)]
        for r in sub:
            md.append(f"| {r['quantity']} | {r['unit']} | {r['axis']} | {r['where']} | {_fmt(r['speed_mps'])} | "
                      + " | ".join(_fmt(r[lb]) for lb in labels) + f" | {_fmt(r['revise/impact'])} |")
        md.append("")
    md_path = out / "compare_contact_models.md"
    md_path.write_text("\n".join(md) + "\n")
    return {"csv": str(csv_path), "md": str(md_path)}


def plots(results: dict, rows: list[dict], out: Path) -> dict:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from rocketsled_mb.plots import envelope
    labels = list(results)
    r0 = results[labels[0]]
    s0 = r0.scenario
    fs, ref = s0.run.output_rate, s0.reference_accelerometer
    n = min(len(r.time) for r in results.values())
    t = r0.time[:n]
    files = {}
    fig, axs = plt.subplots(4, 1, figsize=(11, 10), sharex=True)
    for i, ax in enumerate(AXES):
        for j, lb in enumerate(labels):
            y = signals.cfc_filter(results[lb][f"accel.{ref}.{ax}"][:n], fs, CFC)
            axs[i].plot(*envelope(t, y), color=f"C{j}", lw=0.9, label=f"{lb} CFC{CFC}")
        axs[i].set_ylabel(f"{ax} [g]")
        axs[i].grid(True, alpha=0.3)
        axs[i].legend(loc="upper left", fontsize=8)
    for j, lb in enumerate(labels):
        axs[3].plot(*envelope(t, results[lb][f"accel.{ref}.vertical"][:n]), color=f"C{j}", lw=0.5, alpha=0.8, label=f"{lb} raw")
    axs[3].set_ylabel("vertical raw [g]")
    axs[3].set_xlabel("time [s]")
    axs[3].grid(True, alpha=0.3)
    axs[3].legend(loc="upper left", fontsize=8)
    sp = results[labels[0]]["driver.speed"][:n]
    fig.suptitle(f"accelerometer '{ref}', track {s0.track.spectrum} seed {s0.track.seed}; speed 0-{sp.max():.0f} m/s", fontsize=10)
    fig.tight_layout()
    files["accel"] = str(out / "accel_overlay.png")
    fig.savefig(files["accel"], dpi=100)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(7, 5))
    srs = [r for r in rows if r["section"] == "srs"]
    f = [float(r["where"].split()[0]) for r in srs]
    for j, lb in enumerate(labels):
        ax.loglog(f, [r[lb] for r in srs], "o-", ms=3, color=f"C{j}", label=lb)
    ax.set_xlabel("natural frequency [Hz]")
    ax.set_ylabel("peak absolute acceleration [g]")
    ax.set_title(f"vertical SRS, Q = {SRS_Q:g} (raw)", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    files["srs"] = str(out / "srs_overlay.png")
    fig.savefig(files["srs"], dpi=100)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(7, 5))
    win = [r for r in rows if r["section"] == "rms" and r["axis"] == "vertical"]
    for j, lb in enumerate(labels):
        ax.semilogy([r["speed_mps"] for r in win], [max(r[lb], 1e-4) for r in win], "o-", color=f"C{j}", label=lb)
    ax.set_xlabel("window mean speed [m/s]")
    ax.set_ylabel(f"vertical CFC{CFC} RMS [g]")
    ax.set_title("vertical response per window", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    files["rms"] = str(out / "rms_windows.png")
    fig.savefig(files["rms"], dpi=100)
    plt.close(fig)
    return files


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--impact", default=str(ROOT / "models" / "paper_sled.toml"), help="IMPACT reference scenario")
    p.add_argument("--revise", default=str(ROOT / "models" / "paper_sled_revise.toml"), help="revise scenario")
    p.add_argument("--seed", type=int, default=None, help="track seed for both (default: the reference's)")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="simulated time [s] (default: the scenarios')")
    p.add_argument("--window", type=float, default=0.5, metavar="S", help="RMS window [s]")
    p.add_argument("--theoretical", action="store_true", help="also run the revise scenario unrevised (revise_mode theoretical)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE", help="override for every model")
    p.add_argument("--out", default=str(ROOT / "runs" / "compare_contact_models"), help="output folder")
    p.add_argument("--no-plots", action="store_true")
    a = p.parse_args(argv)
    results = run_models(a.impact, a.revise, a.seed, a.duration, a.set, a.theoretical)
    for lb, r in results.items():
        if r.error:
            print(f"{lb}: run stopped: {r.error}", file=sys.stderr)
    rows = metrics(results, a.window)
    out = Path(a.out)
    files = write_table(rows, list(results), out)
    if not a.no_plots:
        files.update(plots(results, rows, out))
    print(Path(files["md"]).read_text())
    print("wrote", ", ".join(files.values()))
    return 0 if not any(r.error for r in results.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
