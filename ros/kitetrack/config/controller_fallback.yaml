# The fallback controller's parameters (kite-controller --role fallback, node
# kite_controller_fallback): the kite's own controller, on its computer beside
# kite-actuator-bridge, in hot standby on the kite's data; the bridge flies its commands while
# the ground controller's are silent (docs/hardware.md, section 3). The same kite and law as
# controller.yaml, but for stale_command_limit (tests/test_ros_package.py checks the two agree): edit both, or give the
# fallback another law here (controller: pi). rcl's parameter files have no YAML aliases, so
# the entry is written out again under the fallback's node name.
/**/kite_controller_fallback:
  ros__parameters:
    autostart: false          # fly only once an operator activates it (kite-operator fly)
    controller: adaptive      # adaptive (thesis §4.2) or pi (5.3); fixed at start-up
    kite_mass: 20.0           # kg, kite plus pod
    kite_area: 11.0           # m², projected area
    # the side-force control derivative for kite_mass above: the law flies on C_y/m ((4.5)).
    # 6.3 is the thesis kite's lift slope, right for the 13 kg its simulated side force moves,
    # not for 20 kg (there 9.64). Replace it by kite-identify's C_y from a piloted flight of
    # your kite, for the kite_mass above (docs/hardware.md, section 4; `kite-operator check`
    # warns while it is 6.3).
    initial_cy: 6.3
    steering_limit: 0.015     # rad
    steering_rate_limit: 0.05 # rad/s
    rate: 10.0                # Hz, the measurement sets' nominal rate
    measurement_timeout: 0.5  # s: a longer gap is stale
    on_stale: neutral         # while stale: ramp the command to 0 at the rate limit (or hold)
    stale_command_limit: 0.0  # s: the kite's last controller commands through any gap (not controller.yaml's)
    reference_azimuth: 0.0    # rad, from ground +x (downwind)
    reference_elevation: 0.5235987755982988  # rad (30°)
    dead_time: 0.0            # s, measurement stamp to actuation
    dead_time_source: measured  # dead_time plus the median age of the last 50 sets
    # kitetrack's tuned profile (docs/controller.md, deviations 10-12 and 15; the node's own
    # defaults are the thesis' values). In simulation, with kite_mass the 13 kg its side force
    # moves, it tracks to J 0.0055 at σ = 1.2 m/s against 0.0139 with the thesis' values
    # (docs/results.md). Delete these three lines to fly the thesis' law.
    I: 2.0
    estimator_error: end
    preview_horizon: 2.0
