"""Run directories: ``summary.json``, an MCAP bag of the contract topics, and PNG plots.

Layout (the same for ``--transport inprocess`` and ``--transport ros``)::

    RUN/
      summary.json        figures of the run (status, J, cycles, ...) and its settings
      config.yaml         the full configuration the run used
      provenance.json     how kite-fly flew it: the command line, the options config.yaml does
                          not hold (transport, --realtime, ...), kitetrack's version and code
      bag/                rosbag2-compatible MCAP bag (bag_0.mcap + metadata.yaml)
      trajectory.png      azimuth–elevation of the kite over the reference
      steering.png        steering input u(t)
      tracking_error.png  ‖γ − γ_t‖(t), settling time marked
      weights.png         estimator weights (adaptive law)
"""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from kite_sim.runner import ClosedLoop, RunRecord, SimulationConfig

__all__ = ["run_to_directory", "write_plots", "provenance", "write_provenance", "INPROCESS_CHUNK_MESSAGES"]

#: messages per MCAP chunk of an in-process run's bag (~10 s of flight at 10 Hz)
INPROCESS_CHUNK_MESSAGES = 1500


def run_to_directory(
    config: SimulationConfig, out_dir: str | Path | None, progress: bool = False, plots: bool = True,
    viz: bool = False,
) -> dict[str, Any]:
    """Run ``config`` in-process; write the run directory when ``out_dir`` is given (with
    ``viz``, its bag holds the view of kite-viz and the tether's shape too)."""
    bag = loop = bar = None
    out = Path(out_dir) if out_dir is not None else None
    wall0 = time.perf_counter()

    def close() -> None:
        if bar is not None:
            bar.close()
        if bag is not None:
            bag.close()

    def finish() -> dict[str, Any]:
        close()
        wall = time.perf_counter() - wall0
        result = loop.summary()
        result["wall_s"] = wall
        result["realtime_factor"] = result["duration_s"] / wall if wall > 0 else None
        result["measurement_source"] = "sensors"  # (kite-fly --ins, ROS only: "ins")
        if out is not None:
            result["bag"] = "bag"
        return result

    def tick(t: float) -> None:
        if bar is not None:
            bar.n = min(round(t), bar.total)
            bar.refresh()

    stage = "building"  # then "flying", then "flown"
    try:
        if out is not None:
            out.mkdir(parents=True, exist_ok=True)
            from kite_msgs_py.bag import BagWriter

            # Chunks close by message count and size only, never on the wall clock: the same seed
            # then gives the same bag, byte for byte (the ROS recorder, a separate process that may be
            # killed, also closes them on time). An interrupted run still closes the bag (below).
            bag = BagWriter(out / "bag", flush_interval_s=None, flush_every=INPROCESS_CHUNK_MESSAGES)
        loop = ClosedLoop(config, recorder=(bag.write if bag is not None else None), view=viz)
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=round(config.settings.duration), unit="sim s", file=sys.stderr, leave=False,
                       disable=not sys.stderr.isatty())
        if out is not None:
            _write_yaml(out / "config.yaml", loop.config.to_dict())
        wall0 = time.perf_counter()
        stage = "flying"
        loop.run(progress=tick)
        summary = finish()
        if out is not None:
            write_summary(out, summary)  # first: a Ctrl-C while the plots are drawn keeps the flight
        stage = "flown"
        if out is not None and plots:
            # the configured curves: the start's, and those a plan or a move put it at
            curve = [c.sample(1000) for _, c in loop._configured_curves()] if loop.controller is not None else None
            settle = loop.settle_ns * 1e-9 if loop.settle_ns is not None else None
            try:
                summary["plots"] = write_plots(loop.record, curve, settle, out)
            except Exception as exc:  # noqa: BLE001 - the flight is flown and kept: a plot is no reason to fail it
                summary["plots_error"] = f"{type(exc).__name__}: {exc}"
            write_summary(out, summary)
    except BaseException as exc:  # Ctrl-C or a bug: close the bag, say what was flown, re-raise
        try:
            if stage == "building":  # nothing flown: close the bar; the bag (its static topics only) goes
                close()
                if bag is not None:
                    import shutil

                    shutil.rmtree(out / "bag", ignore_errors=True)
            elif stage == "flying":
                summary = finish()
                # a Ctrl-C (or SIGTERM, raised as one) is an interruption; anything else an error,
                # as the ROS plant says it (it had been "interrupted" too; a review)
                if isinstance(exc, KeyboardInterrupt):
                    summary["status"], summary["status_reason"] = "interrupted", repr(exc)
                else:
                    summary["status"], summary["status_reason"] = "error", f"{type(exc).__name__}: {exc}"
                if out is not None:
                    write_summary(out, summary)
        except Exception:  # never hide the original exception
            pass
        raise
    summary["_loop"] = loop
    return summary


def json_safe(value: Any) -> Any:
    """``value`` with every non-finite float (NaN, ±inf, NumPy's too) as None, recursively
    through dicts, lists and tuples, so that ``json.dumps`` writes strict JSON (``null``, never
    the ``NaN`` a strict parser refuses)."""
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):  # np.float64 is a float too
        return None
    return value


def summary_json(summary: dict[str, Any], **dumps) -> str:
    """A summary as strict JSON (:func:`json_safe`), keys sorted; ``dumps``: more json.dumps options."""
    return json.dumps(json_safe(summary), sort_keys=True, default=str, allow_nan=False, **dumps)


def _write_whole(path: Path, text: str) -> None:
    """``text`` to ``path``, written to a temporary file beside it and renamed: never half a file."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)


def write_summary(out: Path, summary: dict[str, Any]) -> None:
    """``summary.json``, whole or not at all."""
    _write_whole(out / "summary.json", summary_json(summary, indent=2) + "\n")


def _git_state(root: Path) -> tuple[str | None, bool | None]:
    """(commit, whether tracked files differ from it) of the git checkout at ``root``, or
    (None, None) where there is none (a wheel install) or git cannot say."""
    import subprocess

    if not (root / ".git").exists():
        return None, None
    try:
        commit = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True,
                                timeout=10, check=True).stdout.strip()
        changed = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                                 capture_output=True, text=True, timeout=10, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None, None
    return commit or None, bool(changed)


def provenance(command: list[str], flown_with: dict[str, Any]) -> dict[str, Any]:
    """How a run was flown, for ``provenance.json``: ``command`` (the program and its
    arguments as given), ``flown_with`` (the options that choose how, not what, config.yaml
    holds: transport, realtime, wall_clock, ins, viz), kitetrack's version, the digest of its
    source (:func:`kite_sim.sweep.code_version`, which names the code even outside git), the
    git commit of a checkout and whether its tracked files differ from it, Python's version
    and the time it started (UTC)."""
    import datetime
    import importlib.metadata
    import platform
    import shlex

    from kite_sim.sweep import code_version

    try:
        version = importlib.metadata.version("kitetrack")
    except importlib.metadata.PackageNotFoundError:  # run from a source tree that pip never saw
        version = None
    commit, changed = _git_state(Path(__file__).resolve().parents[2])
    return {
        "command": shlex.join(command),
        "argv": list(command),
        "flown_with": dict(flown_with),
        "kitetrack_version": version,
        "code_version": code_version(),
        "git_commit": commit,
        "git_tracked_changes": changed,
        "python": platform.python_version(),
        "started_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
    }


def write_provenance(out: Path, record: dict[str, Any]) -> None:
    """``out/provenance.json`` (:func:`provenance`), whole or not at all."""
    _write_whole(out / "provenance.json", json.dumps(record, indent=2) + "\n")


def _write_yaml(path: Path, data: dict) -> None:
    import yaml

    path.write_text(yaml.safe_dump(data, sort_keys=False))


def _save(fig, out: Path, name: str) -> str:
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(out / name, dpi=110)
    plt.close(fig)
    return name


def write_plots(record: RunRecord, reference_curve: np.ndarray | None, settle: float | None, out: Path) -> list[str]:
    """The four PNG plots of a run; returns their file names.

    ``record`` needs ``stamp_ns``, ``gamma``, ``reference``, ``steering`` and optionally
    ``weights``; ``reference_curve`` is (N, 3) points of γ_t over one lap, or a list of them
    (the configured curve and the ones a plan of moves put it at, in order), or None (a bag
    without its config: the answers' own γ_t are drawn as points); ``settle`` [s].
    Used for in-process runs and for runs rebuilt from a bag alike. A record without
    controller answers (``reference`` empty: a bag of measurements only) gets the
    trajectory plot alone.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rec = record
    names: list[str] = []
    if not rec.stamp_ns:
        return names
    t = np.array(rec.stamp_ns) * 1e-9
    gamma = np.array(rec.gamma)
    answered = len(rec.reference) == len(rec.gamma) and len(rec.steering) == len(rec.gamma)
    ref = np.array(rec.reference) if answered else None

    def azel(g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return np.degrees(np.arctan2(g[:, 1], g[:, 0])), np.degrees(np.arcsin(np.clip(g[:, 2], -1, 1)))

    fig, ax = plt.subplots(figsize=(7, 4.5))
    if reference_curve is not None:
        curves = reference_curve if isinstance(reference_curve, list) else [reference_curve]
        for k, c in enumerate(curves):
            a, e = azel(np.asarray(c))
            if k == 0:
                ax.plot(a, e, "k--", lw=1, label="reference γ_t")
            else:
                ax.plot(a, e, ls="--", color="0.55", lw=1, label="reference, moved" if k == 1 else None)
    elif ref is not None and len(ref):  # no configured curve (a bag alone): the γ_t the answers were given
        a, e = azel(ref)
        ax.plot(a, e, "k.", ms=1.5, label="reference γ_t (answered)")
    a, e = azel(gamma)
    ax.plot(a, e, lw=1, label="kite γ")
    ax.set_xlabel("azimuth [deg]")
    ax.set_ylabel("elevation [deg]")
    ax.set_title("Projected trajectory")
    ax.invert_xaxis()  # as seen from the ground station looking downwind
    ax.legend(loc="best")
    ax.set_aspect("equal", adjustable="datalim")
    names.append(_save(fig, out, "trajectory.png"))
    if not answered:
        return names

    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.plot(t, np.array(rec.steering), lw=1)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("steering u [rad]")
    ax.set_title("Steering input")
    ax.grid(alpha=0.3)
    names.append(_save(fig, out, "steering.png"))

    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.semilogy(t, np.maximum(np.linalg.norm(gamma - ref, axis=1), 1e-6), lw=1)
    if settle is not None:
        ax.axvline(settle, color="k", ls=":", label="settled (first full figure eight)")
        ax.legend(loc="best")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("‖γ − γ_t‖ [-]")
    ax.set_title("Linear tracking error")
    ax.grid(alpha=0.3)
    names.append(_save(fig, out, "tracking_error.png"))

    if rec.weights:
        w = np.array(rec.weights)  # (N, 3, n)
        fig, axes = plt.subplots(3, 1, figsize=(7, 6), sharex=True)
        for i, label in enumerate(("C_x", "C_y", "C_z")):
            axes[i].plot(t[: len(w)], w[:, i, :], lw=0.8)
            axes[i].set_ylabel(f"{label} weights")
            axes[i].grid(alpha=0.3)
        axes[-1].set_xlabel("time [s]")
        axes[0].set_title("Control-derivative estimator weights")
        names.append(_save(fig, out, "weights.png"))
    return names
