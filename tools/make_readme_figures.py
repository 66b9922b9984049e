"""Maintenance: rerun the reference scenario and regenerate the README's figures and numbers.

    .venv/bin/python tools/make_readme_figures.py

Writes tools/readme/accel_ref.png (the reference accelerometer, raw and CFC60), snapshot.png (the
sled on the rails at the moment of peak vertical acceleration, rendered offscreen) and
summary_table.txt (the table the README shows), and prints the 16-seed statistics.
"""
import json
import shutil
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rocketsled_mb import plots, record, report, scenario, signals  # noqa: E402
from rocketsled_mb.simulate import Simulation  # noqa: E402

OUT = ROOT / "tools" / "readme"
REFERENCE = ROOT / "models" / "paper_sled.toml"


def _peak(seed):
    s = scenario.load(REFERENCE, [f"track.seed={seed}"])
    r = Simulation(s).run()
    return report.summarize(r)["peaks_g"]


def main():
    OUT.mkdir(parents=True, exist_ok=True)
    s = scenario.load(REFERENCE)
    sim = Simulation(s)
    result = sim.run()
    summary = report.summarize(result)
    tmp = OUT / "_plots"
    files = plots.run_plots(result, tmp)
    for f in files.values():
        if Path(f).name.startswith("accel_"):
            shutil.copy(f, OUT / "accel_ref.png")
    shutil.rmtree(tmp, ignore_errors=True)
    v = signals.cfc_filter(result["accel.ref.vertical"], s.run.output_rate, 60)
    record.render_snapshot(sim, result, int(np.argmax(np.abs(v))), OUT / "snapshot.png")
    (OUT / "summary_table.txt").write_text(report.summary_table(summary) + "\n")
    print(report.summary_table(summary))
    with ProcessPoolExecutor(2) as ex:
        peaks = list(ex.map(_peak, range(1, 17)))
    vert = np.array([p["vertical"] for p in peaks])
    lon = np.array([p["longitudinal"] for p in peaks])
    stats = {"vertical_median": float(np.median(vert)), "vertical_p10": float(np.percentile(vert, 10)),
             "vertical_p90": float(np.percentile(vert, 90)), "longitudinal_median": float(np.median(lon)),
             "longitudinal_min": float(lon.min()), "longitudinal_max": float(lon.max())}
    (OUT / "seed_stats.json").write_text(json.dumps(stats, indent=2) + "\n")
    print(json.dumps(stats, indent=2))


if __name__ == "__main__":
    main()
