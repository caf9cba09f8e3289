# kite-nav-adapter's parameters: an INS/GNSS's nav_msgs/Odometry and sensor_msgs/Imu (and a
# ground station's wind) into the controller's measurement sets. A starting point to edit:
# the station's place and the wind direction are your site's (docs/hardware.md, section 2;
# every parameter: docs/controller_node.md, "Flying on an INS").
/**/kite_nav_adapter:
  ros__parameters:
    adapter:
      wind_from: 270.0                      # deg, where the mean wind comes from (clockwise from north)
      station_position: [0.0, 0.0, 0.0]     # m, the tether's ground attachment in the ENU frame
      sensor_offset: [0.0, 0.0, 0.0]        # m, the kite's point from the sensor, sensor body frame
      pod_axis: [0.0, 0.0, -1.0]            # unit vector from the kite towards the pod, sensor body frame
      twist_frame: body                     # the odometry's twist: body (REP 105) or world
      nav_frame: map                        # the odometry's frame_id (REP 105); "" accepts any, warned of
      wind_source: topic                    # nav/wind, or `parameter` with wind_speed
      angular_acceleration_window: 0.0      # s; 0.1 for a MEMS gyro when sensor_offset is not 0
