"""Step cost of the reference model: bare tree, with the native plugin, and with the numpy twin as callback.

    .venv/bin/python tools/bench.py [--json] [--repeats 7] [--steps 20000] [--python-steps 400] [--full-run]

Cases, all the reference scenario (models/paper_sled.toml) at its own dt, from the rest keyframe:
  bare        the same spec with the plugin instance deleted: MuJoCo's tree alone (the sleds just fall);
  full        the model as simulated: the native plugin rocketsled.sled (contact, guides, thrust, ...);
  python_law  the bare model with contact.ReferenceLaw installed as mjcb_passive (the same law in numpy).
Each repeat times every case once, in a rotated order, so machine noise (2 shared cores) hits them alike;
medians over the repeats are reported. realtime_factor = dt / (time per step of `full`).
--full-run also times one whole reference run through Simulation(...).run() (output sampling included).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from rocketsled_mb import api, contact, model as mdl  # noqa: E402

REFERENCE = ROOT / "models" / "paper_sled.toml"


def build_cases(scenario):
    """{'bare', 'full', 'python_law'} -> (model, data, law or None)."""
    basis = None
    if scenario.flex.enabled:
        from rocketsled_mb import flex
        basis = flex.driver_modes(scenario)
    spec = mdl.build(scenario, basis).spec
    m_full = spec.compile()
    law_config = dict(spec.plugin("sled").config)
    spec.delete(spec.plugin("sled"))
    m_bare = spec.compile()
    law = contact.ReferenceLaw(m_bare, config=law_config)
    return {"bare": (m_bare, None), "full": (m_full, None), "python_law": (m_bare, law)}


def time_case(m, law, nstep: int, warmup: int) -> float:
    """Seconds per mj_step from the rest keyframe (after `warmup` steps)."""
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("rest").id)
    if law is not None:
        law.install()
    try:
        mujoco.mj_step(m, d, nstep=warmup)
        t0 = time.perf_counter()
        mujoco.mj_step(m, d, nstep=nstep)
        return (time.perf_counter() - t0) / nstep
    finally:
        if law is not None:
            contact.ReferenceLaw.uninstall()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--steps", type=int, default=20000, help="steps per timing of bare and full")
    ap.add_argument("--python-steps", type=int, default=400, help="steps per timing of python_law")
    ap.add_argument("--full-run", action="store_true", help="also time one whole reference run (Simulation.run)")
    ap.add_argument("--scenario", default=str(REFERENCE))
    a = ap.parse_args(argv)

    s = api.load(a.scenario)
    cases = build_cases(s)
    dt = float(cases["full"][0].opt.timestep)
    names = list(cases)
    samples = {n: [] for n in names}
    for r in range(a.repeats):
        order = names[r % len(names):] + names[: r % len(names)]
        for n in order:
            m, law = cases[n]
            steps = a.python_steps if law is not None else a.steps
            samples[n].append(time_case(m, law, steps, warmup=max(steps // 20, 10)) * 1e6)
    us = {n: statistics.median(v) for n, v in samples.items()}
    out = {
        "us_per_step": {n: round(us[n], 3) for n in names},
        "full_over_bare": round(us["full"] / us["bare"], 3),
        "python_over_full": round(us["python_law"] / us["full"], 1),
        "realtime_factor": round(dt / (us["full"] * 1e-6), 3),
        "plugin_us_per_step": round(us["full"] - us["bare"], 3),
        "dt_s": dt,
        "nv": int(cases["full"][0].nv),
        "repeats": a.repeats,
        "steps": {"bare": a.steps, "full": a.steps, "python_law": a.python_steps},
        "spread_us": {n: [round(min(v), 3), round(max(v), 3)] for n, v in samples.items()},
        "state": "rest keyframe (plus warm-up steps)",
        "scenario": os.path.relpath(a.scenario, ROOT),
        "mujoco": mujoco.__version__,
        "machine": f"{platform.machine()} {os.cpu_count()} cpus, {platform.python_implementation()} {platform.python_version()}",
    }
    if a.full_run:
        from rocketsled_mb.simulate import Simulation
        sim = Simulation(s)
        res = sim.run(progress=False)
        out["full_run"] = {"wall_s": round(res.wall_s, 3), "sim_s": round(res.sim_s, 6),
                           "realtime_factor": round(res.realtime_factor, 3), "error": res.error}
    if a.json:
        print(json.dumps(out))
    else:
        for n in names:
            lo, hi = out["spread_us"][n]
            print(f"{n:11s} {us[n]:10.2f} us/step   (min {lo:.2f}, max {hi:.2f}, {a.repeats} repeats)")
        print(f"full/bare {out['full_over_bare']:.2f}   python/full {out['python_over_full']:.1f}   "
              f"real-time factor (full, dt = {dt:g} s) {out['realtime_factor']:.3f}")
        if "full_run" in out:
            fr = out["full_run"]
            print(f"whole run: {fr['sim_s']:.3f} s simulated in {fr['wall_s']:.2f} s wall (real-time factor {fr['realtime_factor']:.3f})"
                  + (f"  [{fr['error']}]" if fr["error"] else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
