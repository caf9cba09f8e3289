# kite-actuator-bridge's parameters: kite/steering [rad] into the steering actuator's command,
# with a fail-safe of its own when the commands stop. Run it on the kite's computer beside the
# actuator's driver, with actuator/command remapped onto the driver's input (ros2_control's
# forward_command_controller: -r actuator/command:=steering_controller/commands). A starting
# point to edit: scale and offset are your actuator's (docs/hardware.md, section 3).
/**/kite_actuator_bridge:
  ros__parameters:
    bridge:
      scale: 1.0              # actuator units per rad of steering; its sign: which way the actuator turns
      offset: 0.0             # actuator command at u = 0, the kite's trim (where the fail-safe takes it)
      steering_limit: 0.015   # rad: commands beyond are clipped (the actuator's travel)
      command_timeout: 1.0    # s without kite/steering: the fallback controller's commands, else the
                              # fail-safe (more than the controller's measurement_timeout plus its
                              # watchdog's period)
      fallback_timeout: 1.0   # s: the fallback's commands (kite/steering_fallback) count while this fresh
      handback_delay: 2.0     # s of kite/steering back, without gaps, before the fallback hands it the kite
      handback_max_gap: 0.3   # s: a longer gap between its commands starts that wait again (> 1/rate)
      command_period: 0.1     # s: at a change of who steers, at most neutral_rate × this at once
      fallback_at_start: false  # true: fly the fallback before kite/steering's first command (a restart in flight)
      on_timeout: neutral     # ramp to the offset at neutral_rate (or hold); neither saves a kite in
                              # crosswind flight: run a fallback controller (docs/hardware.md, section 3)
      neutral_rate: 0.05      # rad/s
      output_rate: 10.0       # Hz, the fail-safe's commands
      message: multi_array    # std_msgs/Float64MultiArray (forward_command_controller) or float64
