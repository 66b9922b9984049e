"""Monte Carlo and parameter sweeps: a base scenario x swept parameters x track seeds, run in parallel.

A sweep file (TOML) names a base scenario, the seeds and the swept parameters:

    scenario = "../paper_sled.toml"         # relative to this file
    seeds = 32                              # seeds 0..31 (track.seed), or a list [1, 5, 9]
    overrides = ["run.duration='1 s'"]      # `--set` assignments applied to every case
    [parameters]
    "slipper.vertical_clearance" = ["2 mm", "3 mm", "5 mm"]           # a list of values ...
    "contact.mu_dynamic" = {start = 0.2, stop = 0.4, num = 3}          # ... or a range
    "thrust.motors" = ["../motors/reference_motor.csv", "other.csv"]   # motor tables (replace motors[0].file)

The cases are the cartesian product of the parameter values times the seeds (seeds innermost).
Every case is one ordinary run (`Simulation(s).run()` + `report.summarize`), so a case's summary is
bit for bit the one a lone run of the same scenario gives, whichever engine ran it.

Outputs in the sweep folder:
  cases/case-<key>.json   one per finished case, written atomically as it completes (the key is a
                          hash of the case's scenario, parameter values and seed, so `--resume`
                          skips exactly the finished cases, also after seeds or values are added)
  sweep.json              the sweep definition and its case list
  sweep.csv, sweep.parquet  one row per case: parameters, status, error, peaks and the rest
  sweep_summary.json      mean, P50, P95, max of every metric per parameter value and overall
  motors.csv              side-by-side motor comparison when thrust.motors is swept
  plots/*.png             peak histograms and CDFs, peak vs each parameter, motor bars

Engines, chosen by measurement (2-core VM, sweep_throughput on 0.5 s cases, quiet samples only):
`mujoco.mj_step` releases the GIL (a Python thread runs at full speed beside it), but
`Simulation.run` holds the GIL for about 15 % of its CPU time (its Python between the short
mj_step calls at the 20 kHz output rate), so threads contend: 2 threads gave 1.4-1.7x one, 2
worker processes 1.9-2.1x (the hardware gives 2.0x for two independent processes). The default
`process` engine runs the cases on forked worker processes, one case at a time per worker (a
crash is that case's recorded error; Ctrl-C terminates them); `thread` runs them on threads of
this process; `dask` as tasks on a Dask cluster (`--dask ADDRESS` or `--dask local`). All run
OpenBLAS single-threaded during cases: its threads only fought the other workers'.
"""
from __future__ import annotations

import argparse
import csv
import dataclasses
import datetime as _dt
import difflib
import hashlib
import itertools
import json
import math
import os
import re
import socket
import sys
import threading
import time
import traceback
import typing
from pathlib import Path

import numpy as np

from rocketsled_mb import scenario as sc
from rocketsled_mb.errors import InputError

SWEEP_KEYS = ("scenario", "name", "description", "seeds", "parameters", "overrides")
MOTORS_KEY = "thrust.motors"
SEED_KEY = "track.seed"
ENGINES = ("auto", "process", "thread")
DEFAULT_ENGINE = "process"   # by measurement (module docstring): ~1.9x on 2 cores vs ~1.6x for threads
STAT_PERCENTILES = (50, 95)
DASK_INSTALL = 'pip install "rocketsled-mb[dask]"  (or: pip install "dask[distributed]")'
_INTERRUPTED = "interrupted"


class DaskMissingError(InputError):
    """`--dask` without dask installed: says how to install it."""

    def __init__(self, address):
        super().__init__("--dask", address, f"dask.distributed installed: {DASK_INSTALL}")
        self.args = (f"--dask {address}: dask.distributed is not installed; install it with {DASK_INSTALL}",)


# ---------------------------------------------------------------- the sweep definition

@dataclasses.dataclass(frozen=True)
class Parameter:
    """One swept scenario field: its dotted path, the values as written (TOML) and their labels."""
    key: str
    values: tuple           # TOML values as written ("2 mm", 0.3, "motors/a.csv")
    labels: tuple           # str of each value: the table column and plot labels
    unit: str | None = None  # the scenario field's SI unit (None: not a quantity)

    @property
    def is_motor(self) -> bool:
        return self.key == MOTORS_KEY


@dataclasses.dataclass(frozen=True)
class Case:
    index: int
    params: dict            # key -> label
    seed: int
    key: str                # content hash: the case file's name

    @property
    def file_name(self) -> str:
        return f"case-{self.key}.json"


@dataclasses.dataclass
class Sweep:
    name: str
    source: str                     # the sweep file (or the scenario file for a seeds-only sweep)
    scenario_path: Path
    base_raw: dict                  # the base scenario as TOML, overrides applied
    parameters: tuple[Parameter, ...]
    seeds: tuple[int, ...]
    overrides: tuple[str, ...]
    description: str = ""

    def cases(self) -> list[Case]:
        combos = itertools.product(*[range(len(p.values)) for p in self.parameters])
        out = []
        base_hash = _hash(self.base_raw)
        for combo in combos:
            params = {p.key: p.labels[j] for p, j in zip(self.parameters, combo)}
            for seed in self.seeds:
                key = _hash({"base": base_hash, "params": params, "seed": seed})
                out.append(Case(index=len(out), params=params, seed=seed, key=key))
        return out

    def raw_for(self, case: Case) -> dict:
        """The case's scenario as a raw TOML dict (parameters and seed applied, not yet validated)."""
        raw = sc._deepcopy(self.base_raw)
        for p in self.parameters:
            value = p.values[p.labels.index(case.params[p.key])]
            if p.is_motor:
                motors = raw.setdefault("thrust", {}).setdefault("motors", [{}])
                if not motors:
                    motors.append({})
                motors[0]["file"] = str(_motor_path(self, value))
            else:
                _assign(raw, p.key, value)
        _assign(raw, SEED_KEY, int(case.seed))
        return raw

    def scenario(self, case: Case) -> sc.Scenario:
        """The case's validated scenario (raises InputError for a bad parameter value)."""
        return sc.parse(self.raw_for(case), source=str(self.scenario_path))

    def task(self, case: Case) -> dict:
        """What a worker needs to run the case (plain data: picklable, sent to processes and Dask)."""
        return {"case": case.file_name[:-5], "key": case.key, "index": case.index, "params": dict(case.params),
                "seed": case.seed, "source": str(self.scenario_path), "raw": self.raw_for(case)}

    def describe(self) -> dict:
        return {"name": self.name, "source": self.source, "scenario": str(self.scenario_path),
                "description": self.description, "seeds": list(self.seeds), "overrides": list(self.overrides),
                "parameters": {p.key: list(p.labels) for p in self.parameters}}


def _hash(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _motor_path(sw: Sweep, value) -> Path:
    p = Path(value)
    return p if p.is_absolute() else (Path(sw.source).resolve().parent / p).resolve()


def _assign(raw: dict, key: str, value) -> None:
    node = raw
    parts = key.split(".")
    for p in parts[:-1]:
        node = node.setdefault(p, {})
    node[parts[-1]] = value


def _field(key: str, where: str):
    """The scenario dataclass field a dotted path names (InputError naming the nearest key if none)."""
    parts = key.split(".")
    cls = sc.Scenario
    for i, part in enumerate(parts):
        fields = {f.name: f for f in dataclasses.fields(cls)}
        if part not in fields:
            m = difflib.get_close_matches(part, list(fields), n=1)
            hint = f" (did you mean '{'.'.join(parts[:i] + [m[0]])}'?)" if m else ""
            raise InputError(where, key, f"a dotted scenario field such as slipper.vertical_clearance{hint}")
        typ = typing.get_type_hints(cls)[part]
        if i < len(parts) - 1:
            if not dataclasses.is_dataclass(typ):
                raise InputError(where, key, f"a field path ('{'.'.join(parts[:i + 1])}' is a value, not a section)")
            cls = typ
        else:
            if dataclasses.is_dataclass(typ):
                raise InputError(where, key, "a value, not a whole section")
            if (cls.__name__, part) in sc._LIST_ITEMS:
                raise InputError(where, key, "a single field (arrays of tables are not sweepable; thrust.motors "
                                             "is, with motor CSV files as values)")
            return fields[part]
    raise InputError(where, key, "a field path")  # pragma: no cover


_NUMBER_UNIT = re.compile(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*(.*?)\s*$")


def _range_values(spec: dict, where: str) -> list:
    """{start, stop, num}: num values from start to stop inclusive, in start's unit."""
    extra = set(spec) - {"start", "stop", "num"}
    if extra or not {"start", "stop", "num"} <= set(spec):
        raise InputError(where, spec, "a list of values or a range {start = ..., stop = ..., num = N}")
    num = spec["num"]
    if isinstance(num, bool) or not isinstance(num, int) or num < 1:
        raise InputError(f"{where}.num", num, "an integer >= 1")
    a, b = spec["start"], spec["stop"]
    if isinstance(a, bool) or isinstance(b, bool):
        raise InputError(where, spec, "numbers or quantity strings for start and stop")
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        vals = np.linspace(float(a), float(b), num)
        if isinstance(a, int) and isinstance(b, int) and np.all(vals == np.round(vals)):
            return [int(v) for v in vals]
        return [float(f"{v:.12g}") for v in vals]
    if not (isinstance(a, str) and isinstance(b, str)):
        raise InputError(where, spec, "start and stop both numbers or both quantity strings (\"2 mm\")")
    from rocketsled_mb.units import UREG
    m = _NUMBER_UNIT.match(a)
    if not m:
        raise InputError(f"{where}.start", a, "a quantity string such as \"2 mm\"")
    unit = m.group(2)
    try:
        qa = float(m.group(1))
        qb = float(UREG.Quantity(b).to(unit).magnitude) if unit else float(b)
    except Exception:
        raise InputError(f"{where}.stop", b, f"a quantity convertible to the unit of start ({unit or 'plain number'})") from None
    return [f"{v:.12g} {unit}".strip() for v in np.linspace(qa, qb, num)]


def _label(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    return str(v)


def _parse_parameters(table, where: str, sweep_dir: Path) -> tuple[Parameter, ...]:
    if not isinstance(table, dict):
        raise InputError(where, table, "a table [parameters] of \"section.key\" = [values]")
    out = []
    for key, spec in table.items():
        w = f"{where}.{key}"
        if key == SEED_KEY:
            raise InputError(w, spec, "no track.seed parameter: the seeds are given by `seeds` (or --seeds)")
        if isinstance(spec, dict):
            values = _range_values(spec, w)
        elif isinstance(spec, list) and spec:
            values = list(spec)
        else:
            raise InputError(w, spec, "a non-empty list of values or a range {start, stop, num}")
        if key == MOTORS_KEY:
            for i, v in enumerate(values):
                if not isinstance(v, str):
                    raise InputError(f"{w}[{i}]", v, "a motor CSV file (path relative to the sweep file)")
                p = Path(v) if Path(v).is_absolute() else sweep_dir / v
                if not p.is_file():
                    raise InputError(f"{w}[{i}]", v, f"an existing motor CSV file (looked at {p})")
            unit = None
        else:
            f = _field(key, w)
            unit = f.metadata.get("unit")
        labels = tuple(_label(v) for v in values)
        if len(set(labels)) != len(labels):
            raise InputError(w, values, "distinct values")
        out.append(Parameter(key=key, values=tuple(values), labels=labels, unit=unit or None))
    return tuple(out)


def _parse_seeds(seeds, where: str) -> tuple[int, ...]:
    if isinstance(seeds, bool):
        raise InputError(where, seeds, "a number of seeds N (seeds 0..N-1) or a list of integer seeds")
    if isinstance(seeds, int):
        if seeds < 1:
            raise InputError(where, seeds, "a number of seeds >= 1")
        return tuple(range(seeds))
    if isinstance(seeds, list) and seeds and all(isinstance(s, int) and not isinstance(s, bool) for s in seeds):
        if len(set(seeds)) != len(seeds):
            raise InputError(where, seeds, "distinct seeds")
        return tuple(seeds)
    raise InputError(where, seeds, "a number of seeds N (seeds 0..N-1) or a non-empty list of integer seeds")


def load_sweep(path, seeds=None, overrides=(), parameters: dict | None = None) -> Sweep:
    """A sweep from a sweep file, or a seeds-only sweep of a scenario file.

    `seeds` (an int N or a list) replaces the file's; `overrides` (`section.key=value`, as
    `--set`) are applied after the file's own; `parameters` ({key: values or range}) adds to or
    replaces the file's. The base scenario is validated here; a bad value of one case is not (it
    becomes that case's recorded error).
    """
    path = Path(path)
    raw = sc.read_toml(path, "sweep", "an existing sweep or scenario TOML file")
    is_sweep = isinstance(raw.get("scenario"), str) and "run" not in raw
    if is_sweep:
        for k in raw:
            if k not in SWEEP_KEYS:
                m = difflib.get_close_matches(k, SWEEP_KEYS, n=1)
                raise InputError(f"{path.name}: {k}", raw[k],
                                 f"a sweep-file key ({', '.join(SWEEP_KEYS)}){f' (did you mean {m[0]!r}?)' if m else ''}")
        scen_path = Path(raw["scenario"])
        if not scen_path.is_absolute():
            scen_path = path.parent / scen_path
        file_overrides = raw.get("overrides", [])
        if not isinstance(file_overrides, list) or not all(isinstance(o, str) for o in file_overrides):
            raise InputError("overrides", file_overrides, 'a list of "section.key=value" strings')
        params_raw = dict(raw.get("parameters", {}))
        file_seeds = raw.get("seeds", 1)
        name = raw.get("name", path.stem)
        description = raw.get("description", "")
    else:
        scen_path, file_overrides, params_raw = path, [], {}
        file_seeds, name, description = None, None, ""
    base = sc.read_toml(scen_path, "scenario", "an existing scenario TOML file")
    all_overrides = tuple(file_overrides) + tuple(overrides)
    for a in all_overrides:
        sc.apply_override(base, a)
    base_s = sc.parse(base, source=str(scen_path))       # the base scenario must be valid as it is
    if name is None:
        name = f"{base_s.name}-seeds"
    if parameters:
        params_raw.update(parameters)
    if seeds is not None:
        seed_t = _parse_seeds(seeds if not isinstance(seeds, tuple) else list(seeds), "--seeds")
    elif file_seeds is not None:
        seed_t = _parse_seeds(file_seeds, "seeds")
    else:
        seed_t = (base_s.track.seed,)
    return Sweep(name=str(name), source=str(path), scenario_path=scen_path, base_raw=base,
                 parameters=_parse_parameters(params_raw, "parameters", path.parent), seeds=seed_t,
                 overrides=all_overrides, description=str(description))


# ---------------------------------------------------------------- one case

def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="milliseconds")


def metrics(summary: dict) -> dict:
    """The flat per-case numbers of a run summary: CFC60 peaks per accelerometer and axis, and the rest."""
    out = {}
    for acc, per in summary.get("accelerometers", {}).items():
        for axis, v in per["cfc60"].items():
            out[f"peak_{acc}_{axis}_g"] = v
    for k in ("max_slipper_force_N", "final_speed_mps", "max_speed_mps", "distance_m", "max_penetration_m",
              "max_thrust_N", "duration_s", "wall_s", "realtime_factor"):
        out[k] = summary.get(k)
    return out


def run_case(task: dict) -> dict:
    """Run one case (a `Sweep.task` dict) and return its record; never raises for a failed case.

    A bad parameter value (InputError), any exception and a run that stopped with an error
    (`result.error`) all give a record with status "failed" and the error. A run interrupted by
    KeyboardInterrupt gives status "interrupted": it is not a result and is never saved.
    """
    from rocketsled_mb import report
    from rocketsled_mb.simulate import Simulation
    rec = {"case": task["case"], "key": task["key"], "index": task["index"], "params": task["params"],
           "seed": task["seed"], "status": "ok", "error": None, "error_type": None, "traceback": None,
           "summary": None, "metrics": None, "started_utc": _now(), "host": socket.gethostname(),
           "pid": os.getpid(), "thread": threading.current_thread().name}
    t0 = time.perf_counter()
    try:
        s = sc.parse(task["raw"], source=task["source"])
        result = Simulation(s).run(progress=False)
        if result.error and result.error.startswith("interrupted"):
            rec["status"] = _INTERRUPTED
        else:
            summary = report.summarize(result)
            rec["summary"] = summary
            rec["metrics"] = metrics(summary)
            if result.error:
                rec.update(status="failed", error=result.error, error_type="SimulationError")
    except KeyboardInterrupt:
        rec["status"] = _INTERRUPTED
    except Exception as e:  # noqa: BLE001 - every failure of a case is that case's result
        rec.update(status="failed", error=f"{type(e).__name__}: {e}", error_type=type(e).__name__,
                   traceback=traceback.format_exc())
    rec["elapsed_s"] = time.perf_counter() - t0
    rec["finished_utc"] = _now()
    return rec


def _atomic_write_json(path: Path, obj) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{threading.get_ident()}.tmp")
    with open(tmp, "w") as f:
        json.dump(obj, f, indent=1)
        f.write("\n")
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


# ---------------------------------------------------------------- engines

_BLAS_FUNCS = (("openblas_set_num_threads", "openblas_get_num_threads"),
               ("openblas_set_num_threads64_", "openblas_get_num_threads64_"),
               ("scipy_openblas_set_num_threads", "scipy_openblas_get_num_threads"),
               ("scipy_openblas_set_num_threads64_", "scipy_openblas_get_num_threads64_"))
_blas_libs: dict = {}   # path -> (set, get) or None


def _blas_controls() -> list:
    """(set, get) thread-count functions of every OpenBLAS loaded in this process (numpy's, scipy's)."""
    import ctypes
    try:
        with open("/proc/self/maps") as f:
            paths = sorted({ln.split()[-1] for ln in f if "openblas" in ln.lower() and "/" in ln})
    except OSError:  # pragma: no cover - not Linux
        paths = []
    for path in paths:
        if path in _blas_libs:
            continue
        _blas_libs[path] = None
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for s, g in _BLAS_FUNCS:
            if hasattr(lib, s) and hasattr(lib, g):
                setter, getter = getattr(lib, s), getattr(lib, g)
                setter.argtypes, setter.restype, getter.restype = [ctypes.c_int], None, ctypes.c_int
                _blas_libs[path] = (setter, getter)
                break
    return [_blas_libs[p] for p in paths if _blas_libs.get(p)]


class single_threaded_blas:
    """Context: OpenBLAS on one thread (restored after).

    A case's dense algebra (modal solve, rail profile) is small: OpenBLAS's threads only contend
    with the other workers' (measured on 2 cores: modal solve 0.04 s single-threaded, 0.05 to
    0.18 s on two threads beside a second case). Results are the same bit for bit (the tests
    compare sweep cases with lone runs on default threads).
    """

    def __enter__(self):
        self.saved = [(s, g()) for s, g in _blas_controls()]
        for s, _ in self.saved:
            s(1)
        return self

    def __exit__(self, *exc):
        for s, n in self.saved:
            s(n)


def available_workers() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


class ThreadEngine:
    """Cases on threads of this process (one alone: on the calling thread).

    mj_step releases the GIL; the run loop's Python between its mj_step calls does not, which is
    what limits this engine (see sweep_throughput). An interruption (Ctrl-C, or the consumer
    stopping) abandons the running cases: a KeyboardInterrupt is raised in their threads, which
    Simulation.run turns into an interrupted result that is not saved.
    """
    name = "thread"

    def __init__(self, workers: int):
        self.workers = max(1, int(workers))
        self._lock = threading.Lock()
        self._running: dict[int, str] = {}
        self.leftover: list[dict] = []   # cases that finished while imap was being stopped

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self):
        pass

    def _guarded(self, task):
        tid = threading.get_ident()
        rec = None
        try:
            with self._lock:
                self._running[tid] = task["case"]
            rec = run_case(task)
        except KeyboardInterrupt:
            pass
        while True:   # deregister; an interrupt that arrives meanwhile is cleared with the registration
            try:
                with self._lock:
                    self._running.pop(tid, None)
                    _async_raise(tid, None)
                break
            except KeyboardInterrupt:
                continue
        return rec if rec is not None else {"case": task["case"], "status": _INTERRUPTED}

    def _interrupt_running(self):
        with self._lock:
            for tid in self._running:
                _async_raise(tid, KeyboardInterrupt)

    def imap(self, tasks):
        with single_threaded_blas():
            yield from self._imap(list(tasks))

    def _imap(self, tasks):
        if self.workers == 1 or len(tasks) <= 1:
            for t in tasks:
                rec = run_case(t)
                if rec["status"] == _INTERRUPTED:
                    raise KeyboardInterrupt
                yield rec
            return
        from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
        ex = ThreadPoolExecutor(self.workers, thread_name_prefix="sweep")
        pending = {ex.submit(self._guarded, t) for t in tasks}
        done: set = set()
        try:
            while pending:
                finished, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
                done |= finished
                while done:
                    rec = done.pop().result()
                    if rec["status"] != _INTERRUPTED:
                        yield rec
        finally:
            for f in pending:
                f.cancel()
            self._interrupt_running()
            ex.shutdown(wait=True, cancel_futures=True)
            for f in done | pending:
                if f.done() and not f.cancelled() and f.exception() is None and f.result()["status"] != _INTERRUPTED:
                    self.leftover.append(f.result())


def _async_raise(tid: int, exc) -> None:
    import ctypes
    ctypes.pythonapi.PyThreadState_SetAsyncExc(ctypes.c_ulong(tid), ctypes.py_object(exc) if exc else None)


def _block_sigint():
    import signal
    if hasattr(signal, "pthread_sigmask") and threading.current_thread() is threading.main_thread():
        return signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    return None


def _restore_mask(mask) -> None:
    import signal
    if mask is not None:
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)


def _worker_main(conn):
    """A process engine worker: runs the cases it receives until told to stop (None) or orphaned."""
    import signal
    signal.signal(signal.SIGINT, signal.SIG_IGN)   # the parent decides about interruptions
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})   # blocked by the parent around fork
    while True:
        try:
            task = conn.recv()
        except (EOFError, OSError):
            break
        if task is None:
            break
        with single_threaded_blas():
            rec = run_case(task)
        conn.send(rec)
    conn.close()


_SIGNALS = {9: "SIGKILL", 11: "SIGSEGV", 6: "SIGABRT", 7: "SIGBUS", 15: "SIGTERM", 8: "SIGFPE"}


class _Worker:
    def __init__(self, ctx):
        self.conn, child = ctx.Pipe(duplex=True)
        self.proc = ctx.Process(target=_worker_main, args=(child,), name="sweep-worker", daemon=True)
        # a Ctrl-C during fork would hit an at-fork handler, which swallows it: hold it until after
        old_mask = _block_sigint()
        try:
            self.proc.start()
        finally:
            _restore_mask(old_mask)
        child.close()
        self.task = None

    def stop(self, kill: bool):
        try:
            if kill:
                self.proc.terminate()
            else:
                self.conn.send(None)
        except (OSError, ValueError):
            pass
        self.proc.join(timeout=None if kill else 10)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join()
        self.conn.close()


class ProcessEngine:
    """Cases on worker processes forked from this one (which has the package imported).

    Each worker runs one case at a time, so a crash (a segfault in native code) is known to be
    that case's: it is recorded as the case's error and a fresh worker takes over. An
    interruption terminates the workers that are running cases (those cases are not saved).
    """
    name = "process"

    def __init__(self, workers: int):
        import multiprocessing as mp
        self.workers = max(1, int(workers))
        self.leftover: list[dict] = []
        self._idle: list[_Worker] = []
        # import here what a case imports on first use, so that no worker pays for it
        from rocketsled_mb import flex, modal, report, signals, simulate  # noqa: F401
        # fork: the child has everything imported already and does not re-run the caller's main
        # module (forkserver and spawn do, which re-runs an unguarded user script in every worker)
        if sys.platform.startswith("linux"):
            self.ctx = mp.get_context("fork")
        else:  # pragma: no cover - macOS/Windows: spawn (the main module needs `if __name__ == "__main__":`)
            self.ctx = mp.get_context("spawn")

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self):
        while self._idle:
            self._idle.pop().stop(kill=False)

    def imap(self, tasks):
        from multiprocessing.connection import wait
        queue = list(tasks)[::-1]
        busy: list[_Worker] = []
        try:
            while queue or busy:
                while queue and len(busy) < self.workers:
                    w = self._idle.pop() if self._idle else _Worker(self.ctx)
                    w.task = queue.pop()
                    try:
                        w.conn.send(w.task)
                    except OSError:           # an idle worker that died meanwhile: a fresh one
                        w.stop(kill=True)
                        w2 = _Worker(self.ctx)
                        w2.task, w = w.task, w2
                        w.conn.send(w.task)
                    busy.append(w)
                ready = set(wait([w.conn for w in busy] + [w.proc.sentinel for w in busy], timeout=1.0))
                for w in list(busy):
                    if w.conn not in ready and w.proc.sentinel not in ready:
                        continue
                    rec = None
                    if w.conn.poll():
                        try:
                            rec = w.conn.recv()
                        except (EOFError, OSError):
                            rec = None
                    elif w.proc.sentinel not in ready:
                        continue
                    busy.remove(w)
                    t, w.task = w.task, None
                    if rec is None:
                        w.proc.join()
                        code = w.proc.exitcode
                        why = f"signal {_SIGNALS.get(-code, -code)}" if code is not None and code < 0 else f"exit code {code}"
                        w.conn.close()
                        rec = {"case": t["case"], "key": t["key"], "index": t["index"], "params": t["params"],
                               "seed": t["seed"], "status": "failed", "error_type": "WorkerDied",
                               "error": f"the worker process running this case died ({why})", "traceback": None,
                               "summary": None, "metrics": None, "finished_utc": _now()}
                    else:
                        self._idle.append(w)
                    yield rec
        finally:
            for w in busy:
                try:
                    if w.conn.poll():                      # finished while we were stopping: keep it
                        self.leftover.append(w.conn.recv())
                except (EOFError, OSError):
                    pass
                w.stop(kill=True)


class DaskEngine:
    """Cases as tasks on a Dask cluster: `address` of a scheduler, or "local" for a LocalCluster on 127.0.0.1.

    Workers need this package installed and the scenario's files (motor, track, drag tables) at
    the same paths (a shared filesystem); results come back to this process, which saves them.
    """
    name = "dask"

    def __init__(self, address: str, workers: int):
        try:
            from dask.distributed import Client, LocalCluster
        except ImportError:
            raise DaskMissingError(address) from None
        self.address = address
        self.workers = max(1, int(workers))
        self.leftover: list[dict] = []
        self.cluster = None
        if address == "local":
            self.cluster = LocalCluster(n_workers=self.workers, threads_per_worker=1, processes=True,
                                        host="127.0.0.1", dashboard_address=None, scheduler_port=0)
            self.client = Client(self.cluster)
        else:
            try:
                self.client = Client(address, timeout="30s")
            except OSError as e:
                raise InputError("--dask", address, f"a reachable Dask scheduler address ({e})") from None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self):
        try:
            self.client.close()
        finally:
            if self.cluster is not None:
                self.cluster.close()

    def imap(self, tasks):
        from dask.distributed import as_completed
        tasks = list(tasks)
        token = f"{os.getpid()}-{time.time_ns()}"
        futs = {}
        yielded = set()
        for t in tasks:
            f = self.client.submit(run_case, t, key=f"rocketsled-case-{t['key']}-{token}", pure=False)
            futs[f.key] = (f, t)
        try:
            for f in as_completed([f for f, _ in futs.values()]):
                t = futs[f.key][1]
                yielded.add(f.key)
                try:
                    rec = f.result()
                except Exception as e:  # noqa: BLE001 - e.g. KilledWorker: the case's error
                    rec = {"case": t["case"], "key": t["key"], "index": t["index"], "params": t["params"],
                           "seed": t["seed"], "status": "failed", "error_type": type(e).__name__,
                           "error": f"dask: {type(e).__name__}: {e}", "traceback": None,
                           "summary": None, "metrics": None, "finished_utc": _now()}
                if rec["status"] != _INTERRUPTED:
                    yield rec
        finally:
            for k, (f, _) in futs.items():
                if k not in yielded and f.status == "finished":
                    rec = f.result()
                    if rec["status"] != _INTERRUPTED:
                        self.leftover.append(rec)
            self.client.cancel([f for f, _ in futs.values()])


def make_engine(engine: str = "auto", workers: int | None = None, dask: str | None = None):
    workers = available_workers() if workers is None else int(workers)
    if workers < 1:
        raise InputError("--threads", workers, "a number of workers >= 1")
    if dask:
        return DaskEngine(dask, workers)
    if engine not in ENGINES:
        raise InputError("engine", engine, f"one of {', '.join(ENGINES)}")
    if engine == "auto":
        engine = DEFAULT_ENGINE
    return ThreadEngine(workers) if engine == "thread" else ProcessEngine(workers)


# ---------------------------------------------------------------- running a sweep

@dataclasses.dataclass
class SweepResult:
    out_dir: Path
    cases: list[Case]
    records: dict            # case file stem -> record (every finished case, this call's and earlier)
    computed: list[str]      # cases this call ran
    skipped: list[str]       # cases found finished (resume)
    missing: list[str]       # cases not finished (interrupted, or max_cases reached)
    summary: dict | None = None
    engine: str = ""

    @property
    def failed(self) -> list[str]:
        return [k for k, r in self.records.items() if r["status"] != "ok"]

    @property
    def complete(self) -> bool:
        return not self.missing


def _read_records(cases_dir: Path, cases: list[Case]) -> dict:
    out = {}
    for c in cases:
        f = cases_dir / c.file_name
        if not f.is_file():
            continue
        try:
            rec = json.loads(f.read_text())
        except (json.JSONDecodeError, OSError):
            continue
        if rec.get("key") == c.key and rec.get("status") in ("ok", "failed"):
            out[f.stem] = rec
    return out


def run_sweep(sweep: Sweep, out_dir, *, workers: int | None = None, engine: str = "auto", dask: str | None = None,
              resume: bool = False, retry_failed: bool = False, plots: bool = True, max_cases: int | None = None,
              log=None) -> SweepResult:
    """Run every case not yet finished in out_dir, saving each as it completes; then collect.

    resume: skip the cases whose files are in out_dir/cases (failed ones too, unless
    retry_failed); without it an out_dir that already has results of this sweep is an error.
    max_cases: stop after this many cases finished in this call (the rest stay missing, as after
    an interruption; for tests). log: a callable taking one line per finished case.
    Ctrl-C (or max_cases): the running cases are abandoned (recomputed by a resume), every finished
    one is saved (also one that finished while stopping), the tables are written for them, and
    KeyboardInterrupt is raised.
    """
    out = Path(out_dir)
    cases_dir = out / "cases"
    cases = sweep.cases()
    existing = _read_records(cases_dir, cases) if cases_dir.is_dir() else {}
    if existing and not resume:
        raise InputError("--out", str(out), f"a folder without results of this sweep ({len(existing)} finished "
                                            "cases are there): add --resume to continue it, or choose another --out")
    cases_dir.mkdir(parents=True, exist_ok=True)
    for tmp in cases_dir.glob(".*.tmp"):     # a write cut short by a kill: never a result
        tmp.unlink(missing_ok=True)
    if retry_failed:
        existing = {k: r for k, r in existing.items() if r["status"] == "ok"}
    todo = [c for c in cases if c.file_name[:-5] not in existing]
    by_stem = {c.file_name[:-5]: c for c in cases}
    _atomic_write_json(out / "sweep.json", {**sweep.describe(), "cases": [
        {"case": c.file_name[:-5], "index": c.index, "params": c.params, "seed": c.seed} for c in cases]})
    log = log or (lambda line: None)
    records = dict(existing)
    computed = []
    eng = make_engine(engine, workers, dask)
    log(f"sweep {sweep.name}: {len(cases)} cases, {len(existing)} finished before, {len(todo)} to run "
        f"on {eng.name} x {eng.workers}")
    foreign = len({f.name for f in cases_dir.glob("case-*.json")} - {c.file_name for c in cases})
    if foreign:
        log(f"note: {foreign} case files in {cases_dir} are of another sweep definition (other scenario, "
            "overrides or values): not used")
    interrupted = False

    def save(rec):
        rec["engine"] = eng.name
        _atomic_write_json(cases_dir / f"{rec['case']}.json", rec)
        records[rec["case"]] = rec
        computed.append(rec["case"])
        log(_case_line(len(records), len(cases), by_stem[rec["case"]], rec))

    try:
        with eng:
            gen = eng.imap(sweep.task(c) for c in todo)
            try:
                for rec in gen:
                    save(rec)
                    if max_cases is not None and len(computed) >= max_cases:
                        break
            finally:
                gen.close()
                for rec in eng.leftover:     # finished while stopping: saved, not recomputed
                    save(rec)
    except KeyboardInterrupt:
        interrupted = True
    missing = [c.file_name[:-5] for c in cases if c.file_name[:-5] not in records]
    res = SweepResult(out_dir=out, cases=cases, records=records, computed=computed,
                      skipped=list(existing), missing=missing, engine=eng.name)
    res.summary = collect(sweep, out, records=records, plots=plots and not interrupted)
    if interrupted:
        log(f"interrupted: {len(records)} of {len(cases)} cases finished and saved; run again with --resume")
        raise KeyboardInterrupt
    return res


def _num(x, digits=2) -> str:
    return "n/a" if x is None or not np.isfinite(x) else f"{x:.{digits}f}"


def _case_line(n, total, case: Case, rec: dict) -> str:
    what = ", ".join(f"{k}={v}" for k, v in case.params.items())
    what = f"{what}, seed {case.seed}" if what else f"seed {case.seed}"
    if rec["status"] == "ok":
        s = rec["summary"]
        p = s["peaks_g"]
        tail = (f"vertical {_num(p.get('vertical'))} g, longitudinal {_num(p.get('longitudinal'))} g, "
                f"{_num(s.get('final_speed_mps'), 1)} m/s, wall {_num(s.get('wall_s'), 1)} s")
    else:
        tail = f"FAILED: {rec['error']}"
    return f"[{n}/{total}] {rec['case']} ({what}): {tail}"


# ---------------------------------------------------------------- collecting: tables, statistics, plots

def _stats(values) -> dict:
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], dtype=float)
    if v.size == 0:
        return {"n": 0, "mean": None, "p50": None, "p95": None, "min": None, "max": None}
    return {"n": int(v.size), "mean": float(np.mean(v)), "p50": float(np.percentile(v, 50)),
            "p95": float(np.percentile(v, 95)), "min": float(np.min(v)), "max": float(np.max(v))}


def _si(p: Parameter, label: str):
    if p.unit is None:
        return None
    v = p.values[p.labels.index(label)]
    try:
        from rocketsled_mb.units import to_si
        return to_si(v, p.unit, p.key)
    except InputError:
        return None


def case_table(sweep: Sweep, records: dict) -> tuple[list[str], list[dict], list[str]]:
    """(columns, rows, metric columns) of the finished cases, in case order."""
    rows = []
    metric_cols: list[str] = []
    for rec in sorted(records.values(), key=lambda r: r["index"]):
        for k in (rec.get("metrics") or {}):
            if k not in metric_cols:
                metric_cols.append(k)
    for rec in sorted(records.values(), key=lambda r: r["index"]):
        row = {"case": rec["case"], "index": rec["index"], "seed": rec["seed"]}
        for p in sweep.parameters:
            row[p.key] = rec["params"].get(p.key)
            if p.unit:
                row[f"{p.key} [{p.unit}]"] = _si(p, row[p.key]) if row[p.key] is not None else None
        row["status"] = rec["status"]
        row["error"] = rec.get("error")
        m = rec.get("metrics") or {}
        for k in metric_cols:
            row[k] = m.get(k)
        s = rec.get("summary") or {}
        row["max_slipper_force_at"] = s.get("max_slipper_force_at")
        row["finished_utc"] = rec.get("finished_utc")
        rows.append(row)
    cols = list(rows[0]) if rows else ["case", "index", "seed", *[p.key for p in sweep.parameters], "status", "error"]
    return cols, rows, metric_cols


def _write_csv(path: Path, cols, rows) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if r.get(k) is None else (repr(r[k]) if isinstance(r[k], float) else r[k])) for k in cols})
    os.replace(tmp, path)


def _write_parquet(path: Path, cols, rows) -> str:
    tmp = path.with_name(f".{path.name}.tmp")
    data = {c: [r.get(c) for r in rows] for c in cols}
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
        pq.write_table(pa.table(data), tmp)
    except ImportError:
        try:
            import pandas as pd  # fastparquet writes pandas frames
            import fastparquet  # noqa: F401
        except ImportError:
            return "not written: neither pyarrow nor fastparquet is installed (pip install pyarrow); see sweep.csv"
        pd.DataFrame(data, columns=cols).to_parquet(tmp, engine="fastparquet")
    os.replace(tmp, path)
    return "written"


def collect(sweep: Sweep, out_dir, records: dict | None = None, plots: bool = True) -> dict:
    """Case table (sweep.csv, sweep.parquet), sweep_summary.json, motors.csv and plots from the case files."""
    out = Path(out_dir)
    cases = sweep.cases()
    if records is None:
        records = _read_records(out / "cases", cases)
    cols, rows, metric_cols = case_table(sweep, records)
    _write_csv(out / "sweep.csv", cols, rows)
    parquet = _write_parquet(out / "sweep.parquet", cols, rows)
    ok = [r for r in rows if r["status"] == "ok"]
    ref = sweep_ref_accelerometer(sweep)
    summary = {
        **sweep.describe(),
        "n_cases": len(cases), "n_finished": len(rows), "n_ok": len(ok),
        "n_failed": len(rows) - len(ok), "n_missing": len(cases) - len(rows), "complete": len(rows) == len(cases),
        "reference_accelerometer": ref, "filter": "CFC60",
        "statistics_over": "the cases with status ok (failed runs excluded); percentiles by numpy.percentile (linear)",
        "metrics": metric_cols,
        "overall": {m: _stats(r[m] for r in ok) for m in metric_cols},
        "by_parameter": {p.key: {lab: {m: _stats(r[m] for r in ok if r[p.key] == lab) for m in metric_cols}
                                 for lab in p.labels} for p in sweep.parameters},
        "failed": [{"case": r["case"], "params": {p.key: r[p.key] for p in sweep.parameters}, "seed": r["seed"],
                    "error": r["error"]} for r in rows if r["status"] != "ok"],
        "parquet": parquet,
        "files": {"csv": str(out / "sweep.csv"), "cases": str(out / "cases")},
    }
    if parquet == "written":
        summary["files"]["parquet"] = str(out / "sweep.parquet")
    if len(sweep.parameters) > 1:
        summary["by_combination"] = []
        for combo in itertools.product(*[p.labels for p in sweep.parameters]):
            sel = [r for r in ok if all(r[p.key] == lab for p, lab in zip(sweep.parameters, combo))]
            summary["by_combination"].append({"params": dict(zip([p.key for p in sweep.parameters], combo)),
                                              "stats": {m: _stats(r[m] for r in sel) for m in metric_cols}})
    motor = next((p for p in sweep.parameters if p.is_motor), None)
    if motor is not None:
        summary["motors"] = motor_table(sweep, motor, rows, ref)
        _write_motors_csv(out / "motors.csv", summary["motors"])
        summary["files"]["motors"] = str(out / "motors.csv")
    if plots and ok:
        pdir = out / "plots"
        pdir.mkdir(exist_ok=True)
        summary["files"]["plots"] = _plots(sweep, ok, ref, pdir, summary.get("motors"))
    _atomic_write_json(out / "sweep_summary.json", summary)
    return summary


def sweep_ref_accelerometer(sweep: Sweep) -> str:
    return str(sweep.base_raw.get("reference_accelerometer", "ref"))


MOTOR_METRICS = ("peak_{ref}_longitudinal_g", "peak_{ref}_vertical_g", "final_speed_mps", "max_slipper_force_N")


def motor_table(sweep: Sweep, motor: Parameter, rows: list[dict], ref: str) -> list[dict]:
    out = []
    for lab in motor.labels:
        sel = [r for r in rows if r[motor.key] == lab]
        okr = [r for r in sel if r["status"] == "ok"]
        row = {"motor": lab, "file": str(_motor_path(sweep, motor.values[motor.labels.index(lab)])),
               "n_ok": len(okr), "n_failed": len(sel) - len(okr)}
        for m in MOTOR_METRICS:
            m = m.format(ref=ref)
            st = _stats(r.get(m) for r in okr)
            for k in ("mean", "p95", "min", "max"):
                row[f"{m}_{k}"] = st[k]
        out.append(row)
    return out


def _write_motors_csv(path: Path, table: list[dict]) -> None:
    if table:
        _write_csv(path, list(table[0]), table)


def _figure(nrows, ncols, size):
    """A figure on matplotlib's Agg canvas (no pyplot: no global backend state), as plots.py does."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    fig = Figure(figsize=size, dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    return fig, fig.subplots(nrows, ncols, squeeze=False)


def _save(fig, path: Path) -> str:
    tmp = path.with_name(f".{path.stem}.tmp.png")
    fig.savefig(tmp, format="png")
    os.replace(tmp, path)
    return str(path)


def _plots(sweep: Sweep, ok: list[dict], ref: str, pdir: Path, motors) -> dict:
    files = {}
    axes = ("vertical", "longitudinal")
    groups = _groups(sweep, ok)
    # histogram and empirical CDF over seeds, one series per parameter combination
    for kind in ("hist", "cdf"):
        fig, axs = _figure(1, 2, (10, 4))
        for ax, axis in zip(axs[0], axes):
            col = f"peak_{ref}_{axis}_g"
            for label, sel in groups:
                v = np.sort([r[col] for r in sel if r.get(col) is not None and np.isfinite(r[col])])
                if not v.size:
                    continue
                if kind == "hist":
                    ax.hist(v, bins=max(5, min(30, int(math.sqrt(v.size)) * 2)), histtype="step", label=label)
                    ax.set_ylabel("cases")
                else:
                    ax.step(v, np.arange(1, v.size + 1) / v.size, where="post", label=label)
                    ax.set_ylabel("fraction of seeds <= peak")
                    ax.set_ylim(0, 1.02)
            ax.set_xlabel(f"{axis} peak at '{ref}' [g] (CFC60)")
            ax.grid(alpha=0.3)
            if len(groups) > 1:
                ax.legend(fontsize=7)
        fig.suptitle(f"{sweep.name}: {'histogram' if kind == 'hist' else 'empirical CDF'} of the peaks over "
                     f"{len(sweep.seeds)} seeds")
        files[f"peaks_{kind}"] = _save(fig, pdir / f"peaks_{kind}.png")
    # peak vs each swept parameter, with the spread over seeds (and the other parameters)
    for p in sweep.parameters:
        xs, xlabels, unit = _param_axis(p)
        fig, axs = _figure(1, 2, (10, 4))
        for ax, axis in zip(axs[0], axes):
            col = f"peak_{ref}_{axis}_g"
            st = []
            for x, lab in zip(xs, p.labels):
                v = np.array([r[col] for r in ok if r[p.key] == lab and r.get(col) is not None and np.isfinite(r[col])])
                if v.size:
                    ax.plot(np.full(v.size, x), v, ".", color="0.6", ms=4)
                    st.append((x, v.mean(), v.min(), np.percentile(v, 95), v.max()))
            if st:
                a = np.array(st)
                ax.fill_between(a[:, 0], a[:, 2], a[:, 4], alpha=0.2, label="min-max over seeds")
                ax.plot(a[:, 0], a[:, 1], "o-", label="mean")
                ax.plot(a[:, 0], a[:, 3], "^--", label="P95")
            ax.set_xticks(xs, xlabels if unit is None else [f"{x:g}" for x in xs],
                          rotation=20 if unit is None else 0, fontsize=8)
            ax.set_xlabel(p.key if unit is None else f"{p.key} [{unit}]")
            ax.set_ylabel(f"{axis} peak at '{ref}' [g] (CFC60)")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
        fig.suptitle(f"{sweep.name}: peaks vs {p.key}")
        files[f"peak_vs_{p.key}"] = _save(fig, pdir / f"peak_vs_{_slug(p.key)}.png")
    if motors:
        mets = [m.format(ref=ref) for m in MOTOR_METRICS]
        titles = ("longitudinal peak [g]", "vertical peak [g]", "final speed [m/s]", "max slipper force [kN]")
        fig, axs = _figure(1, 4, (14, 4))
        x = np.arange(len(motors))
        names = [Path(m["motor"]).stem for m in motors]
        for ax, m, title in zip(axs[0], mets, titles):
            scale = 1e-3 if m == "max_slipper_force_N" else 1.0
            mean = np.array([np.nan if r[f"{m}_mean"] is None else r[f"{m}_mean"] * scale for r in motors])
            lo = np.array([np.nan if r[f"{m}_min"] is None else r[f"{m}_min"] * scale for r in motors])
            hi = np.array([np.nan if r[f"{m}_max"] is None else r[f"{m}_max"] * scale for r in motors])
            ax.bar(x, mean, yerr=np.vstack([mean - lo, hi - mean]), capsize=4, color="C0", alpha=0.8)
            ax.set_xticks(x, names, rotation=20, fontsize=8)
            ax.set_title(title, fontsize=9)
            ax.grid(alpha=0.3, axis="y")
        fig.suptitle(f"{sweep.name}: motors side by side (mean, bars min-max over seeds)")
        files["motors"] = _save(fig, pdir / "motors.png")
    return files


def _groups(sweep: Sweep, ok: list[dict]) -> list[tuple[str, list[dict]]]:
    if not sweep.parameters:
        return [("all cases", ok)]
    combos = list(itertools.product(*[p.labels for p in sweep.parameters]))
    if len(combos) > 8:
        return [("all cases", ok)]
    out = []
    for combo in combos:
        sel = [r for r in ok if all(r[p.key] == lab for p, lab in zip(sweep.parameters, combo))]
        label = ", ".join(Path(lab).stem if p.is_motor else lab for p, lab in zip(sweep.parameters, combo))
        out.append((label, sel))
    return out


def _param_axis(p: Parameter):
    """x positions for a parameter's values: numbers in the first value's unit, else categories."""
    from rocketsled_mb.units import UREG
    vals = p.values
    if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals):
        return [float(v) for v in vals], list(p.labels), ""
    if not p.is_motor and all(isinstance(v, str) for v in vals):
        try:
            q0 = UREG.Quantity(vals[0])
            unit = f"{q0.units:~}"
            xs = [float(UREG.Quantity(v).to(q0.units).magnitude) for v in vals]
            return xs, list(p.labels), unit
        except Exception:  # noqa: BLE001 - not quantities: categories
            pass
    return list(range(len(vals))), [Path(lab).stem if p.is_motor else lab for lab in p.labels], None


def _slug(s: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", s)


# ---------------------------------------------------------------- benchmark

def sweep_throughput(threads: int, engine: str = "auto", duration_s: float = 0.2, cases_per_worker: int = 2,
                     scenario=None) -> float:
    """Simulated seconds per wall second of a seeds sweep of the reference scenario on `threads` workers.

    Steady state: one warm-up case per worker first (imports, first-use costs), then
    cases_per_worker x threads cases of duration_s each, timed from submission to the last result
    (model building and summaries included, file writing not). Used by tools/bench.py.
    """
    scen = Path(scenario) if scenario else Path(__file__).resolve().parents[1] / "models" / "paper_sled.toml"
    n = max(1, int(threads))
    sw = load_sweep(scen, seeds=list(range(100, 100 + n * (cases_per_worker + 1))),
                    overrides=[f"run.duration='{duration_s} s'"])
    tasks = [sw.task(c) for c in sw.cases()]
    with make_engine(engine, n) as eng:
        for rec in eng.imap(tasks[:n]):
            pass
        t0 = time.perf_counter()
        sim = 0.0
        for rec in eng.imap(tasks[n:]):
            if rec["status"] != "ok":
                raise RuntimeError(f"benchmark case failed: {rec['error']}")
            sim += rec["summary"]["duration_s"]
        wall = time.perf_counter() - t0
    return sim / wall


# ---------------------------------------------------------------- command line

def add_sweep_parser(subparsers) -> argparse.ArgumentParser:
    """`rocketsled sweep ...` (for cli.main's subparsers)."""
    sp = subparsers.add_parser("sweep", help="Monte Carlo / parameter sweep: many runs in parallel, resumable",
                               description="Run a sweep file (scenario, parameters, seeds) or a seeds-only sweep "
                                           "of a scenario file; one JSON per finished case in OUT/cases, then "
                                           "sweep.csv/.parquet, sweep_summary.json and plots.")
    sp.add_argument("sweep", metavar="SCENARIO_OR_SWEEP_FILE", help="sweep TOML (models/sweeps/*.toml) or scenario TOML")
    sp.add_argument("--seeds", type=int, metavar="N", help="track seeds 0..N-1 (replaces the sweep file's seeds)")
    sp.add_argument("--out", help="output folder (default runs/<sweep>-<timestamp>; required with --resume)")
    sp.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE",
                    help="override a scenario value in every case (TOML syntax, units in strings); repeatable")
    sp.add_argument("--duration", type=float, metavar="S", help="simulated time [s] of every case (= --set run.duration)")
    sp.add_argument("--threads", type=int, metavar="N", help=f"parallel workers (default: the available cores, {available_workers()})")
    sp.add_argument("--engine", choices=ENGINES, default="auto",
                    help=f"local engine: process (default, measured fastest) or thread")
    sp.add_argument("--dask", metavar="ADDRESS|local",
                    help="run the cases as Dask tasks on this scheduler, or on a LocalCluster on 127.0.0.1 ('local')")
    sp.add_argument("--resume", action="store_true", help="continue a sweep in --out: skip its finished cases")
    sp.add_argument("--retry-failed", action="store_true", help="with --resume: run the failed cases again too")
    sp.add_argument("--no-plots", action="store_true", help="do not write PNG plots")
    sp.add_argument("--quiet", action="store_true", help="no line per finished case")
    sp.set_defaults(func=cmd_sweep)
    return sp


def cmd_sweep(args) -> int:
    overrides = list(args.set or [])
    if args.duration is not None:
        overrides.append(f"run.duration='{args.duration} s'")
    sw = load_sweep(args.sweep, seeds=args.seeds, overrides=overrides)
    if args.resume and not args.out:
        raise InputError("--resume", True, "--out naming the sweep folder to continue")
    out = Path(args.out) if args.out else Path("runs") / f"{sw.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    log = (lambda line: None) if args.quiet else (lambda line: print(line, flush=True))
    try:
        res = run_sweep(sw, out, workers=args.threads, engine=args.engine, dask=args.dask, resume=args.resume,
                        retry_failed=args.retry_failed, plots=not args.no_plots, log=log)
    except KeyboardInterrupt:
        print(f"interrupted; finished cases are in {out / 'cases'}; continue with --resume --out {out}", file=sys.stderr)
        return 130
    print(sweep_table(res.summary))
    print(f"outputs in {out}")
    return 1 if res.failed else 0


def sweep_table(summary: dict) -> str:
    """A short human-readable table of a sweep summary."""
    ref = summary["reference_accelerometer"]
    lines = [f"  sweep {summary['name']}: {summary['n_ok']} ok, {summary['n_failed']} failed, "
             f"{summary['n_missing']} missing of {summary['n_cases']} cases"]
    for axis in ("vertical", "longitudinal"):
        st = summary["overall"].get(f"peak_{ref}_{axis}_g")
        if st and st["n"]:
            lines.append(f"  {axis} peak at '{ref}' (CFC60): mean {st['mean']:.2f} g, P50 {st['p50']:.2f} g, "
                         f"P95 {st['p95']:.2f} g, max {st['max']:.2f} g")
    if summary["parquet"] != "written":
        lines.append(f"  sweep.parquet {summary['parquet']}")
    for f in summary["failed"][:10]:
        lines.append(f"  FAILED {f['case']} (seed {f['seed']}, {f['params']}): {f['error']}")
    return "\n".join(lines)


def main(argv=None) -> int:
    """`python -m rocketsled_mb.sweep ...`: the sweep command alone (same arguments as `rocketsled sweep`)."""
    p = argparse.ArgumentParser(prog="rocketsled")
    sub = p.add_subparsers(dest="command", required=True)
    add_sweep_parser(sub)
    args = p.parse_args(["sweep", *(sys.argv[1:] if argv is None else argv)])
    try:
        return args.func(args)
    except InputError as e:
        print(f"rocketsled: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
