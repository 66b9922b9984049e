"""The public API: everything the CLI does is one of these calls, so a script can do it too."""
from __future__ import annotations

from pathlib import Path

from rocketsled_mb import model as mdl, report, scenario as sc, track
from rocketsled_mb.simulate import RunResult, Simulation


def load(path, overrides=()) -> sc.Scenario:
    """Scenario from a TOML file with `section.key=value` overrides."""
    return sc.load(path, overrides)


def write_model(s: sc.Scenario, out_xml) -> dict:
    """Generated MJCF and joint map of a scenario (models/<name>.xml, .joints.json)."""
    basis = None
    if s.flex.enabled:
        from rocketsled_mb import flex
        basis = flex.driver_modes(s)
    return mdl.write_outputs(s, Path(out_xml), basis)


def run(s: sc.Scenario, duration: float | None = None, progress: bool | None = False) -> RunResult:
    """Run a scenario headless; channels as arrays in the result."""
    return Simulation(s).run(duration=duration, progress=progress)


def run_and_write(s: sc.Scenario, out_dir, record: bool = True, plots: bool = True, progress=None):
    """Simulate and write everything of the run into out_dir: (result, summary).

    summary.json, timeseries.csv, plots (PNG), recording.rrd (rerun, unless record=False) and, with
    a flexible driver sled, its deformed shapes and load export at the 4 instants of largest strain
    energy. The summary reports the recording's share of the wall time and its size.
    """
    sim = Simulation(s)
    result = sim.run(progress=progress)
    extra = {}
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if record and len(result.time) > 1:
        from rocketsled_mb import record as rec
        info = rec.write_recording(result, sim, out / "recording.rrd")
        extra["recording"] = {"path": info["path"], "bytes": info["bytes"], "wall_s": info["seconds"],
                              "share_of_run_wall": info["seconds"] / max(result.wall_s, 1e-9),
                              "bytes_per_simulated_s": info["bytes"] / max(result.sim_s, 1e-9)}
    if sim.built.modal is not None and len(result.time) > 10:
        from rocketsled_mb import flexout
        extra["flex"] = flexout.write_flex_outputs(sim, result, out / "flex")
    summary = report.write_run(result, out, plots=plots, extra=extra)
    return result, summary


def write_track(s: sc.Scenario, out_dir) -> dict:
    """The scenario's rail profile (as the contact law sees it) and its PSD plot."""
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    spectrum = s.track.spectrum if s.track.spectrum in track.SPECTRA else None
    return track.write_track_outputs(mdl.rail_profile(s), out_dir, spectrum, tuple(s.track.band))


def write_track_spectrum(spectrum: str, length_m: float, seed: int, out_dir, band_m=(1.524, 304.8)) -> dict:
    """A profile realisation of a named spectrum without a scenario."""
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    prof = track.make_profile(spectrum, length_m, seed, band_m=band_m, x0=0.0)
    return track.write_track_outputs(prof, out_dir, spectrum if spectrum in track.SPECTRA else None, band_m)
