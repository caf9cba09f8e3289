"""Tracking figures of a run, from its measurement/reference pairs alone.

Used by the in-process runner, the ROS runner and ``kite-analyze`` (which rebuilds the
pairs from a bag), so a flight recorded on hardware gets the same numbers as a simulation.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["cross_track_errors", "cross_track_by_segment", "tracking_summary", "tracking_errors", "outage_figures"]



def _trapezoid(y: np.ndarray, x: np.ndarray) -> float:
    """∫ y dx by the trapezoidal rule over 1-D samples, summed exactly as NumPy 2's
    ``np.trapezoid`` sums (so figures do not move), written out because NumPy 1.26 (Ubuntu
    24.04's, which an installed ROS 2 Jazzy's message modules are built against) has only
    ``np.trapz``."""
    return float(np.add.reduce(np.diff(x) * (y[1:] + y[:-1]) / 2.0))

def tracking_errors(gamma: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Linear tracking error ‖γ − γ_t‖ on the unit sphere for each pair (thesis (5.2))."""
    return np.linalg.norm(np.asarray(gamma) - np.asarray(reference), axis=1)


#: a gap between samples longer than this [s] starts the projection's search over (its window
#: reaches ~1 s of flight ahead)
CROSS_TRACK_GAP_S = 1.0


def cross_track_errors(gamma: np.ndarray, curve, state: dict | None = None, times=None) -> np.ndarray:
    """Distance ‖γ − γ_t(s*)‖ on the unit sphere from each measured γ to the reference *curve*
    ``curve`` (a :class:`kite_controller.reference.FigureEight`), s* the nearest table point
    in a progress window ahead of the previous sample's (``FigureEight.cross_track``), so the
    projection follows the lobe being flown. Unlike the pairing of (5.2) it does not depend on
    how the controller indexes s_c. The distance is to the chords between table points
    (``FigureEight.segment_distance``), so the table's spacing adds no floor. nan where γ is
    not finite. ``state`` (a dict) carries the projection's table index in and out, so a
    flight measured in pieces against one curve keeps its lobe across the pieces. ``times``
    [s]: a gap longer than :data:`CROSS_TRACK_GAP_S` starts the search over from the nearest
    table point (a 3-s dropout gap had left it behind the kite: 0.141 against 0.089; a review)."""
    gamma = np.asarray(gamma, dtype=float).reshape(-1, 3)
    out = np.full(len(gamma), np.nan)
    index = None if state is None else state.get("index")
    last_t = None if state is None else state.get("time")
    for k, g in enumerate(gamma):
        if not np.all(np.isfinite(g)):
            continue
        if times is not None:
            t = float(times[k])
            if last_t is not None and t - last_t > CROSS_TRACK_GAP_S:
                index = None
            last_t = t
        index = curve.table_index(g) if index is None else index
        index, _ = curve.cross_track(index, g)
        out[k] = curve.segment_distance(index, g)
    if state is not None:
        state["index"], state["time"] = index, last_t
    return out


def scheduled_curves(curve, reference_moves: str, stamps_s) -> list[tuple[float, Any]]:
    """[(from [s], curve)] of a run whose controller config has ``reference_moves``: ``curve``
    (the configured start) from the beginning, and the curve moved to each scheduled target from
    the stamp of the set it fell due at (:class:`kite_controller.controller.ReferenceSchedule`,
    run over the answered sets' ``stamps_s`` as the node and the runner run it). Without moves,
    [(−inf, curve)]."""
    from kite_controller.controller import ReferenceSchedule

    out = [(-math.inf, curve)]
    schedule = ReferenceSchedule(reference_moves)
    if schedule.moves:
        for t in stamps_s:
            target = schedule.due(round(float(t) * 1e9))
            if target is not None:
                out.append((float(t), curve.moved(*target)))
    return out


def cross_track_by_segment(times: np.ndarray, gamma: np.ndarray, curve) -> np.ndarray:
    """:func:`cross_track_errors` against ``curve``, or, for a list of (from [s], curve) as
    :func:`scheduled_curves` makes it, each sample against the curve of its time [s]."""
    if not isinstance(curve, list):
        return cross_track_errors(gamma, curve, times=times)
    x = np.full(len(times), np.nan)
    bounds = [t for t, _ in curve[1:]] + [math.inf]
    for (start, c), end in zip(curve, bounds):
        part = (times >= start) & (times < end)
        if part.any():
            # each curve searched afresh: the old curve's table index on a moved one had followed
            # the wrong lobe (0.0301 against the true 0.0051 after a move at once; a review)
            x[part] = cross_track_errors(np.asarray(gamma)[part], c, times=times[part])
    return x


#: a stretch between answered samples longer than this [s] (or 3 sampling intervals, the
#: median's, if longer) is a gap: left out of J and of the progress of s_c (the default
#: measurement_timeout: beyond it the controller is stale, and no answer is there to score)
GAP_S = 0.5


def _time_mean(y: np.ndarray, t: np.ndarray, gap: float) -> tuple[float | None, float]:
    """(1/T) ∫ y dt by the trapezoidal rule over the intervals no longer than ``gap`` [s], T
    their total length (None if it is 0), and the time left out [s]. Without a gap exactly
    :func:`_trapezoid` over the whole span, as before."""
    dt = np.diff(t)
    keep = dt <= gap
    if keep.all():
        return (float(_trapezoid(y, t) / (t[-1] - t[0])) if t[-1] > t[0] else None), 0.0
    span = float(np.add.reduce(dt[keep]))
    left_out = float(np.add.reduce(dt[~keep]))
    if not span > 0.0:
        return None, left_out
    return float(np.add.reduce((dt * (y[1:] + y[:-1]) / 2.0)[keep]) / span), left_out


def _progress(s_c: np.ndarray, reference_length: float) -> np.ndarray:
    """s_c's advance since the first finite value, at each finite sample, over the stretches in
    which it is one law's: a step outside the window in which a law keeps s_c across a
    re-acquisition (a quarter lap back to three quarters on; the kite flew on in a gap, and
    that counts) is a law started afresh — rebuilt, deactivated and activated again,
    restarted: its s_c starts again in [0, L) — and adds nothing. One stretch: exactly
    s_c − s_c[0]."""
    ds = np.diff(s_c)
    broken = (ds < -0.25 * reference_length) | (ds > 0.75 * reference_length)
    if not broken.any():
        return s_c - s_c[0]
    starts = np.concatenate(([0], np.flatnonzero(broken) + 1))
    ends = np.concatenate((starts[1:], [s_c.size]))
    out = np.empty_like(s_c)
    offset = 0.0
    for a, b in zip(starts, ends):
        out[a:b] = offset + (s_c[a:b] - s_c[a])
        offset = out[b - 1]
    return out


def outage_figures(times: np.ndarray, positions: np.ndarray, curve, outage_ns: tuple[int, int]) -> dict[str, Any]:
    """What became of the kite from a link outage on (the in-process loop's summary from its
    truth samples, kite-fly's ROS summary from the bag's measurement sets): its lowest
    elevation [deg] from the outage's start, and the mean cross-track error (the distance to
    ``curve``, the figure eight the ground controller was configured to fly, whoever steered; a
    plain mean over the samples) during the outage and after it; None where no sample falls.
    ``times`` [s], ``positions`` (n, 3) [m], ``outage_ns`` (start, end) [ns]."""
    start, end = (t * 1e-9 for t in outage_ns)
    times = np.asarray(times, dtype=float)
    positions = np.asarray(positions, dtype=float).reshape(-1, 3)
    after = times >= start
    if not after.any():
        return {"min_elevation_after_outage_deg": None, "mean_cross_track_error_outage": None,
                "mean_cross_track_error_after_outage": None}
    gamma = positions[after] / np.linalg.norm(positions[after], axis=1)[:, None]
    x = cross_track_by_segment(times[after], gamma, curve)
    during, later = times[after] < end, times[after] >= end
    return {
        "min_elevation_after_outage_deg": float(np.degrees(np.arcsin(gamma[:, 2].min()))),
        "mean_cross_track_error_outage": float(np.nanmean(x[during])) if during.any() else None,
        "mean_cross_track_error_after_outage": float(np.nanmean(x[later])) if later.any() else None,
    }


def tracking_summary(
    times: np.ndarray,
    gamma: np.ndarray,
    reference: np.ndarray,
    corrected_path_length: np.ndarray,
    steering: np.ndarray,
    reference_length: float,
    curve=None,
    gap_s: float = GAP_S,
) -> dict[str, Any]:
    """J of (5.2) after the first full figure eight, and companions.

    Parameters
    ----------
    times : (N,) sample times [s]
    gamma : (N, 3) measured projected positions r/|r|
    reference : (N, 3) the reference γ_t computed for each measurement
    corrected_path_length : (N,) s_c of each answer (nan when undefined)
    steering : (N,) commands [rad]
    reference_length : L of (5.1)
    curve : FigureEight, a list of (from [s], FigureEight), or None
        The reference curve flown; when given, ``mean_cross_track_error`` and
        ``max_cross_track_error`` (:func:`cross_track_errors`) over the same window as J. A
        list (:func:`scheduled_curves`) measures each sample against the curve configured at
        its time.
    gap_s : a stretch without answers longer than this [s] (or than 3 median sampling
        intervals) is a gap: the controller's ``measurement_timeout``. Gaps are left out of J
        (and of the cross-track J), whose T is then the time answered; ``tracking_gaps_s`` is
        the time left out of J. s_c's progress (settling, ``cycles``) skips a step no law
        makes (:func:`_progress`: a controller rebuilt, deactivated and activated again,
        restarted; its s_c starts again). Before, a 20-s hand-over to the pilot was averaged into J as
        a straight line between the answers on either side, and a restarted s_c took the
        figure eights flown before it away from ``cycles`` (a review of hardware-like bags).

    Returns a dict with ``settle_s`` (time the controller completed its first figure eight,
    i.e. s_c advanced by L; None if it never did), ``mean_tracking_error`` J =
    (1/T) ∫ ‖γ − γ_t‖ dt over [settle_s, end] by the trapezoidal rule on the actual stamps,
    ``max_tracking_error`` over the same window, ``cycles`` (figure eights flown after
    settling, a fraction: the last finite s_c's advance over the first, in L, less the one of
    settling; s_c's projection feedback, deviation 5, is in it), and steering statistics over
    the window (per answered sample, not weighted by time, and without the watchdog's commands
    in gaps). J, the maxima and the steering statistics are None when the window has no length
    (not settled, or settled at the last sample). A reference move made at once (slew rate 0)
    moves s_c with the curve and counts as progress: settling can come early after one.
    """
    times = np.asarray(times, dtype=float)
    out: dict[str, Any] = {
        "settle_s": None,
        "mean_tracking_error": None,
        "max_tracking_error": None,
        "cycles": 0.0,
        "tracking_gaps_s": None,
        "steering_rms": None,
        "steering_max_abs": None,
        "steering_rate_max_abs": None,
    }
    if curve is not None:
        out["mean_cross_track_error"] = out["max_cross_track_error"] = None
    if times.size == 0:
        return out
    err = tracking_errors(gamma, reference)
    s_c = np.asarray(corrected_path_length, dtype=float)
    finite = np.flatnonzero(np.isfinite(s_c))
    if not finite.size:
        return out
    gap = max(float(gap_s), 3.0 * float(np.median(np.diff(times)))) if times.size >= 2 else float(gap_s)
    progress = _progress(s_c[finite], reference_length)
    done = np.flatnonzero(progress >= reference_length)
    if done.size == 0:
        return out
    i0 = int(finite[done[0]])
    window = slice(i0, None)
    t = times[window]
    e = err[window]
    u = np.asarray(steering, dtype=float)[window]
    out["settle_s"] = float(times[i0])
    out["cycles"] = float(max(0.0, progress[-1] / reference_length - 1.0))
    if not (t.size >= 2 and t[-1] > t[0]):  # settled at the last sample: no window, no J (nor max, steering)
        return out
    out["mean_tracking_error"], out["tracking_gaps_s"] = _time_mean(e, t, gap)
    out["max_tracking_error"] = float(e.max())
    if curve is not None:
        x = cross_track_by_segment(times, gamma, curve)[window]
        ok = np.isfinite(x)
        if ok.sum() >= 2 and t[ok][-1] > t[ok][0]:
            out["mean_cross_track_error"] = _time_mean(x[ok], t[ok], gap)[0]
            out["max_cross_track_error"] = float(x[ok].max())
    # over the finite commands only: a bag may hold a foreign publisher's NaN or inf on kite/steering
    # (the plant refuses those), and a statistic must not become NaN for it
    ok = np.isfinite(u)
    if ok.any():
        u, tu = u[ok], t[ok]
        out["steering_rms"] = float(math.sqrt(np.mean(u * u)))
        out["steering_max_abs"] = float(np.max(np.abs(u)))
        if u.size >= 2 and tu[-1] > tu[0]:
            dt = np.diff(tu)
            step = dt > 0.0
            out["steering_rate_max_abs"] = float(np.max(np.abs(np.diff(u)[step] / dt[step])))
    return out


def pumping_cycle_starts(reel_speed, tether_length=None, cycle_start_length: float | None = None) -> list[int]:
    """Indices of the samples that start pumping cycles: the first reel-out sample (speed
    > 0) after each reel-in (speed < 0), and the run's first reel-out sample if the tether is
    then at ``cycle_start_length`` [m] (within 1 mm; both given), i.e. a stroke from the band's
    low end (see :func:`winch_summary`; a tether started below the band had its longer first
    stroke counted as a cycle, 794 W against 641 W; a review)."""
    v = np.asarray(reel_speed, dtype=float)
    reeled_in = False
    if cycle_start_length is not None and tether_length is not None:
        out = np.flatnonzero(v > 0.0)
        length = np.asarray(tether_length, dtype=float)
        reeled_in = bool(out.size) and abs(length[out[0]] - cycle_start_length) <= 1e-3
    starts = []
    for k, speed in enumerate(v):
        if speed > 0.0 and reeled_in:
            starts.append(k)
            reeled_in = False
        elif speed < 0.0:
            reeled_in = True
    return starts


def recovery_count(recovering) -> int | None:
    """Recoveries begun, from the ``winch_recovering`` flag of each truth sample (1 while the
    pumping winch powers the kite up for its airspeed, else 0): its rises, a run's first
    sample counting as one if set. None if a sample lacks the flag (NaN: a bag recorded
    before the name existed). A recovery lasts at least one sample (it ends at a later one),
    so this equals the winch's own count."""
    flags = np.asarray(recovering, dtype=float)
    if flags.size == 0 or not np.all(np.isfinite(flags)):
        return None
    on = flags > 0.5
    return int(on[0]) + int(np.count_nonzero(on[1:] & ~on[:-1]))


def winch_summary(times, ground_force, reel_speed, tether_length=None, cycle_start_length: float | None = None
                  ) -> dict[str, Any]:
    """Energy through the winch, and the pumping cycles, from the plant's truth samples.

    Parameters
    ----------
    times : array_like
        Sample times [s], increasing (``sim/truth`` stamps).
    ground_force : array_like
        Tether force at the ground attachment at each sample [N].
    reel_speed : array_like
        The reel speed flown from each sample on, reel-out positive [m/s].
    tether_length : array_like, optional
        The tether length at each sample [m].
    cycle_start_length : float, optional
        The length a cycle's reel-out starts from (the pumping winch's
        ``pumping_length_low``) [m]: the run's first reel-out starts a cycle only if the tether
        is no longer than this there (+1 mm), so a first stroke begun inside the band is not
        counted as a whole one. Without it (or without ``tether_length``) only reel-outs after
        a reel-in start cycles.

    Returns
    -------
    dict
        ``winch_energy_out_J``: Σ F·v·Δt over the samples reeling out (the energy a generator
        on the winch takes in) [J]; ``winch_energy_in_J``: Σ F·|v|·Δt over those reeling in
        (spent) [J]; ``pumping_cycles``: complete cycles, a cycle running from the first
        reel-out sample after a reel-in (or the run's first, see ``cycle_start_length``) to
        the next such sample; ``pumping_mean_power_W``: the net energy of the complete cycles
        over their duration [W] (None without one). Δt is the time to the next sample, so each
        speed counts over the interval it is flown; the last sample's speed is flown no more
        (Δt = 0).
    """
    t = np.asarray(times, dtype=float)
    force = np.asarray(ground_force, dtype=float)
    v = np.asarray(reel_speed, dtype=float)
    if t.size < 2:
        return {"winch_energy_out_J": 0.0, "winch_energy_in_J": 0.0, "pumping_cycles": 0, "pumping_mean_power_W": None}
    dt = np.append(np.diff(t), 0.0)
    work = force * v * dt
    starts = pumping_cycle_starts(v, tether_length, cycle_start_length)
    cycles = max(0, len(starts) - 1)
    power = None
    if cycles:
        a, b = starts[0], starts[-1]
        power = float(np.sum(work[a:b]) / (t[b] - t[a]))
    return {"winch_energy_out_J": float(np.sum(work[v > 0.0])), "winch_energy_in_J": float(np.sum(-work[v < 0.0])),
            "pumping_cycles": cycles, "pumping_mean_power_W": power}
