"""Moving the figure eight in flight (thesis §6.2, smooth transitions): FigureEight.moved and
TrackingController.move_reference (pure, no ROS)."""

import math

import numpy as np
import pytest

from kite_controller import AdaptiveControllerConfig, PIControllerConfig, make_controller
from kite_controller.reference import FigureEight
from kite_msgs_py.config import ConfigError

from scripted_kite import circle_set


@pytest.fixture(scope="module")
def ref():
    return FigureEight()


S = np.linspace(0.0, 4.0 / 3.0, 501)


@pytest.mark.parametrize("azimuth_deg, elevation_deg", [(0.0, 25.0), (-12.0, 35.5), (7.0, 30.0), (0.0, 14.0)])
def test_a_moved_curve_is_the_figure_eight_built_at_the_new_start(ref, azimuth_deg, elevation_deg):
    az, el = math.radians(azimuth_deg), math.radians(elevation_deg)
    moved, built = ref.moved(az, el), FigureEight(az, el)
    assert (moved.azimuth, moved.elevation) == (az, el)
    for s in S:
        g, t, th, dth = moved.evaluate(s)
        g2, t2, th2, dth2 = built.evaluate(s)
        assert np.max(np.abs(np.subtract(g, g2))) < 2e-11 and np.max(np.abs(np.subtract(t, t2))) < 2e-11
        # (5.1) fixes θ_t(s) for every start; the closing θ0 is A − π/2 for all of them, which
        # the constructor's root finding (DOP853 at rtol 1e-12) gives to ~1e-12
        assert th == pytest.approx(th2, abs=5e-12) and dth == dth2
    assert np.max(np.abs(moved._tangent_table - built._tangent_table)) < 2e-11
    # closes on itself, and the search finds its points
    assert np.linalg.norm(moved.gamma(0.0) - moved.gamma(moved.length)) < 1e-12
    assert moved.closest(built.gamma(0.3), built.tangent(0.3), 0.05) == pytest.approx(0.3, abs=1e-9)
    assert moved.segment_distance(100, built.gamma(100 * built.step)) < 1e-10


def test_an_azimuth_move_is_a_rotation_about_the_vertical_and_leaves_the_original_alone(ref):
    before = [ref.evaluate(s) for s in S]
    moved = ref.moved(0.2, ref.elevation)
    c, s_ = math.cos(0.2), math.sin(0.2)
    rot = np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]])
    for s, (g, t, _, _) in zip(S, before):
        assert np.allclose(moved.gamma(s), rot @ g, atol=1e-14, rtol=0)
        assert np.allclose(moved.tangent(s), rot @ t, atol=1e-14, rtol=0)
    assert [ref.evaluate(s) for s in S] == before  # a new object: the old curve is untouched
    with pytest.raises(ValueError, match="elevation"):
        ref.moved(0.0, 2.0)


def _fly(ctrl, sets):
    return [ctrl.update(m) for m in sets]


def test_a_slewed_move_carries_the_start_point_at_the_slew_rate_and_keeps_the_law():
    # acquired where it is (the scripted circle passes 0.02 rad from the curve), not moved to it
    cfg = AdaptiveControllerConfig(reference_slew_rate=0.01, acquire_move_distance=10.0)
    ctrl = make_controller("adaptive", cfg)
    _fly(ctrl, [circle_set(k) for k in range(5)])
    weights = ctrl._weights().copy()
    s_before = ctrl._s
    target = math.radians(29.5)  # 0.00873 rad below: the slew takes 9 samples of 0.1 s (0.001 rad each)
    ctrl.move_reference(elevation=target)
    assert ctrl.reference_moving and ctrl.config.reference_elevation == target
    assert ctrl.config == cfg.replace(reference_elevation=target)
    assert np.array_equal(ctrl._weights(), weights) and ctrl._s == s_before  # nothing reset
    def restarted():
        pytest.fail("the law was reset or restarted by the move")

    ctrl._reset_law = ctrl._restart_law = restarted  # a move must not reach either
    elevations = []
    for k in range(5, 16):
        out = ctrl.update(circle_set(k))
        assert out.ok
        elevations.append(ctrl.reference.elevation)
    steps = np.diff([math.radians(30.0), *elevations])
    assert np.allclose(steps[:8], -0.001, rtol=0, atol=1e-12)  # rate × dt, tracked sample by sample
    assert elevations[8:] == [target] * 3 and not ctrl.reference_moving


def test_a_move_at_once_reacquires_the_reference_at_the_next_sample():
    ctrl = make_controller("pi", PIControllerConfig(reference_slew_rate=0.0))
    _fly(ctrl, [circle_set(k) for k in range(5)])
    ctrl.move_reference(azimuth=math.radians(5.0))
    assert not ctrl.reference_moving and ctrl.reference.azimuth == math.radians(5.0)
    m = circle_set(5)
    out = ctrl.update(m)
    gamma = m.position / np.linalg.norm(m.position)
    heading = m.velocity / np.linalg.norm(m.velocity)
    s = ctrl.reference.closest(gamma, heading, ctrl.config.acquire_heading_weight)
    assert out.corrected_path_length % ctrl.reference.length == pytest.approx(s, abs=1e-12)


@pytest.mark.parametrize("mu_definition, bound", [("thesis", 2e-4), ("lateral", 1e-5)])
def test_mu_rate_counts_the_curve_s_own_motion(mu_definition, bound):
    """dμ/dt of the telemetry against the central difference of μ, on a kite flying past a
    curve that is being moved: they agree to O(dt²) only with ∂γ_t/∂t in dμ/dt; the lateral μ
    = n·d also needs the normal's own turn ∂n/∂t·d (without it: 3.5e-5, with it 4.6e-6)."""
    cfg = PIControllerConfig(reference_slew_rate=0.02, path_length_gain=0.0, reference_elevation=math.radians(31.0),
                             acquire_move_distance=10.0, mu_definition=mu_definition)
    ctrl = make_controller("pi", cfg)
    dt = 0.02
    sets = [circle_set(k, dt=dt) for k in range(40)]
    outs = _fly(ctrl, sets[:10])
    ctrl.move_reference(elevation=math.radians(36.0))  # 0.087 rad at 0.02 rad/s: moving throughout
    outs += _fly(ctrl, sets[10:])
    assert ctrl.reference_moving
    mu = np.array([o.signed_tracking_error for o in outs])
    rate = np.array([o.signed_tracking_error_rate for o in outs])
    central = (mu[2:] - mu[:-2]) / (2 * dt)
    moving = slice(11, 37)  # central differences wholly inside the move
    assert np.max(np.abs(central[moving] - rate[1:-1][moving])) < bound
    # the curve's motion is ~0.02 rad/s across the kite's path: without it dμ/dt would be off by that
    assert np.max(np.abs(central[moving])) > 0.01


def test_move_reference_validates_like_the_config_and_reset_lands_on_the_target():
    ctrl = make_controller("adaptive", {"acquire_move_distance": 10.0})
    with pytest.raises(ConfigError, match="reference_elevation"):
        ctrl.move_reference(elevation=1.4)
    assert ctrl.config.reference_elevation == math.radians(30.0) and not ctrl.reference_moving
    _fly(ctrl, [circle_set(k) for k in range(3)])
    ctrl.move_reference(azimuth=0.1)
    ctrl.update(circle_set(3))
    assert ctrl.reference_moving and 0.0 < ctrl.reference.azimuth < 0.1
    ctrl.reset()
    assert (ctrl.reference.azimuth, ctrl.reference.elevation) == (0.1, math.radians(30.0))
    assert not ctrl.reference_moving


def test_far_from_the_curve_the_law_acquires_it_through_the_kite_and_carries_it_home():
    """Acquisition farther than acquire_move_distance (here a fresh law on a kite 0.02 rad off
    its curve): the curve is moved so that γ_t(s_c) is the kite's γ and θ_t keeps (5.1), then
    carried back to the config's start at the slew rate."""
    cfg = AdaptiveControllerConfig()
    ctrl = make_controller("adaptive", cfg)
    m = circle_set(0)
    gamma = m.position / np.linalg.norm(m.position)
    heading = m.velocity / np.linalg.norm(m.velocity)
    home = FigureEight()
    s_home = home.closest(gamma, heading, cfg.acquire_heading_weight)
    assert np.linalg.norm(home.gamma(s_home) - gamma) > cfg.acquire_move_distance
    out = ctrl.update(m)
    assert np.allclose(out.reference, gamma, rtol=0, atol=1e-12) and abs(out.signed_tracking_error) < 1e-12
    assert out.corrected_path_length == s_home and out.reference_turning_angle == home.theta(s_home)
    assert ctrl.reference_moving and ctrl.config == cfg  # the config's curve is where it goes
    distance = math.hypot((ctrl.reference.azimuth - cfg.reference_azimuth) * math.cos(ctrl.reference.elevation),
                          ctrl.reference.elevation - cfg.reference_elevation)
    steps = math.ceil(distance / (cfg.reference_slew_rate * 0.1))
    for k in range(1, steps + 1):
        assert ctrl.reference_moving
        ctrl.update(circle_set(k))
    assert not ctrl.reference_moving
    assert (ctrl.reference.azimuth, ctrl.reference.elevation) == (cfg.reference_azimuth, cfg.reference_elevation)


def test_near_the_curve_or_without_a_slew_the_acquisition_does_not_move_it():
    m = circle_set(0)
    for cfg in (AdaptiveControllerConfig(acquire_move_distance=0.05), AdaptiveControllerConfig(reference_slew_rate=0.0)):
        ctrl = make_controller("adaptive", cfg)
        ctrl.update(m)
        assert not ctrl.reference_moving and (ctrl.reference.azimuth, ctrl.reference.elevation) == (0.0, math.radians(30.0))


def test_a_kite_beyond_the_elevations_a_start_may_have_is_acquired_on_the_nearest_allowed_curve():
    """A kite at 80° (a start at most just below 1.3 rad, 74.5°): the curve's start is put at the
    top of its range, finite, and carried home from there."""
    ctrl = make_controller("pi", {})
    m = circle_set(0, elevation=math.radians(80.0), speed=5.0)
    gamma = m.position / np.linalg.norm(m.position)
    home = FigureEight()
    far = min(np.linalg.norm(home.sample(2000) - gamma, axis=1))
    out = ctrl.update(m)
    assert out.ok and ctrl.reference_moving
    assert ctrl.reference.elevation == pytest.approx(1.3, abs=1e-11) and ctrl.reference.elevation < 1.3
    assert all(math.isfinite(x) for x in out.reference) and 1e-4 < abs(out.signed_tracking_error) < far / 10


def test_retarget_takes_only_where_and_how_the_curve_moves():
    ctrl = make_controller("adaptive", {"acquire_move_distance": 10.0})
    _fly(ctrl, [circle_set(k) for k in range(3)])
    cfg = ctrl.config
    with pytest.raises(ValueError, match="not K"):
        ctrl.retarget(cfg.replace(K=2.0, reference_elevation=0.5))
    assert ctrl.config == cfg and not ctrl.reference_moving
    ctrl.retarget(cfg.replace(reference_elevation=0.5, reference_slew_rate=0.02, acquire_move_distance=0.5))
    assert ctrl.reference_moving and ctrl.config.reference_slew_rate == 0.02
    ctrl.update(circle_set(3))
    assert ctrl.reference.elevation == pytest.approx(math.radians(30.0) - 0.002, abs=1e-12)  # 0.02 rad/s × 0.1 s


def test_retarget_takes_on_stale_and_the_watchdog_then_follows_it():
    """on_stale changes what stale() does and nothing else: the law flies on, no move starts."""
    ctrl = make_controller("adaptive", {"acquire_move_distance": 10.0})  # acquired in place: no move under way
    _fly(ctrl, [circle_set(k) for k in range(3)])
    twin = make_controller("adaptive", {"acquire_move_distance": 10.0})
    _fly(twin, [circle_set(k) for k in range(3)])
    ctrl.retarget(ctrl.config.replace(on_stale="neutral"))
    assert not ctrl.reference_moving and ctrl.config.on_stale == "neutral"
    assert ctrl.update(circle_set(3)).steering == twin.update(circle_set(3)).steering
    late = circle_set(3).stamp_ns + 2_000_000_000
    held, ramped = twin.stale(late).steering, ctrl.stale(late).steering
    assert abs(ramped) == pytest.approx(max(0.0, abs(held) - 0.05 * 0.5), abs=1e-12)  # one clamped step to 0


def test_a_rebuilt_law_carries_on_the_curve_the_old_one_was_moving():
    old = make_controller("pi", {"acquire_move_distance": 10.0, "reference_slew_rate": 0.005})
    _fly(old, [circle_set(k) for k in range(3)])
    old.move_reference(elevation=0.5)
    old.update(circle_set(3))
    assert old.reference_moving
    new = make_controller("pi", old.config.replace(P=0.05))
    new.continue_reference(old.reference)
    assert new.reference is old.reference and new.reference_moving
    new.update(circle_set(4))  # acquired on the curve where it was
    assert new.reference is old.reference
    new.update(circle_set(5))  # and on towards 0.5 rad at the slew rate
    assert new.reference.elevation == pytest.approx(old.reference.elevation - 0.0005, abs=1e-12)
    flipped = make_controller("pi", old.config.replace(reference_direction="reversed"))
    flipped.continue_reference(old.reference)  # the other way round: a new curve, at once
    assert flipped.reference is not old.reference and not flipped.reference_moving


def test_a_planner_s_copy_of_a_moving_law_flies_the_curve_frozen_where_it_is():
    from kite_controller.supervisor import _copy_law

    law = make_controller("adaptive", {"acquire_move_distance": 10.0})
    _fly(law, [circle_set(k) for k in range(3)])
    law.move_reference(azimuth=0.1)
    law.update(circle_set(3))
    twin = _copy_law(law)
    assert law.reference_moving and not twin.reference_moving and twin.reference is law.reference
    twin.update(circle_set(4))
    assert twin.reference is law.reference  # no ~2 ms rebuild per rollout sample


def test_a_law_taking_over_a_flying_kite_slews_even_before_its_first_sample():
    """A rebuild carries the curve on (continue_reference); a second change before the next
    set (the node splits a parameter list into single sets) must slew from it, not jump."""
    old = make_controller("pi", {"acquire_move_distance": 10.0})
    _fly(old, [circle_set(k) for k in range(3)])
    old.move_reference(elevation=0.45)
    old.update(circle_set(3))
    new = make_controller("pi", old.config.replace(P=0.05))
    new.continue_reference(old.reference)
    new.retarget(new.config.replace(reference_slew_rate=0.02))
    assert new.reference is old.reference and new.reference_moving


def test_an_acquisition_move_across_the_back_of_the_window_goes_home_the_short_way():
    """reference_azimuth π and a kite 0.1 rad past it (azimuth −π + 0.1): the moved start lies
    within π of the config's, so the slew home is ~0.1 rad, not 2π − 0.1."""
    ctrl = make_controller("pi", {"reference_azimuth": math.pi})
    m = circle_set(0, phi0=math.pi + 0.1, wind=(-10.0, 0.0, 0.0))
    ctrl.update(m)
    assert ctrl.acquisition_moves == 1 and ctrl.reference_moving
    assert abs(ctrl.reference.azimuth - math.pi) < 0.4
    gamma = m.position / np.linalg.norm(m.position)
    assert np.allclose(ctrl.update(m.__class__(m.stamp_ns + 1, m.position, m.velocity, m.acceleration,
                                               m.apparent_wind, m.attitude)).reference, gamma, atol=1e-3)


def test_a_frozen_copy_does_not_move_its_curve_at_an_acquisition_either():
    from kite_controller.supervisor import _copy_law

    law = make_controller("adaptive", {})
    _fly(law, [circle_set(k) for k in range(3)])
    twin = _copy_law(law)
    far = circle_set(30, elevation=math.radians(40.0))  # after a gap, and 5° above the curve
    twin.update(far)
    assert twin.reference is law.reference and twin.acquisition_moves == law.acquisition_moves


@pytest.mark.parametrize("text, fragment", [
    ("60:0", "entry 1 '60:0' must be T:AZ:EL"), ("60:0:25 x:0:25", "entry 2 'x:0:25' must be T:AZ:EL"),
    ("60:0:80", "EL = 80.0 must be >= 5.73 and < 74.48 [deg]"), ("60:-181:30", "AZ = -181.0 must be >= -180"),
    ("60:0:25,30:0:30", "entry 2 T = 30.0 must be >= 60"), ("inf:0:30", "T = inf must be >= 0"),
])
def test_reference_moves_are_refused_in_one_line_naming_the_entry(text, fragment):
    with pytest.raises(ConfigError) as info:
        AdaptiveControllerConfig(reference_moves=text)
    message = str(info.value)
    assert message.startswith(f"controller.reference_moves = {text!r} is ") and fragment in message
    assert "\n" not in message


def test_the_schedule_counts_from_the_first_set_and_gives_the_last_entry_due():
    from kite_controller.controller import ReferenceSchedule

    s = ReferenceSchedule("1:0:25 1:2:26, 3:0:30")
    t0 = 7_000_000_000
    got = [s.due(t0 + k * 500_000_000) for k in range(9)]  # sets every 0.5 s from t0
    assert got[:2] == [None, None] and got[3] is None and got[4:6] == [None, None] and got[7:] == [None, None]
    assert got[2] == (math.radians(2.0), math.radians(26.0))  # two entries at 1 s: the last one wins
    assert got[6] == (0.0, math.radians(30.0))
    s.restart()
    assert s.due(100) is None and s.due(100 + 1_000_000_000) == (math.radians(2.0), math.radians(26.0))


def test_the_in_process_runner_moves_the_reference_on_schedule_and_records_the_moving_curve():
    from kite_msgs_py import topics
    from kite_sim.runner import ClosedLoop, SimulationConfig

    paths = []
    cl = ClosedLoop(SimulationConfig.from_dict({"simulation": {"duration": 30.0},
                                                "controller": {"reference_moves": "5:0:28"}}),
                    recorder=lambda topic, data, log: paths.append(log) if topic == topics.REFERENCE_PATH else None)
    cl.advance_to(4_950_000_000)
    assert cl.controller.config.reference_elevation == math.radians(30.0)
    cl.advance_to(5_000_000_000)  # the set stamped 5.0 s, the first one 5 s after the first set (0.0 s)
    assert cl.controller.config.reference_elevation == math.radians(28.0) and cl.controller.reference_moving
    cl.run()
    assert not cl.controller.reference_moving and cl.controller.reference.elevation == math.radians(28.0)
    # 2° (0.0349 rad) at 0.01 rad/s: 35 steps of 0.1 s from the set at 5.0 s, which already takes the
    # first; sent at 0, after that set, every second of stamps and on arrival (8.4 s)
    assert paths == [0, 5_000_000_000, 6_000_000_000, 7_000_000_000, 8_000_000_000, 8_400_000_000]
    summary = cl.summary()  # cross-track against the configured curve: 28° from the set at 5.0 s
    assert summary["status"] == "completed" and 0.0 < summary["mean_cross_track_error"] < 0.01


def test_a_reference_moves_value_that_is_not_a_string_is_refused_in_one_line():
    # YAML reads an unquoted 5:0:28 as the base-60 integer 18028
    with pytest.raises(ConfigError, match=r"^controller.reference_moves = 18028 has the wrong type: expected a string"):
        AdaptiveControllerConfig.from_dict({"reference_moves": 18028})


def test_the_runner_measures_the_cross_track_error_against_the_curve_configured_at_each_set():
    """Whatever moved the configured curve — the plan, or a move_reference on the running loop —
    each sample's cross-track distance is to the curve configured when it was answered; a
    scheduled target equal to the current one changes nothing (as on the node)."""
    from kite_sim.runner import ClosedLoop, SimulationConfig

    cl = ClosedLoop(SimulationConfig.from_dict({"simulation": {"duration": 12.0},
                                                "controller": {"reference_moves": "2:0:30"}}))
    cl.advance_to(5_000_000_000)
    assert not cl.controller.reference_moving  # 2:0:30 is where it already was
    cl.controller.move_reference(elevation=math.radians(29.0))
    cl.run()
    curves = cl._configured_curves()
    assert [t for t, _ in curves] == [-math.inf, 5_100_000_000 * 1e-9]  # noted at the next set answered
    assert curves[1][1].elevation == math.radians(29.0) and curves[0][1] is cl._start_curve


def test_the_plots_of_a_planned_run_draw_every_curve_it_was_configured_to_fly():
    """kite-analyze and the ROS transport's plots (bagrun.reference_curve over the answered
    stamps) and the in-process run's (its configured curves) draw the same curves."""
    from kite_sim import bagrun
    from kite_sim.runner import ClosedLoop, SimulationConfig

    cfg = SimulationConfig.from_dict({"simulation": {"duration": 6.0}, "controller": {"reference_moves": "2:0:29,4:3:29"}})
    cl = ClosedLoop(cfg)
    cl.run()
    drawn = bagrun.reference_curve(cfg, 200, record=cl.record)
    assert isinstance(drawn, list) and len(drawn) == 3
    for got, (_, curve) in zip(drawn, cl._configured_curves()):
        np.testing.assert_array_equal(got, curve.sample(200))
    assert np.allclose(drawn[2], FigureEight(math.radians(3.0), math.radians(29.0)).sample(200), atol=1e-10)
    assert bagrun.reference_curve(SimulationConfig.from_dict({}), 200, record=cl.record).shape == (200, 3)
