"""The clairvoyant planner of scripts/oracle_bound.py: its pieces hold the law's limits, measure
cross-track distance, forecast the gust as the OU conditional mean, and its copies of the
plant see exactly the future the real plant meets."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from kite_controller.reference import FigureEight
from test_figure_scripts import load

ob = load("oracle_bound")


def test_controls_hold_magnitude_and_rate_limits():
    lim, du = 0.015, 0.005
    u = ob._controls(-0.01, np.array([lim, -lim, 0.3 * lim]), per_segment=4, lim=lim, du=du)
    assert u.shape == (12,)
    assert np.all(np.abs(u) <= lim + 1e-15)
    steps = np.diff(np.concatenate(([-0.01], u)))
    assert np.all(np.abs(steps) <= du + 1e-15)
    # from −0.01 at the rate limit: −0.005, 0.0, 0.005, 0.01 (towards 0.015, not reached)
    np.testing.assert_allclose(u[:4], [-0.005, 0.0, 0.005, 0.01], atol=1e-15)
    # the last level is reached and then held
    np.testing.assert_allclose(u[-2:], [0.3 * lim, 0.3 * lim], atol=1e-15)


def test_cross_track_is_zero_on_the_curve_and_follows_the_lobe_being_flown():
    ref = FigureEight()
    track = ob.CrossTrack(ref)
    # at the crossing (s = 0 and s = L/2 are both there) a start on s = 0 stays on that branch
    index = track.start(ref.gamma(0.0))
    assert index == 0
    for s in np.linspace(0.0, 0.6 * ref.length, 200)[1:]:
        index, d = track.step(index, ref.gamma(s))
        assert d < 1e-3  # the 4096-point table's spacing is L/4096 = 3.3e-4
        assert abs(index * ref.step - s) < 2 * ref.step
    # a point 0.01 off the curve, across the tangent, is 0.01 away
    s = 0.1
    g = ref.gamma(s)
    normal = np.cross(g, ref.tangent(s))
    off = g + 0.01 * normal
    off /= np.linalg.norm(off)
    _, d = track.step(round(s / ref.step), off)
    assert d == pytest.approx(0.01, rel=2e-3)


def test_expected_gust_is_the_ou_conditional_mean():
    from kite_sim.wind import DecayingGust, WindConfig

    g0 = np.array([1.0, -0.5, 0.25])
    fc = DecayingGust(WindConfig(), g0, t_now=10.0, rate=1.0)
    seg = fc.segment(10.0, 12.0)
    for t in (10.0, 10.5, 11.0, 12.0):
        wind = seg.at(np.array([0.0, 0.0, 100.0]), t)
        np.testing.assert_allclose(wind - np.array([6.0, 0.0, 0.0]), g0 * math.exp(-(t - 10.0)), rtol=1e-12, atol=1e-12)


def test_plant_copies_meet_the_same_gusts_as_the_plant():
    """The planner is clairvoyant because a deep copy carries the wind model's random state."""
    from kite_sim.runner import ClosedLoop, SimulationConfig

    cl = ClosedLoop(SimulationConfig.from_dict(ob.experiment_config("turbulence", seed=3, duration=5.0)))
    plant = cl.plant
    plant.set_controls(steering=0.005)
    twin = copy.deepcopy(plant)
    for _ in range(10):
        plant.step(0.1)
        twin.step(0.1)
    np.testing.assert_array_equal(plant.sample().position, twin.sample().position)
    np.testing.assert_array_equal(plant.sample().wind, twin.sample().wind)


def test_script_runs_reduced_and_writes_its_table(tmp_path):
    import json

    out = tmp_path / "oracle.json"
    assert ob.main(["--seeds", "1", "--duration", "3", "--horizon", "1", "--workers", "1", "--out", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["seeds"] == [1] and data["forecast"] == "exact" and data["oracle_completed"] == 1
    row = data["rows"][0]
    # no settle within 3 s: the window starts at 30 s, after the run; the planner flew all 30 samples
    assert row["oracle_status"] == "completed" and row["oracle_cross_track_J"] is None
    # six plans of two levels, each tried at up to seven other values, plus the shifted plan,
    # the law flying on and the law's commands as levels
    assert 6 * (3 + 2 * 4) <= row["oracle_rollouts"] <= 6 * (3 + 2 * 7)
    assert 0.0 <= row["oracle_law_segment_fraction"] <= 1.0


def test_law_copy_flies_the_commands_of_the_closed_loop():
    """The planner's candidate "the law flying on" is the law: fed the same plant's samples at
    the 0.1-s instants it gives ClosedLoop's commands (to rounding of the plant's clock)."""
    from kite_sim.runner import ClosedLoop, SimulationConfig

    d = ob.experiment_config("turbulence", seed=2, duration=3.0)
    ref = ClosedLoop(SimulationConfig.from_dict(d)).run()
    cl = ClosedLoop(SimulationConfig.from_dict(d))
    law = ob.LawCopy(cl.controller, cl.sensors)
    flown = []
    for k in range(30):
        u = law.command(cl.plant, k)
        flown.append(u)
        cl.plant.set_controls(steering=u)
        cl.plant.step(ob.DT)
    np.testing.assert_allclose(flown, ref.record.steering[:30], rtol=0, atol=1e-9)
    assert max(abs(u) for u in flown) > 1e-3  # it steered


def test_causal_copies_do_not_see_the_real_gusts():
    from kite_sim.runner import ClosedLoop, SimulationConfig
    from kite_sim.wind import DecayingGust, WindConfig

    cl = ClosedLoop(SimulationConfig.from_dict(ob.experiment_config("turbulence", seed=4, duration=5.0)))
    track = ob.CrossTrack(cl.controller.reference)
    index = track.start(ob._unit(cl.plant.sample().position))
    controls = np.full(20, 0.004)
    exact, _ = ob._rollout(cl.plant, index, controls, track)
    again, _ = ob._rollout(cl.plant, index, controls, track)
    mean, _ = ob._rollout(cl.plant, index, controls, track, DecayingGust(WindConfig(), np.zeros(3), 0.0, 1.0))
    assert exact == again and mean != exact
    assert cl.plant.time == 0.0  # the rollouts flew copies
