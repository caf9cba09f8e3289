"""Every sweep-based figure script runs on a reduced setting and writes its outputs."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"


def load(name: str):
    spec = importlib.util.spec_from_file_location(name, SCRIPTS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # so multiprocessing can pickle the script's functions
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("script, figures, result", [
    ("fig_5_5_and_5_13", ["fig_5_5.png", "fig_5_13.png", "adaptive_vs_pi.png"], "fig_5_5_and_5_13.json"),
    ("latency_study", ["latency_study.png"], "latency_study.json"),
])
def test_figure_script_runs_reduced(tmp_path, script, figures, result):
    code = load(script).main(["--reduced", "--workers", "1", "--sweep-dir", str(tmp_path / "sweep"),
                              "--figures-dir", str(tmp_path / "fig"), "--results-dir", str(tmp_path / "res")])
    assert code == 0
    for name in figures:
        assert (tmp_path / "fig" / name).stat().st_size > 2000
    data = json.loads((tmp_path / "res" / result).read_text())
    if script == "latency_study":
        for law in ("adaptive", "pi", "adaptive_compensated"):
            assert data["laws"][law]["latency_s"] == [0.0, 0.1, 0.2]
            assert sum(data["laws"][law]["completed"]) + sum(data["laws"][law]["crashed"]) <= 3
    else:
        assert data["runs"] == 8 and data["points"] == 2


def test_acceptance_script_runs_reduced(tmp_path):
    code = load("acceptance").main(["all", "--reduced", "--jobs", "2", "--figures-dir", str(tmp_path / "fig"),
                                    "--results-dir", str(tmp_path / "res")])
    assert code == 0
    for name in ("fig5_2_trajectory.png", "fig5_3_reel_out.png", "fig5_4_steering.png", "fig5_9_drift.png",
                 "fig5_10_wrong_estimates.png", "fig5_11_convergence.png", "fig5_12_pi_steering.png"):
        assert (tmp_path / "fig" / name).stat().st_size > 2000, name
    turbulence = json.loads((tmp_path / "res" / "turbulence.json").read_text())
    assert turbulence["seeds"] == [1, 2]
    holdout = json.loads((tmp_path / "res" / "turbulence_holdout.json").read_text())
    assert holdout["seeds"] == [11, 12] and len(holdout["J"]) == 2
    direction = json.loads((tmp_path / "res" / "reference_design.json").read_text())
    assert direction["seeds"] == [1, 2, 11, 12] and len(direction["turbulence_reversed"]["cross_track_J"]) == 4
    # flown the other way round, the calm figure eight is inside the steering authority
    calm = direction["calm"]
    assert calm["reversed"]["mean_tracking_error"] < 0.3 * calm["thesis"]["mean_tracking_error"]
    assert calm["reversed"]["steering_at_limit_fraction"] == 0.0 < calm["thesis"]["steering_at_limit_fraction"]
    assert (tmp_path / "fig" / "direction_reversed_calm.png").stat().st_size > 2000
    # kite-identify on the PI flights: the plant's lift slope for the kite node's own mass, to 1 %,
    # and 20/13.07 of it for the thesis' 20 kg (C/m is what the data fix)
    ident = json.loads((tmp_path / "res" / "identification.json").read_text())
    assert ident["seeds"] == [1, 2] and all(abs(r - 1.0) < 0.01 for r in ident["fit_for_the_kite_node"]["cy_over_lift_slope"])
    for cy20, cy in zip(ident["fit_for_20kg"]["cy"], ident["fit_for_the_kite_node"]["cy"]):
        assert cy20 == pytest.approx(cy * 20.0 / ident["kite_node_mass_kg"], rel=1e-12)
    assert ident["kite_mass_20_identified_cy"]["completed"] == 2


def test_tether_drag_study_runs_reduced(tmp_path):
    """acceptance.py tether_drag --reduced: every reading of the cable drag is flown, and the
    calm kite flies the faster the less drag its line has (the study's mechanism: authority
    grows with the airspeed squared while gravity's share of the turn falls)."""
    acceptance = load("acceptance")
    code = acceptance.main(["tether_drag", "--reduced", "--jobs", "2", "--figures-dir", str(tmp_path / "fig"),
                            "--results-dir", str(tmp_path / "res")])
    assert code == 0
    assert (tmp_path / "fig" / "tether_drag_J.png").stat().st_size > 2000
    data = json.loads((tmp_path / "res" / "tether_drag.json").read_text())
    scales = acceptance.TETHER_DRAG_SCALES
    assert data["plants"]["drag_2r_l_printed"] == {"tether": {"drag_coefficient": 1.22}}
    speeds = [data[f"drag_{k}"]["calm"]["crosswind_speed_mean"] for k in sorted(scales, key=scales.get)]
    assert speeds == sorted(speeds, reverse=True) and speeds[0] > speeds[-1] + 5.0
    for k in [f"drag_{k}" for k in scales] + ["radius_1mm"]:
        assert len(data[k]["seeds_1_10"]["J"]) == len(data[k]["holdout"]["J"]) == 2
        assert len(data[k]["one_cycle"]["J"]) == 2 and data[k]["reel_2mps"]["tether_length_end_m"] > 300.0


def test_pumping_cycle_script_runs_reduced(tmp_path):
    """scripts/pumping_cycle.py --reduced: 300 ↔ 310 m for 150 s, a few runs of each kind; the
    calm default run completes whole cycles and makes net energy, and the figure is drawn."""
    code = load("pumping_cycle").main(["--reduced", "--jobs", "2", "--figures-dir", str(tmp_path / "fig"),
                                       "--results-dir", str(tmp_path / "res")])
    assert code == 0
    assert (tmp_path / "fig" / "pumping_cycle.png").stat().st_size > 2000
    data = json.loads((tmp_path / "res" / "pumping_cycle.json").read_text())
    assert data["command"].endswith("--reduced") and data["defaults"]["pumping_length_high"] == 310.0
    calm = data["calm_default"]
    assert calm["status"] == "completed" and calm["pumping_cycles"] >= 2 and calm["pumping_mean_power_W"] > 0.0
    assert [r["seed"] for r in data["sigma_1_2"]] == [1, 2] and len(data["calm_grid"]) == 2
    assert len(data["elevation_calm"]) == len(data["elevation_20_sigma_1_2"]) == 1
    assert len(data["constant_reel_out"]) == 2
    row, = data["airspeed_recovery_summary"]  # the figure eight moved up; the reel-in recovers below 20 m/s
    assert row["runs"] == 1 and row["recoveries"] == data["airspeed_recovery"][0]["pumping_reel_in_recoveries"] >= 1


def test_lever_arm_window_study_measures_the_term_it_adds():
    """scripts/lever_arm_window.py on a noise-free gyro: without the window the error is the
    left-out |ω̇ × o| itself, 4 m · 0.8 · 2π/5 rad/s² = 4.02 m/s² at the sets where the turn
    rate changes fastest (t = 2.5 s, 5 s, ...); with a 0.1-s window what is left is the fit's
    smoothing of the sine, a relative (kh)²/10 ≈ 4e-4 of that, under 2 mm/s²."""
    study = load("lever_arm_window")
    left_out = study.errors(0.0, 0.0)
    assert left_out.max() == pytest.approx(4.0 * 0.8 * 2.0 * 3.141592653589793 / 5.0, rel=1e-9)
    assert study.errors(0.1, 0.0).max() < 2e-3
