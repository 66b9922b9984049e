"""`rocketsled` command line: parses arguments and calls the public API, nothing else."""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from rocketsled_mb.errors import InputError, SimulationError


def _overrides(args) -> list[str]:
    out = list(args.set or [])
    if getattr(args, "duration", None) is not None:
        out.append(f"run.duration='{args.duration} s'")
    if getattr(args, "dt", None) is not None:
        out.append(f"run.dt='{args.dt} s'")
    return out


def _load(args):
    from rocketsled_mb import scenario
    return scenario.load(args.scenario, _overrides(args))


def cmd_build(args) -> int:
    from rocketsled_mb import api
    s = _load(args)
    out = Path(args.out) if args.out else Path(s.source).with_suffix(".xml")
    files = api.write_model(s, out)
    print(f"wrote {files['xml']} and {files['joints']}")
    return 0


def cmd_run(args) -> int:
    from rocketsled_mb import api, report
    s = _load(args)
    out = Path(args.out) if args.out else Path("runs") / f"{s.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    result, summary = api.run_and_write(s, out, record=not args.no_record, plots=not args.no_plots,
                                        progress=None if not args.quiet else False)
    print(report.summary_table(summary))
    print(f"outputs in {out}")
    return 1 if result.error else 0


def cmd_track(args) -> int:
    from rocketsled_mb import api
    if args.scenario:
        s = _load(args)
        files = api.write_track(s, args.out)
    else:
        files = api.write_track_spectrum(args.spectrum, args.length, args.seed, args.out)
    print(f"wrote {files['profile_csv']} and {files['psd_png']}")
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="rocketsled", description="Rigid-flexible rocket-sled simulation on MuJoCo")
    sub = p.add_subparsers(dest="command", required=True)

    def scen(sp, optional=False):
        if optional:
            sp.add_argument("scenario", nargs="?", help="scenario TOML file (models/*.toml)")
        else:
            sp.add_argument("scenario", help="scenario TOML file (models/*.toml)")
        sp.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE",
                        help="override a scenario value (TOML syntax, units in strings: run.dt='5e-6 s'); repeatable")

    b = sub.add_parser("build", help="generate the MJCF model and the joint map of a scenario")
    scen(b)
    b.add_argument("--out", help="MJCF path (default: next to the scenario, .xml)")
    b.set_defaults(func=cmd_build)

    r = sub.add_parser("run", help="simulate a scenario headless and write its outputs")
    scen(r)
    r.add_argument("--out", help="output folder (default runs/<scenario>-<timestamp>)")
    r.add_argument("--duration", type=float, metavar="S", help="simulated time [s] (= --set run.duration)")
    r.add_argument("--dt", type=float, metavar="S", help="time step [s] (= --set run.dt)")
    r.add_argument("--no-record", action="store_true", help="do not write the rerun recording")
    r.add_argument("--no-plots", action="store_true", help="do not write PNG plots")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.set_defaults(func=cmd_run)

    t = sub.add_parser("track", help="write a rail profile and its PSD plot")
    scen(t, optional=True)
    t.add_argument("--spectrum", default="fra5", help="spectrum name without a scenario (fra1..fra6, german-low, german-high)")
    t.add_argument("--length", type=float, default=2000.0, metavar="M", help="track length [m] without a scenario")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--out", required=True, help="output folder")
    t.set_defaults(func=cmd_track)

    from rocketsled_mb import compare, flexout, record
    compare.add_compare_parser(sub)
    record.add_replay_parser(sub)
    flexout.add_modes_parser(sub)
    try:
        from rocketsled_mb import sweep
        sweep.add_sweep_parser(sub)
    except ImportError:  # the sweep module is optional until it lands
        pass

    args = p.parse_args(argv)
    try:
        return args.func(args)
    except (InputError, SimulationError) as e:
        print(f"rocketsled: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
