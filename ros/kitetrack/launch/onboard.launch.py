"""One kite's own computer (docs/hardware.md, section 3): kite-actuator-bridge between the
controllers and the steering actuator's driver, the fallback controller in hot standby beside
it, and on request the navigation adapter (an INS on the kite), in the kite's namespace.

    ros2 launch kitetrack onboard.launch.py namespace:=kite1 bridge_params:=$PWD/bridge.yaml \
        fallback_params:=$PWD/kite1_fallback.yaml actuator_topic:=steering_controller/commands \
        adapter:=true adapter_params:=$PWD/ins.yaml odometry_topic:=/ins/odometry imu_topic:=/ins/imu

The bridge forwards the ground controller's kite/steering to the actuator (``actuator/command``
remapped to ``actuator_topic``, relative: the kite's namespace) and, when it is silent for the
bridge's command_timeout (a lost link, a controller gone), flies the fallback's
kite/steering_fallback; with neither, its fail-safe (neutral, which does not save a kite in
crosswind flight: docs/results.md, "A lost link"). The ground controller must then stop
commanding through a long gap in its data (``stale_command_limit`` > 0 in its parameters,
e.g. 1.0 s): through a link that loses only the kite's data its held commands would keep the
bridge forwarding, and the fallback would never fly. The fallback controller comes up
unconfigured (``autostart: false``): ``kite-operator --namespace /kite1 --node
kite_controller_fallback fly`` before the flight, as for the ground controller. The fallback
needs the kite's data on the kite: with ``adapter:=true`` kite-nav-adapter runs here on the INS
(with the adapter on the ground, kite.launch.py's, the sets cross the link, and the fallback is
lost with it). The bridge's
end ends the launch (nothing would stand between the controllers and the actuator); a
fallback that ends leaves the bridge forwarding (the status says the fallback is silent). The
actuator's and the INS's drivers are the kite's own and are not started here.

The parameter files go to the nodes as ROS arguments (``--params-file FILE``), as in
kite.launch.py: a missing one ends the node at start-up, not a warning and a node on its
defaults (ros2/launch_ros#401).
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, Shutdown
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

PACKAGE = "kitetrack"


def generate_launch_description() -> LaunchDescription:
    namespace = LaunchConfiguration("namespace")
    config = PathJoinSubstitution([FindPackageShare(PACKAGE), "config"])
    return LaunchDescription([
        DeclareLaunchArgument("namespace", default_value="kite1",
                              description="the kite's namespace, the ground station's for it "
                                          "(relative: under a PushROSNamespace of an including launch file)"),
        DeclareLaunchArgument("bridge_params", default_value=PathJoinSubstitution([config, "actuator_bridge.yaml"]),
                              description="kite-actuator-bridge's parameters file (/**/kite_actuator_bridge: "
                                          "ros__parameters; scale and offset are your actuator's)"),
        DeclareLaunchArgument("actuator_topic", default_value="steering_controller/commands",
                              description="the steering actuator driver's command topic, which the bridge's "
                                          "actuator/command is remapped to (ros2_control's forward_command_controller "
                                          "reads <controller>/commands)"),
        DeclareLaunchArgument("fallback", default_value="true",
                              description="start the fallback controller (kite-controller --role fallback)"),
        DeclareLaunchArgument("fallback_params",
                              default_value=PathJoinSubstitution([config, "controller_fallback.yaml"]),
                              description="its parameters file (/**/kite_controller_fallback: ros__parameters)"),
        DeclareLaunchArgument("adapter", default_value="false",
                              description="start kite-nav-adapter here (the INS on the kite: its measurement sets "
                                          "reach the fallback without the link)"),
        DeclareLaunchArgument("adapter_params", default_value=PathJoinSubstitution([config, "nav_adapter.yaml"]),
                              description="kite-nav-adapter's parameters file (/**/kite_nav_adapter: ros__parameters)"),
        DeclareLaunchArgument("odometry_topic", default_value="nav/odometry",
                              description="the INS driver's nav_msgs/Odometry topic the adapter reads"),
        DeclareLaunchArgument("imu_topic", default_value="nav/imu",
                              description="the INS driver's sensor_msgs/Imu topic the adapter reads"),
        DeclareLaunchArgument("wind_topic", default_value="nav/wind",
                              description="the ground station's wind (geometry_msgs/Vector3Stamped) the adapter reads"),
        Node(package=PACKAGE, executable="kite-actuator-bridge", namespace=namespace,
             ros_arguments=["--params-file", LaunchConfiguration("bridge_params")],
             remappings=[("actuator/command", LaunchConfiguration("actuator_topic"))], output="screen",
             on_exit=Shutdown(reason="kite-actuator-bridge ended")),
        Node(package=PACKAGE, executable="kite-controller", namespace=namespace, arguments=["--role", "fallback"],
             ros_arguments=["--params-file", LaunchConfiguration("fallback_params")], output="screen",
             condition=IfCondition(LaunchConfiguration("fallback"))),
        Node(package=PACKAGE, executable="kite-nav-adapter", namespace=namespace,
             ros_arguments=["--params-file", LaunchConfiguration("adapter_params")],
             remappings=[("nav/odometry", LaunchConfiguration("odometry_topic")),
                         ("nav/imu", LaunchConfiguration("imu_topic")),
                         ("nav/wind", LaunchConfiguration("wind_topic"))],
             output="screen", condition=IfCondition(LaunchConfiguration("adapter"))),
    ])
