# kite-controller's parameters for one kite: a starting point to copy and edit, not a tuned
# kite. The values are the thesis' (its simulated 20-kg, 11-m² kite); `kite-operator check`
# warns while kite_mass and kite_area are still these. Every parameter with its range and
# unit: docs/controller_node.md, "Parameters". A value out of range ends the node at start-up
# with one line naming it.
/**/kite_controller:
  ros__parameters:
    autostart: false          # fly only once an operator activates it (kite-operator fly)
    controller: adaptive      # adaptive (thesis §4.2) or pi (5.3); fixed at start-up
    kite_mass: 20.0           # kg, kite plus pod
    kite_area: 11.0           # m², projected area
    steering_limit: 0.015     # rad
    steering_rate_limit: 0.05 # rad/s
    rate: 10.0                # Hz, the measurement sets' nominal rate
    measurement_timeout: 0.5  # s: a longer gap is stale
    on_stale: neutral         # while stale: ramp the command to 0 at the rate limit (or hold)
    reference_azimuth: 0.0    # rad, from ground +x (downwind)
    reference_elevation: 0.5235987755982988  # rad (30°)
    dead_time: 0.0            # s, measurement stamp to actuation
    dead_time_source: measured  # dead_time plus the median age of the last 50 sets
