"""The impact-velocity -> deformation curve of the revise contact model (000 paper), for a scenario's slipper.

    .venv/bin/python tools/revise_curve.py                      # reference slipper -> models/revise_curve.csv
    .venv/bin/python tools/revise_curve.py models/paper_sled.toml --out models/revise_curve.csv \
        --speeds 0.005 0.01 0.02 0.05 0.1 0.2 0.5 1 2 5 --nx 120 --nz 40 --plane strain

One FE impact run per speed (rocketsled_mb.revise.make_curve): an elastic steel block of the
scenario's slipper length x height x width (E 2.0e11 Pa, nu 0.3, 7850 kg/m^3, the paper's steel)
dropped on the rigid rail top; the stroke (bottom minus top surface-averaged displacement) at maximum
compression. Writes the CSV (velocity_mps,deformation_m) and tools/readme/revise_curve.png (or --png), prints the
table with the 1D-bar closed form v*H/c beside it.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rocketsled_mb import revise, scenario  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("scenario", nargs="?", default=str(ROOT / "models" / "paper_sled.toml"),
                   help="scenario whose [slipper] length/width/height size the block (default: the reference)")
    p.add_argument("--out", default=str(ROOT / "models" / "revise_curve.csv"), help="CSV to write")
    p.add_argument("--png", default=str(ROOT / "tools" / "readme" / "revise_curve.png"), help="plot (PNG)")
    p.add_argument("--speeds", type=float, nargs="+", default=list(revise.DEFAULT_SPEEDS),
                   help="vertical impact speeds [m/s]")
    p.add_argument("--nx", type=int, default=120, help="elements along the length")
    p.add_argument("--nz", type=int, default=40, help="elements through the height")
    p.add_argument("--plane", choices=("strain", "stress"), default="strain")
    p.add_argument("--top-mass", type=float, default=0.0, metavar="KG",
                   help="mass spread over the block's top face (0: the bare block, as the paper)")
    a = p.parse_args(argv)
    s = scenario.load(a.scenario)
    block = revise.slipper_block(s)
    res = revise.make_curve(a.speeds, a.out, **block, nx=a.nx, nz=a.nz, plane=a.plane, top_mass=a.top_mass,
                            png=a.png)
    print(f"block L x H x W = {block['length']} x {block['height']} x {block['width']} m, plane {a.plane}, "
          f"{a.nx}x{a.nz} quads, dt {res['dt_s']:.3e} s, H/c = {res['bar_time_s'] * 1e6:.2f} us")
    print(f"{'v [mm/s]':>10} {'stroke [um]':>12} {'v*H/c [um]':>11} {'ratio':>7} {'t_peak [us]':>11} {'contact [us]':>12}")
    for v, d, b, r, tp, tc in zip(res["velocity_mps"], res["deformation_m"], res["closed_form_m"], res["ratio_to_bar"],
                                  res["t_peak_s"], res["t_contact_s"]):
        print(f"{v * 1e3:10.4g} {d * 1e6:12.5g} {b * 1e6:11.5g} {r:7.4f} {tp * 1e6:11.2f} {tc * 1e6:12.2f}")
    print("wrote", ", ".join(res["files"].values()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
