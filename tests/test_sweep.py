"""kite-sweep: planning, Dask execution, resumption after a kill, worker-count independence."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from kite_msgs_py.shm import SHM_DIR, remove_unused
from kite_sim import sweep

TINY = dict(sigmas=[0.0, 1.2], deltas=[1.0], runs=3, controllers=["adaptive"])


def table(path: Path) -> list[dict]:
    return sweep.read_table(path, timing=False)


def test_plan_has_every_combination_once_with_stable_ids():
    p = sweep.plan([0, 0.3, 0.6, 0.9, 1.2, 1.5, 1.8], [0.25, 0.5, 1, 2], 100, ["adaptive", "pi"])
    rows = p.rows()
    assert len(rows) == 7 * 4 * 100 * 2
    assert len({r["run_id"] for r in rows}) == len(rows)
    assert rows == p.rows()  # deterministic order
    assert sum(r["controller"] == "pi" and r["sigma"] == 1.2 and r["delta"] == 0.5 for r in rows) == 100


@pytest.mark.parametrize("kwargs, message", [
    (dict(TINY, runs=0), "--runs"),
    (dict(TINY, sigmas=[-1.0]), "--sigma"),
    (dict(TINY, deltas=[0.0]), "--delta"),
    (dict(TINY, controllers=["lqr"]), "--controller"),
])
def test_bad_plan_is_refused_with_the_option_named(kwargs, message):
    with pytest.raises(ValueError, match=message):
        sweep.plan(kwargs["sigmas"], kwargs["deltas"], kwargs["runs"], kwargs["controllers"])


def test_rows_are_identical_with_one_and_two_workers(tmp_path):
    p = sweep.plan(**TINY)
    sweep.run_sweep(p, tmp_path / "one", workers=1, progress=False)
    sweep.run_sweep(p, tmp_path / "two", workers=2, progress=False)
    one, two = table(tmp_path / "one"), table(tmp_path / "two")
    assert len(one) == 6
    assert one == two
    assert all(r["status"] == "completed" for r in one)
    # and a direct serial call gives the same figures
    direct = sweep.run_row(p.rows()[4])
    assert repr(direct["mean_tracking_error"]) == one[4]["mean_tracking_error"]


def _semaphores() -> list[str]:
    return [p.name for p in SHM_DIR.glob("sem.mp-*")] if SHM_DIR.is_dir() else []


def test_interrupted_sweep_resumes_and_runs_only_missing_rows(tmp_path):
    semaphores_before = set(_semaphores())
    out = tmp_path / "sweep"
    args = [sys.executable, "-m", "kite_sim.cli.sweep", "--sigma", "0", "0.6", "1.2", "--delta", "1", "--runs", "3",
            "--controller", "adaptive", "--workers", "1", "--no-plots", "--out", str(out)]
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    results = out / "results.csv"
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            if results.exists() and len(results.read_text().splitlines()) >= 1 + 3:
                break
            if proc.poll() is not None:
                break
            time.sleep(0.05)
        killed_early = proc.poll() is None
        os.killpg(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=30)
        # the group's multiprocessing resource tracker died with it: its named semaphores
        # (/dev/shm/sem.mp-*, 6 a run) would stay until a reboot
        time.sleep(0.5)  # (the workers' processes end after the group's leader)
        remove_unused(set(_semaphores()) - semaphores_before)
    partial = len(sweep.load_rows(results))
    assert killed_early and 3 <= partial < 9
    done = subprocess.run(args, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert f"({9 - partial} run now, {partial} reused)" in done.stdout
    reference = tmp_path / "reference"
    sweep.run_sweep(sweep.plan([0, 0.6, 1.2], [1.0], 3, ["adaptive"]), reference, workers=1, progress=False)
    assert table(out) == table(reference)


def test_a_failing_run_is_a_row_not_a_failed_sweep(monkeypatch):
    def boom(row):
        raise RuntimeError("plant exploded")

    first = sweep.plan(**TINY).rows()[0]  # planned (and validated) before the run goes wrong
    monkeypatch.setattr(sweep, "_config_for", boom)
    row = sweep.run_row(first)
    assert row["status"] == "error" and "plant exploded" in row["error"]


@pytest.mark.parametrize("bad, what", [(dict(first_seed=-1), "first-seed"),
                                       (dict(first_seed=2**63 - 2), r"^--first-seed = 9223372036854775806 is out of "
                                        r"range: must be >= 0 and <= 9223372036854775805"), (dict(max_duration=-5.0), "duration"),
                                       (dict(max_duration=math.nan), "duration"), (dict(cycles=-1.0), "cycles"),
                                       (dict(sigmas=[40.0]), r"^--controller adaptive --latency 0 --sigma 40 --delta 1: "
                                        r"turbulence.sigma_longitudinal = 40.0 is out of range"),
                                       (dict(deltas=[20.0]), r"^--delta 20.0 is out of range: must be > 0 and <= 10 1/s$"),
                                       (dict(controllers=["adaptive_compensated"], latencies=[2.0]),
                                        r"^--controller adaptive_compensated --latency 2 --sigma 0 --delta 1: "
                                        r"controller.dead_time = 2.0 is out of range: must be >= 0.0 and <= 1.0 \[s\]$")])
def test_plan_refuses_a_grid_point_the_configs_refuse(bad, what):
    with pytest.raises(ValueError, match=what) as info:
        sweep.plan(**{**TINY, **bad})
    assert "\n" not in str(info.value)


def test_run_ids_separate_every_input_and_grid_values_are_not_repeated():
    a = sweep.plan(**{**TINY, "deltas": [0.1234567]}).rows()[0]["run_id"]
    b = sweep.plan(**{**TINY, "deltas": [0.1234568]}).rows()[0]["run_id"]
    c = sweep.plan(**{**TINY, "deltas": [0.1234567], "max_duration": 20.0}).rows()[0]["run_id"]
    assert len({a, b, c}) == 3
    twice = sweep.plan(**{**TINY, "sigmas": [0.0, 0.0]})
    assert twice.sigmas == (0.0,) and len(twice.rows()) == len(sweep.plan(**{**TINY, "sigmas": [0.0]}).rows())


def test_error_rows_are_retried_not_reused(tmp_path, monkeypatch):
    p = sweep.plan(**TINY)
    real = sweep.run_row
    monkeypatch.setattr(sweep, "run_row", lambda row: {**{k: row[k] for k in ("run_id", "controller", "sigma",
                        "delta", "latency", "seed")}, "status": "error", "error": "transient"})
    first = sweep.run_sweep(p, tmp_path, workers=1, progress=False)
    monkeypatch.setattr(sweep, "run_row", real)
    second = sweep.run_sweep(p, tmp_path, workers=1, progress=False)
    assert first["ran"] == second["ran"] == len(p.rows())
    assert {r["status"] for r in second["rows"]} == {"completed"}


def test_ctrl_c_keeps_the_rows_done_and_says_so_in_one_line(tmp_path, monkeypatch, capsys):
    """Ctrl-C during a sweep: exit status 130 and one line saying how many rows the table keeps
    (the same command resumes), no traceback."""
    from kite_sim.cli import sweep as cli

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(sweep, "run_sweep", interrupted)
    assert cli.main(["--sigma", "0", "--delta", "1", "--runs", "2", "--controller", "pi", "--out", str(tmp_path / "s"),
                     "--no-plots"]) == 130
    err = capsys.readouterr().err.strip()
    assert err == (f"kite-sweep: interrupted; {tmp_path / 's' / sweep.RESULTS} keeps 0 of 2 rows (the same command "
                   "runs only the missing ones)")


def test_sigterm_keeps_the_rows_done_as_ctrl_c_does(tmp_path, monkeypatch, capsys):
    """SIGTERM (a batch system ending the job) stops a sweep as Ctrl-C does: the workers are
    shut down, one line says what the table keeps, exit status 143 (it exited silently, with
    leaked semaphores, a QA pass)."""
    from kite_sim.cli import sweep as cli

    def terminated(*args, **kwargs):
        os.kill(os.getpid(), signal.SIGTERM)
        raise AssertionError("SIGTERM did not stop the sweep")

    monkeypatch.setattr(sweep, "run_sweep", terminated)
    before = signal.getsignal(signal.SIGTERM)
    assert cli.main(["--sigma", "0", "--delta", "1", "--runs", "2", "--controller", "pi", "--out", str(tmp_path / "s"),
                     "--no-plots"]) == 143
    assert capsys.readouterr().err.strip() == (f"kite-sweep: interrupted; {tmp_path / 's' / sweep.RESULTS} keeps 0 "
                                               "of 2 rows (the same command runs only the missing ones)")
    assert signal.getsignal(signal.SIGTERM) is before


def test_an_unusable_out_a_foreign_results_file_or_no_scheduler_is_one_line(tmp_path, monkeypatch, capsys):
    """--out that is a file, a results.csv with other columns (another version's: rows appended
    to it would not match them), a scheduler that cannot be reached: one line each and no
    traceback; the foreign file is left as it was."""
    import dask.distributed

    from kite_sim.cli import sweep as cli

    grid = ["--sigma", "0", "--delta", "1", "--runs", "1", "--controller", "pi", "--no-plots"]
    (tmp_path / "file").write_text("x")
    assert cli.main([*grid, "--out", str(tmp_path / "file")]) == 2
    assert capsys.readouterr().err.strip() == (f"kite-sweep: cannot use {str(tmp_path / 'file')!r} as the output "
                                               "directory: File exists")
    old = tmp_path / "old"
    old.mkdir()
    (old / sweep.RESULTS).write_text("run_id,controller,status\nx,pi,completed\n")
    assert cli.main([*grid, "--out", str(old)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"kite-sweep: {old / sweep.RESULTS} has other columns than this version writes (run_id, "
                          "controller, status instead of run_id, controller, sigma,") and "\n" not in err
    assert (old / sweep.RESULTS).read_text() == "run_id,controller,status\nx,pi,completed\n"

    def unreachable(address, *args, **kwargs):
        raise OSError(f"Timed out trying to connect to {address} after 30 s")

    monkeypatch.setattr(dask.distributed, "Client", unreachable)
    assert cli.main([*grid, "--out", str(tmp_path / "s"), "--scheduler", "tcp://127.0.0.1:1"]) == 1
    assert capsys.readouterr().err.strip() == ("kite-sweep: error: cannot reach the Dask scheduler tcp://127.0.0.1:1: "
                                               "Timed out trying to connect to tcp://127.0.0.1:1 after 30 s")


def test_a_header_cut_off_by_a_kill_is_written_again(tmp_path):
    """A sweep killed while it wrote the header of results.csv: the next one starts the file
    afresh (the torn header had been dropped and the rows appended with none)."""
    p = sweep.plan(**TINY)
    (tmp_path / sweep.RESULTS).write_text("run_id,contr")
    assert sweep.load_rows(tmp_path / sweep.RESULTS) == {}
    result = sweep.run_sweep(p, tmp_path, workers=1, progress=False)
    assert result["ran"] == len(p.rows()) and len(sweep.load_rows(tmp_path / sweep.RESULTS)) == len(p.rows())
    assert (tmp_path / sweep.RESULTS).read_text().splitlines()[0] == ",".join(sweep.COLUMNS)


def test_a_sweep_draws_its_plots_and_a_signal_while_it_does_says_the_table_is_complete(tmp_path, monkeypatch,
                                                                                        capsys):
    """Without --no-plots the sweep draws Fig 5.5 and 5.13 from its table (a review found a
    NameError there that every --no-plots test missed); a SIGTERM while they are drawn ends
    the sweep with 143 and one line, the table complete, no traceback."""
    from kite_sim.cli import sweep as cli

    grid = ["--sigma", "0", "--delta", "1", "--runs", "1", "--controller", "pi", "--workers", "1",
            "--max-duration", "25", "--cycles", "0"]
    assert cli.main([*grid, "--out", str(tmp_path / "a")]) == 0
    plotted = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["plots"]
    assert plotted and all((tmp_path / "a" / p).stat().st_size > 0 for p in plotted)

    def terminated(*args, **kwargs):
        os.kill(os.getpid(), signal.SIGTERM)
        raise AssertionError("SIGTERM did not stop the sweep")

    monkeypatch.setattr(sweep, "write_plots", terminated)
    assert cli.main([*grid, "--out", str(tmp_path / "a")]) == 143  # the row is reused, then the plots
    assert capsys.readouterr().err.strip() == (f"kite-sweep: interrupted; {tmp_path / 'a' / 'sweep.csv'} holds all "
                                               "1 rows")


def test_a_results_file_of_another_version_without_a_newline_is_left_as_it_is(tmp_path):
    """Only the start of this version's own header counts as a header cut off by a kill; a
    file of other columns, even without its newline, is refused and not touched."""
    results = tmp_path / sweep.RESULTS
    results.write_text("run_id,controller,status")
    with pytest.raises(ValueError, match="has other columns than this version writes"):
        sweep.load_rows(results)
    assert results.read_text() == "run_id,controller,status"


def test_deferred_signals_act_once_the_block_is_over_a_second_at_once_and_ignored_ones_not_at_all():
    """stopsignals.deferred holds a SIGINT back while the block runs (the sweep's workers
    start and stop there) and delivers it afterwards to the handler in place before, unless
    told not to (an exception already on its way out); a second one acts at once; a signal
    that was ignored stays ignored (a background job's workers inherit that)."""
    from kite_sim import stopsignals

    seen = []
    before = signal.signal(signal.SIGINT, lambda signum, frame: seen.append(signum))
    try:
        with stopsignals.deferred():
            signal.raise_signal(signal.SIGINT)
            assert seen == [] and signal.getsignal(signal.SIGINT) is not signal.SIG_IGN
        assert seen == [signal.SIGINT]
        with stopsignals.deferred():
            signal.raise_signal(signal.SIGINT)
            signal.raise_signal(signal.SIGINT)
            assert seen == [signal.SIGINT] * 2  # the second acted at once
        assert seen == [signal.SIGINT] * 2
        with stopsignals.deferred(deliver=lambda: False):
            signal.raise_signal(signal.SIGINT)
        assert seen == [signal.SIGINT] * 2
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        with stopsignals.deferred():
            assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, before)


def test_a_sweep_runs_outside_the_main_thread_too(tmp_path):
    """Signal handlers can only be set in the main thread: run_sweep from another thread (a
    notebook's worker, a service) runs its rows instead of failing in the clean-up."""
    import threading

    p = sweep.plan([0.0], [1.0], 1, ["pi"], max_duration=5.0, cycles=0.0)
    result, failure = {}, []

    def go():
        try:
            result.update(sweep.run_sweep(p, tmp_path, workers=1, progress=False))
        except BaseException as exc:  # noqa: BLE001 - reported below
            failure.append(exc)

    worker = threading.Thread(target=go)
    worker.start()
    worker.join(120)
    assert not failure and result["ran"] == 1 and result["rows"][0]["status"] == "completed"


def test_a_last_row_cut_off_before_its_line_end_is_run_again(tmp_path):
    """A kill between a row's last field and its line end: the row is not taken as finished
    (it had been counted as reused, then dropped by the appender: lost from the table)."""
    results = tmp_path / sweep.RESULTS
    row = {c: "" for c in sweep.COLUMNS} | {"run_id": "r1", "status": "completed", "controller": "pi"}
    appender = sweep._Appender(results)
    appender.add(row)
    appender.close()
    assert list(sweep.load_rows(results)) == ["r1"]
    data = results.read_bytes()
    assert data.endswith(b"\r\n")
    results.write_bytes(data[:-2])  # every field there, the line end not
    assert sweep.load_rows(results) == {}
    sweep._Appender(results).close()
    assert results.read_bytes() == data[: data.index(b"\n") + 1]  # the header, in place


def test_the_code_version_moves_with_the_lift_data_as_with_the_code(tmp_path):
    """A sweep reuses a cached row only for the same code_version; the lift curve is read from
    kite_sim/data, so a changed table must change it too (it hashed *.py only: a review)."""
    import shutil

    src = Path(sweep.__file__).resolve().parents[1]
    copy = tmp_path / "src"
    shutil.copytree(src, copy, ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))

    def version() -> str:
        code = "import kite_sim.sweep as s, sys; assert s.__file__.startswith(sys.argv[1]); print(s.code_version())"
        return subprocess.run([sys.executable, "-c", code, str(copy)], env={**os.environ, "PYTHONPATH": str(copy)},
                              capture_output=True, text=True, check=True).stdout.strip()

    first = version()
    assert first == sweep.code_version()  # the copy is the same code and data
    spline = copy / "kite_sim" / "data" / "naca0018_lift_spline.csv"
    spline.write_text(spline.read_text() + "\n")
    second = version()
    (copy / "kite_controller" / "pi.py").write_text((copy / "kite_controller" / "pi.py").read_text() + "\n")
    assert len({first, second, version()}) == 3


def test_a_worker_with_other_code_than_the_sweep_s_makes_an_error_row_not_a_result():
    """On a cluster (--scheduler) the rows are flown by the workers' kitetrack, which may not
    be the client's: their figures were filed under the client's run_id (a review). A row
    carries the code_version its run_id was made of, and a worker with another refuses it as
    an error row (retried by the next sweep, never reused)."""
    row = sweep.plan(**TINY).rows()[0]
    assert row["code_version"] == sweep.code_version()
    out = sweep.run_row({**row, "code_version": "0123456789ab"})
    assert out["status"] == "error" and "mean_tracking_error" not in out
    assert out["error"] == (f"RuntimeError: this worker's kitetrack (code_version {sweep.code_version()}) is not the "
                            "sweep's (0123456789ab): install the same code on every worker")


def test_failed_runs_make_the_sweep_fail_and_bad_worker_counts_are_refused(tmp_path, monkeypatch, capsys):
    """A review: runs that failed (a worker lost, an exception) left kite-sweep exiting 0 with
    plots from the rest; workers=0 had run on every core and -1 waited for ever."""
    from kite_sim.cli import sweep as cli

    grid = ["--sigma", "0", "--delta", "1", "--runs", "1", "--controller", "pi", "--workers", "1",
            "--max-duration", "25", "--cycles", "0", "--no-plots"]
    monkeypatch.setattr(sweep, "run_row", lambda row: {**{k: row[k] for k in ("run_id", "controller", "sigma",
                        "delta", "latency", "seed")}, "status": "error", "error": "RuntimeError: lost"})
    assert cli.main([*grid, "--out", str(tmp_path / "a")]) == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == ("kite-sweep: error: 1 of 1 runs failed (RuntimeError: lost); the plots and figures leave them "
                       "out; the same command runs them again")
    agg = sweep.aggregate(sweep.read_table(tmp_path / "a"))
    assert [(v["runs"], v["completed"], v["errors"], v["incomplete"]) for v in agg.values()] == [(1, 0, 1, 0)]
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match="workers = .* is out of range: must be an integer >= 1"):
            sweep.run_sweep(sweep.plan(**TINY), tmp_path / "b", workers=bad, progress=False)


def test_rows_of_the_same_runs_from_other_code_are_counted_and_said_not_reused(tmp_path, monkeypatch, capsys):
    """A results.csv of the same runs flown by other code (another digest at the end of run_id)
    is run anew, and the dry run and the sweep say how many rows were passed over; rows of
    other runs (another seed) are not counted."""
    from kite_sim.cli import sweep as cli

    p = sweep.plan([0.0], [1.0], 2, ["pi"])
    rows = p.rows()
    fake = {k: "" for k in sweep.COLUMNS}
    with (tmp_path / sweep.RESULTS).open("w") as fh:
        fh.write(",".join(sweep.COLUMNS) + "\n")
        for run_id in (rows[0]["run_id"].rsplit("_", 1)[0] + "_0123456789",   # run 0, other code
                       rows[1]["run_id"].rsplit("_", 1)[0] + "_abcdefabcd",   # run 1, other code
                       rows[1]["run_id"].rsplit("_", 1)[0] + "_fedcbafedc",   # run 1, a third version
                       "pi_l0_s0_d1_r7_0123456789"):                          # a seed not in the plan
            fh.write(",".join({**fake, "run_id": run_id, "status": "completed"}[c] for c in sweep.COLUMNS) + "\n")
    assert sweep.superseded(rows, sweep.load_rows(tmp_path / sweep.RESULTS)) == 2
    args = ["--sigma", "0", "--delta", "1", "--runs", "2", "--controller", "pi", "--out", str(tmp_path), "--no-plots"]
    assert cli.main([*args, "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert f"already in {tmp_path}: 0; to run: 2" in out
    assert (f"2 run(s) of the plan have rows in {tmp_path / sweep.RESULTS} of other code (kite_sim, kite_controller, "
            "kite_msgs_py or the lift data) or another --max-duration/--cycles, not reused (code_version "
            f"{sweep.code_version()}; they stay in the file)") in out
    monkeypatch.setattr(sweep, "run_row", lambda row: {**{k: row[k] for k in ("run_id", "controller", "sigma",
                        "delta", "latency", "seed")}, "status": "completed", "error": ""})
    assert cli.main(args) == 0
    out = capsys.readouterr().out
    assert "(2 run now, 0 reused)" in out and "kite-sweep: 2 run(s) of the plan have rows" in out
    assert json.loads(out.strip().splitlines()[-1])["superseded"] == 2
    # the second time the plan's own rows are reused; the other code's stay in the file, said again
    assert cli.main(args) == 0
    out = capsys.readouterr().out
    assert "(0 run now, 2 reused)" in out and "kite-sweep: 2 run(s) of the plan have rows" in out
    assert json.loads(out.strip().splitlines()[-1])["superseded"] == 2


def test_ctrl_c_at_the_terminal_is_one_line_not_the_workers_tracebacks(tmp_path):
    """A terminal's Ctrl-C reaches the whole foreground process group, the Dask workers too:
    they ignore it (dask_setup, Dask's preload hook) and the sweep's process alone stops the
    sweep, so stderr is its one line (each worker had printed two KeyboardInterrupt
    tracebacks before it), exit status 130, the rows done kept."""
    semaphores_before = set(_semaphores())
    out = tmp_path / "sweep"
    args = [sys.executable, "-m", "kite_sim.cli.sweep", "--sigma", "0", "1.2", "--delta", "1", "--runs", "50",
            "--controller", "adaptive", "--workers", "2", "--no-plots", "--out", str(out)]
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True)
    results = out / "results.csv"
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            if results.exists() and len(results.read_text().splitlines()) >= 1 + 2:
                break
            time.sleep(0.05)
        running = proc.poll() is None
        os.killpg(proc.pid, signal.SIGINT)  # as the terminal sends it
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=30)
        time.sleep(0.5)
        remove_unused(set(_semaphores()) - semaphores_before)
    kept = len(sweep.load_rows(results))
    assert running and proc.returncode == 130
    assert err.strip() == (f"kite-sweep: interrupted; {results} keeps {kept} of 100 rows (the same command runs only "
                           "the missing ones)"), err[-2000:]
    assert 2 <= kept < 100
