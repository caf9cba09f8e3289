# kite-controller's parameters for one kite: a starting point to copy and edit, not a tuned
# kite. The kite is the thesis' (its simulated 20-kg, 11-m² kite); `kite-operator check`
# warns while kite_mass and kite_area are still these. Every parameter with its range and
# unit: docs/controller_node.md, "Parameters". A value out of range ends the node at start-up
# with one line naming it.
/**/kite_controller:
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
    # s: stop the stale commands this long past measurement_timeout, then send nothing until a
    # set comes, so that kite-actuator-bridge hands the kite to the fallback controller on board
    # (onboard.launch.py, fallback:=true by default) also through a link that loses only the
    # kite's data: held commands would keep the bridge forwarding (docs/hardware.md, section 3).
    # 0 (the node's default) commands for as long as the data are stale: for a kite without a
    # fallback, where silence would hand the kite to the bridge's neutral
    stale_command_limit: 0.5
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
