"""Monte Carlo sweeps on Dask: turbulence intensity × correlation rate × seeds × controller.

Each run flies the in-process closed loop (:class:`kite_sim.runner.ClosedLoop`) until one
figure eight after settling (thesis Fig. 5.5: J of (5.2) "for a single cycle"), and becomes
one row of a tidy table. The plan is a pure function of the options, every run is seeded,
and rows are written as they finish, so

* the same options give the same rows whatever the number of workers (only ``wall_s``
  differs);
* an interrupted sweep, started again with the same options and ``--out``, runs only the
  missing rows — and the ``error`` rows (an exception, a lost worker), which are retried;
* a row is reused only for the same inputs at full precision *and the same source code*
  (its ``run_id`` ends in a digest of both, :func:`code_version`), so a change to the
  simulator or controller never serves stale results;
* a run that crashes, diverges or raises, or whose worker dies, is a row with that status,
  not a failed sweep.

The engine is Dask distributed: a :class:`~dask.distributed.LocalCluster` sized to this
machine by default, or an existing cluster by address (``--scheduler tcp://host:8786``).
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import hashlib
import io
import itertools
import math
import os
import sys
import time
import traceback
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

__all__ = ["SweepPlan", "plan", "run_row", "load_rows", "rows_to_run", "superseded", "read_table", "run_sweep", "COLUMNS",
           "write_plots", "aggregate", "FLOWN", "failed_runs"]

#: columns of the table, in order
COLUMNS = (
    "run_id", "controller", "sigma", "delta", "latency", "seed", "status", "mean_tracking_error",
    "max_tracking_error", "settle_s", "cycles", "duration_s", "steering_rms", "wall_s", "error",
)
RESULTS = "results.csv"


@dataclasses.dataclass(frozen=True)
class SweepPlan:
    sigmas: tuple[float, ...]
    deltas: tuple[float, ...]
    runs: int
    controllers: tuple[str, ...]
    latencies: tuple[float, ...]
    first_seed: int = 0
    max_duration: float = 150.0
    cycles: float = 1.0

    def rows(self) -> list[dict[str, Any]]:
        """Every run of the sweep, in a fixed order, each with a stable ``run_id``."""
        out = []
        for controller, latency, sigma, delta, k in itertools.product(
            self.controllers, self.latencies, self.sigmas, self.deltas, range(self.runs)
        ):
            seed = self.first_seed + k
            # readable prefix, plus a digest of every input at full precision and of the code,
            # so that two different runs never share a cached result
            digest = hashlib.sha1(repr((controller, float(latency), float(sigma), float(delta), int(seed),
                                        self.max_duration, self.cycles, code_version())).encode()).hexdigest()[:10]
            out.append({
                "run_id": f"{controller}_l{latency:g}_s{sigma:g}_d{delta:g}_r{seed}_{digest}",
                "controller": controller,
                "sigma": float(sigma),
                "delta": float(delta),
                "latency": float(latency),
                "seed": int(seed),
                "max_duration": self.max_duration,
                "cycles": self.cycles,
                "code_version": code_version(),  # what run_id was made of: checked where the row is flown
            })
        return out


def plan(sigmas: Sequence[float], deltas: Sequence[float], runs: int, controllers: Sequence[str],
         latencies: Sequence[float] = (0.0,), first_seed: int = 0, max_duration: float = 150.0,
         cycles: float = 1.0) -> SweepPlan:
    """Validated sweep plan (one-line ValueError naming the bad option)."""
    if runs < 1:
        raise ValueError(f"--runs = {runs} is out of range: must be >= 1")
    for s in sigmas:
        if not (s >= 0 and math.isfinite(s)):
            raise ValueError(f"--sigma {s} is out of range: must be >= 0 m/s")
    from kite_sim.turbulence import MAX_RATE_TIMES_STEP, TurbulenceConfig

    delta_max = MAX_RATE_TIMES_STEP / TurbulenceConfig().grid_step  # the gust grid must resolve 1/δ
    for d in deltas:
        if not (0 < d <= delta_max):
            raise ValueError(f"--delta {d} is out of range: must be > 0 and <= {delta_max:g} 1/s")
    if not (max_duration > 0 and math.isfinite(max_duration)):
        raise ValueError(f"--max-duration {max_duration} is out of range: must be > 0 s and finite")
    if not (cycles >= 0 and math.isfinite(cycles)):
        raise ValueError(f"--cycles {cycles} is out of range: must be >= 0 and finite (0: fly --max-duration)")
    for lat in latencies:
        if not (0 <= lat <= 10):
            raise ValueError(f"--latency {lat} is out of range: must be in [0, 10] s")
    for c in controllers:
        if c not in SWEEP_CONTROLLERS:
            raise ValueError(f"--controller {c!r} is not allowed: must be one of {', '.join(SWEEP_CONTROLLERS)}")
    if not sigmas or not deltas or not controllers:
        raise ValueError("a sweep needs at least one --sigma, --delta and --controller")
    from kite_msgs_py.config import SEED_MAX

    if not 0 <= first_seed <= SEED_MAX - (runs - 1):  # every run's seed, first_seed + k, within SEED_MAX
        raise ValueError(f"--first-seed = {first_seed} is out of range: must be >= 0 and <= {SEED_MAX - (runs - 1)} "
                         f"(--runs {runs} seeds from it, each <= {SEED_MAX})")

    def unique(values):  # a value given twice would run, and count, twice
        return tuple(dict.fromkeys(values))

    sweep = SweepPlan(unique(map(float, sigmas)), unique(map(float, deltas)), int(runs), unique(controllers),
                      unique(map(float, latencies)), int(first_seed), float(max_duration), float(cycles))
    # every grid point's configuration, validated now: one clear error instead of a grid of error rows
    from kite_msgs_py.config import ConfigError

    for controller, latency, sigma, delta in itertools.product(sweep.controllers, sweep.latencies, sweep.sigmas,
                                                                sweep.deltas):
        row = {"controller": controller, "latency": latency, "sigma": sigma, "delta": delta,
               "seed": sweep.first_seed, "max_duration": sweep.max_duration, "cycles": sweep.cycles}
        try:
            _config_for(row)  # SimulationConfig.check: the law's section too (e.g. dead_time <= 1 s)
        except (ConfigError, ValueError) as exc:
            # the field is the run's configuration; say which of the sweep's options made it
            point = f"--controller {controller} --latency {latency:g} --sigma {sigma:g} --delta {delta:g}"
            raise ValueError(f"{point}: {str(exc).splitlines()[0]}") from None
    return sweep


_CODE_VERSION: str | None = None


def code_version() -> str:
    """Digest of the simulator's and controller's source (kite_sim, kite_controller,
    kite_msgs_py) and of the data they read (the lift curve's table and spline, kite_sim/data):
    cached sweep results from other code or data are not reused."""
    global _CODE_VERSION
    if _CODE_VERSION is None:
        h = hashlib.sha1()
        root = Path(__file__).resolve().parents[1]
        for package in ("kite_sim", "kite_controller", "kite_msgs_py"):
            files = [*(root / package).rglob("*.py"), *(f for f in (root / package / "data").rglob("*") if f.is_file())]
            for path in sorted(files):
                h.update(str(path.relative_to(root)).encode())
                h.update(path.read_bytes())
        _CODE_VERSION = h.hexdigest()[:12]
    return _CODE_VERSION


#: the laws a sweep flies; ``adaptive_compensated`` is the adaptive law with its dead-time
#: compensation set to the row's latency (``controller.dead_time``, thesis §6.2)
SWEEP_CONTROLLERS = ("adaptive", "pi", "adaptive_compensated")


def _config_for(row: dict[str, Any]):
    from kite_sim.runner import RunSettings, SimulationConfig
    from kite_sim.sensors import SensorConfig
    from kite_sim.turbulence import TurbulenceConfig

    sigma = row["sigma"]
    turbulence = TurbulenceConfig(
        model="simplified_dryden" if sigma > 0 else "none",
        sigma_longitudinal=sigma, sigma_lateral=sigma, sigma_vertical=sigma,
        correlation_rate=row["delta"],
    )
    compensated = row["controller"] == "adaptive_compensated"
    return SimulationConfig(
        settings=RunSettings(duration=row["max_duration"], controller="adaptive" if compensated else row["controller"],
                             seed=row["seed"], cycles=row["cycles"]),
        turbulence=turbulence,
        sensors=SensorConfig(latency=row["latency"]),
        controller={"dead_time": row["latency"]} if compensated else {},
    )


def run_row(row: dict[str, Any]) -> dict[str, Any]:
    """Fly one run of the plan and return its table row (never raises)."""
    t0 = time.perf_counter()
    out = {k: row[k] for k in ("run_id", "controller", "sigma", "delta", "latency", "seed")}
    try:
        from kite_sim.runner import ClosedLoop

        here = code_version()
        if row.get("code_version", here) != here:
            # a worker of a cluster (--scheduler) with other code than the client's: its figures
            # would be filed under a run_id they are not of
            raise RuntimeError(f"this worker's kitetrack (code_version {here}) is not the sweep's "
                               f"({row['code_version']}): install the same code on every worker")
        loop = ClosedLoop(_config_for(row)).run()
        s = loop.summary()
        status = s["status"]
        if status == "completed" and (s.get("cycles") or 0.0) < row["cycles"] - 1e-9:
            status = "incomplete"  # flew but never finished the cycle within max_duration
        out.update(
            status=status,
            mean_tracking_error=s.get("mean_tracking_error"),
            max_tracking_error=s.get("max_tracking_error"),
            settle_s=s.get("settle_s"),
            cycles=s.get("cycles"),
            duration_s=s.get("duration_s"),
            steering_rms=s.get("steering_rms"),
            error="",
        )
    except Exception as exc:  # a failed run is a row, not a failed sweep
        out.update(status="error", error=f"{type(exc).__name__}: {exc}".replace("\n", " ")[:300])
        traceback.print_exc()
    out["wall_s"] = time.perf_counter() - t0
    return out


def _format(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value)
    return str(value)


def load_rows(path: Path) -> dict[str, dict[str, Any]]:
    """Rows already in a results file (by run_id); a torn last line is ignored. ValueError (one
    line) when its header is not this version's columns: rows appended to it would not match."""
    rows: dict[str, dict[str, Any]] = {}
    if not path.exists() or _torn_header(path):  # none, or a header cut off by a kill
        return rows
    data = path.read_bytes()
    if b"\n" in data:
        # up to the last line end only, as _Appender keeps it: a last row cut off before its
        # line end (even one with all its fields) was not finished, and is run again
        data = data[: data.rfind(b"\n") + 1]
    with io.StringIO(data.decode(), newline="") as fh:
        reader = csv.DictReader(fh)
        if tuple(reader.fieldnames or ()) != COLUMNS:
            raise ValueError(f"{path} has other columns than this version writes ({', '.join(reader.fieldnames or [])}"
                             f" instead of {', '.join(COLUMNS)}): move it away or choose another --out")
        for rec in reader:
            if rec.get("run_id") and rec.get("status") and len(rec) == len(COLUMNS) and None not in rec.values():
                rows[rec["run_id"]] = rec  # a later row for the same run (a retry) replaces it
    return rows


def _torn_header(path: Path) -> bool:
    """Whether ``path`` holds nothing but the start of this version's header (a sweep killed
    while it wrote it); anything else, another version's header too, is not to be dropped."""
    data = path.read_bytes()
    return b"\n" not in data and (",".join(COLUMNS) + "\n").encode().startswith(data)


class _Appender:
    """Append rows to the results CSV, fsynced, so a killed sweep loses at most the row in flight."""

    def __init__(self, path: Path) -> None:
        if path.exists():
            # drop a torn last line left by a kill (the header too, if that was all), in place:
            # a rewrite would leave an empty file if killed between its truncation and its write
            data = path.read_bytes()
            if data and not data.endswith(b"\n"):
                os.truncate(path, data.rfind(b"\n") + 1)
        new = not path.exists() or path.stat().st_size == 0
        self.fh = path.open("a", newline="")
        self.writer = csv.writer(self.fh)
        if new:
            self.writer.writerow(COLUMNS)
            self.fh.flush()

    def add(self, row: dict[str, Any]) -> None:
        self.writer.writerow([_format(row.get(c)) for c in COLUMNS])
        self.fh.flush()
        os.fsync(self.fh.fileno())

    def close(self) -> None:
        self.fh.close()


def default_workers() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:
        return max(1, os.cpu_count() or 1)


def rows_to_run(rows: list[dict[str, Any]], done: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """The rows of a plan that ``done`` (:func:`load_rows`) does not hold as finished: missing,
    or an ``error`` row (an exception, a lost worker), which is retried; physics outcomes
    (completed, crashed, diverged) are results."""
    return [r for r in rows if r["run_id"] not in done or done[r["run_id"]]["status"] == "error"]


def superseded(rows: list[dict[str, Any]], done: dict[str, dict[str, Any]]) -> int:
    """How many runs of the plan ``rows`` ``done`` (:func:`load_rows`) holds rows of (the same
    controller, latency, σ, δ and seed: the readable part of ``run_id``) flown by other source
    code or with another ``max_duration`` or ``cycles``: not reused, and so flown again (a
    sweep resumed after an edit to kite_sim had run everything anew without a word)."""
    planned = {r["run_id"] for r in rows}
    prefixes = {run_id.rsplit("_", 1)[0] for run_id in planned}
    # the runs, not the rows: a run flown by several versions before is one run passed over
    return len({run_id.rsplit("_", 1)[0] for run_id in done.keys() - planned} & prefixes)


def run_sweep(sweep: SweepPlan, out: Path, workers: int | None = None, scheduler: str | None = None,
              progress: bool = True) -> dict[str, Any]:
    """Run the missing rows of ``sweep`` into ``out/results.csv``; write the tidy table and plots.

    The answer's ``superseded``: the rows of the same runs from other code or another
    ``max_duration``/``cycles`` that results.csv holds and that were not reused
    (:func:`superseded`)."""
    out.mkdir(parents=True, exist_ok=True)
    results = out / RESULTS
    rows = sweep.rows()
    done = load_rows(results)
    todo = rows_to_run(rows, done)
    t0 = time.perf_counter()
    if todo:
        _run_on_dask(todo, results, workers, scheduler, progress)
    wall = time.perf_counter() - t0
    table = finalize(sweep, out)
    return {"runs": len(rows), "ran": len(todo), "reused": len(rows) - len(todo), "superseded": superseded(rows, done),
            "wall_s": wall, "table": str(out / "sweep.csv"), "rows": table}


def _run_on_dask(todo: list[dict[str, Any]], results: Path, workers: int | None, scheduler: str | None,
                 progress: bool) -> None:
    import logging

    from dask.distributed import Client, LocalCluster, as_completed

    from kite_sim import stopsignals

    cluster = client = appender = bar = None
    stop_handlers = None  # set once a stop is being handled: further signals ignored until the end
    try:
        if scheduler:
            try:
                client = Client(scheduler)
            except OSError as exc:  # no scheduler there (timed out), refused, ...
                raise OSError(f"cannot reach the Dask scheduler {scheduler}: {str(exc).splitlines()[0]}") from None
            except (ValueError, TypeError) as exc:  # a malformed address (it had been a traceback; a review)
                raise OSError(f"cannot reach the Dask scheduler {scheduler!r}: {str(exc).splitlines()[0]} (an address "
                              "is tcp://HOST:PORT)") from None
        else:
            if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
                # (0 had run on every core, -1 started no worker and waited for ever; a review)
                raise ValueError(f"workers = {workers!r} is out of range: must be an integer >= 1 (None: one per core)")
            n = workers or default_workers()
            # a Ctrl-C while the workers start would leave them running: it acts once they are up
            with stopsignals.deferred():
                # CRITICAL: at shutdown a worker may still send a heartbeat to the departed
                # scheduler and log a traceback (the full chapter-5 grid printed four); a failed
                # run is reported by run_row's `error` column and future.result(), not by its log
                cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                                       silence_logs=logging.CRITICAL, preload=[__name__])  # dask_setup below
                client = Client(cluster)
        appender = _Appender(results)
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=len(todo), unit="run", file=sys.stderr, disable=not sys.stderr.isatty())
        futures = client.map(run_row, todo, key=[f"run-{r['run_id']}" for r in todo], pure=False)
        by_key = {f"run-{r['run_id']}": r for r in todo}
        written: set[str] = set()

        def take(future) -> None:
            try:
                row = future.result()
            except Exception as exc:  # noqa: BLE001 - a worker died (KilledWorker) or the task was lost
                r = by_key[future.key]
                row = {k: r[k] for k in ("run_id", "controller", "sigma", "delta", "latency", "seed")}
                # one line: a message with a newline in it (FutureCancelledError's) had torn the row
                # across two lines of results.csv, and every later row was lost inside its field (a review)
                why = " ".join(f"worker lost: {type(exc).__name__}: {exc}".split())
                row.update(status="error", error=why[:500])
            appender.add(row)
            written.add(future.key)
            if bar is not None:
                bar.update(1)

        try:
            for future in as_completed(futures):
                take(future)
        except BaseException:  # a stop: the runs that have finished meanwhile are kept too
            stop_handlers = stopsignals.ignore()  # until the workers are gone (restored at the end)
            for future in futures:
                if future.key not in written and future.done() and future.status == "finished":
                    try:
                        take(future)
                    except Exception:  # noqa: BLE001 - keep what can be kept
                        pass
            raise
    finally:
        # a signal while the workers stop would leave them running: after a stop (or any
        # exception on its way out) more signals are ignored; after a finished sweep one is
        # held back and acts once the workers are gone
        if stop_handlers is None and sys.exc_info()[1] is not None:
            stop_handlers = stopsignals.ignore()
        # every step runs whatever an earlier one raised; they run in the reverse order of their
        # pushing: the bar, the results file, the log level, the client, the cluster, the signals
        with contextlib.ExitStack() as clean_up:
            if stop_handlers is not None:
                clean_up.callback(stopsignals.restore, stop_handlers)
            else:
                clean_up.enter_context(stopsignals.deferred())
            for done_with in (cluster, client):
                if done_with is not None:
                    clean_up.callback(done_with.close)
            # workers may still send a heartbeat while the scheduler goes away; that is not news
            clean_up.callback(logging.getLogger("distributed").setLevel, logging.CRITICAL)
            for done_with in (appender, bar):
                if done_with is not None:
                    clean_up.callback(done_with.close)


def dask_setup(worker) -> None:
    """Dask's preload hook, run in each worker process of a local sweep once it has started
    (``LocalCluster(preload=["kite_sim.sweep"])``): the worker ignores SIGINT. A Ctrl-C at the
    terminal goes to the whole foreground process group, and the sweep's own process stops the
    sweep and closes the workers; each worker had also taken it, as a KeyboardInterrupt in its
    event loop, and printed two tracebacks before the sweep's one line."""
    import signal
    import threading

    if threading.current_thread() is threading.main_thread():  # (signal.signal's rule)
        signal.signal(signal.SIGINT, signal.SIG_IGN)


def finalize(sweep: SweepPlan, out: Path) -> list[dict[str, Any]]:
    """Write ``sweep.csv``: this plan's rows in plan order (the tidy table)."""
    done = load_rows(out / RESULTS)
    table = [done[r["run_id"]] for r in sweep.rows() if r["run_id"] in done]
    with (out / "sweep.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=COLUMNS)
        w.writeheader()
        w.writerows(table)
    return table


def read_table(out: Path, timing: bool = True) -> list[dict[str, str]]:
    """The tidy table ``out/sweep.csv``; without ``timing`` the ``wall_s`` column is dropped,
    which leaves exactly what must not depend on the worker count."""
    with (Path(out) / "sweep.csv").open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    if not timing:
        for r in rows:
            r.pop("wall_s")
    return rows


#: the statuses of a run that flew, whatever the law made of it (the others: ``error``, a run the
#: machinery lost, run again by the same command; ``incomplete``, flown but its cycle unfinished)
FLOWN = ("completed", "crashed", "diverged")


def failed_runs(table: list[dict[str, Any]]) -> str:
    """"" when no run of ``table`` failed (status ``error``); else "N of M runs failed (the first
    one's reason)", for the one line a program that will not draw a grid with holes prints."""
    failed = [r for r in table if r["status"] == "error"]
    if not failed:
        return ""
    return f"{len(failed)} of {len(table)} runs failed ({failed[0].get('error') or 'no reason recorded'})"


def aggregate(table: Iterable[dict[str, Any]]) -> dict[tuple, dict[str, float]]:
    """Per (controller, latency, σ, δ): mean, std, quartiles of J over completed runs, counts."""
    import numpy as np

    groups: dict[tuple, list] = {}
    status: dict[tuple, list] = {}
    for r in table:
        key = (r["controller"], float(r["latency"]), float(r["sigma"]), float(r["delta"]))
        status.setdefault(key, []).append(r["status"])
        if r["status"] == "completed" and r["mean_tracking_error"] not in ("", None):
            groups.setdefault(key, []).append(float(r["mean_tracking_error"]))
    out = {}
    for key, st in status.items():
        j = np.array(groups.get(key, []))
        out[key] = {
            "runs": len(st),
            "completed": int(sum(s == "completed" for s in st)),
            "crashed": int(sum(s in ("crashed", "diverged") for s in st)),
            "errors": int(sum(s == "error" for s in st)),
            "incomplete": int(sum(s not in FLOWN and s != "error" for s in st)),
            "J_mean": float(j.mean()) if j.size else float("nan"),
            "J_std": float(j.std()) if j.size else float("nan"),
            "J_q25": float(np.percentile(j, 25)) if j.size else float("nan"),
            "J_q75": float(np.percentile(j, 75)) if j.size else float("nan"),
        }
    return out


def write_plots(table: list[dict[str, Any]], out: Path) -> list[str]:
    """J against σ per δ with the interquartile spread, one panel per controller, and a
    direct adaptive-vs-PI comparison when both are present."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    agg = aggregate(table)
    names = []
    controllers = sorted({k[0] for k in agg})
    latencies = sorted({k[1] for k in agg})
    for lat in latencies:
        fig, axes = plt.subplots(1, len(controllers), figsize=(5.5 * len(controllers), 4), squeeze=False, sharey=True)
        for ax, ctrl in zip(axes[0], controllers):
            for delta in sorted({k[3] for k in agg if k[0] == ctrl and k[1] == lat}):
                keys = sorted(k for k in agg if k[0] == ctrl and k[1] == lat and k[3] == delta)
                s = [k[2] for k in keys]
                m = [agg[k]["J_mean"] for k in keys]
                lo = [agg[k]["J_q25"] for k in keys]
                hi = [agg[k]["J_q75"] for k in keys]
                ax.plot(s, m, marker="o", label=f"δ = {delta:g} 1/s")
                ax.fill_between(s, lo, hi, alpha=0.2)
            ax.set_title(f"{ctrl} (latency {lat:g} s)")
            ax.set_xlabel("turbulence intensity σ [m/s]")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8)
        axes[0][0].set_ylabel("mean tracking error J [-]")
        fig.tight_layout()
        name = f"J_vs_sigma_latency{lat:g}.png"
        fig.savefig(out / name, dpi=110)
        plt.close(fig)
        names.append(name)
    if {"adaptive", "pi"} <= set(controllers):
        fig, ax = plt.subplots(figsize=(5, 5))
        pairs = [(agg[("adaptive",) + k[1:]]["J_mean"], agg[k]["J_mean"]) for k in agg
                 if k[0] == "pi" and ("adaptive",) + k[1:] in agg]
        if pairs:
            a, p = zip(*pairs)
            ax.scatter(a, p)
            top = max(max(a), max(p)) * 1.1
            ax.plot([0, top], [0, top], "k--", lw=1)
            ax.set_xlabel("J adaptive")
            ax.set_ylabel("J PI")
            ax.set_title("PI vs adaptive, each grid point")
            ax.grid(alpha=0.3)
        fig.tight_layout()
        fig.savefig(out / "adaptive_vs_pi.png", dpi=110)
        plt.close(fig)
        names.append("adaptive_vs_pi.png")
    return names


def grid_figure(table: list[dict[str, Any]], controller: str, path: Path, title: str,
                latency: float = 0.0) -> dict[str, Any]:
    """One thesis-style panel: J against σ, a line per δ, interquartile band; returns the
    aggregated numbers (for docs/results) keyed "sigma,delta"."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    agg = {k: v for k, v in aggregate(table).items() if k[0] == controller and k[1] == latency}
    fig, ax = plt.subplots(figsize=(6, 4))
    for delta in sorted({k[3] for k in agg}):
        keys = sorted(k for k in agg if k[3] == delta)
        ax.plot([k[2] for k in keys], [agg[k]["J_mean"] for k in keys], marker="o", label=f"δ = {delta:g} 1/s")
        ax.fill_between([k[2] for k in keys], [agg[k]["J_q25"] for k in keys], [agg[k]["J_q75"] for k in keys],
                        alpha=0.15)
    ax.set_xlabel("turbulence intensity σ_lo = σ_la = σ_ve = σ [m/s]")
    ax.set_ylabel("mean linear tracking error J [-]")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return {f"{k[2]:g},{k[3]:g}": v for k, v in sorted(agg.items())}
