"""One kite's ground-station side (docs/hardware.md, sections 1-5): the controller, and on
request the navigation adapter and the recorder, in the kite's namespace.

    ros2 launch kitetrack kite.launch.py namespace:=/kite1 \
        controller_params:=/path/kite1.yaml adapter:=true adapter_params:=/path/ins.yaml \
        record:=true record_out:=flights/kite1-$(date +%Y%m%d-%H%M)

With the example parameters' ``autostart: false`` the controller starts unconfigured and
steers nothing until ``kite-operator --namespace /kite1 fly``; Ctrl-C (SIGINT to every node)
stops the nodes and closes the bag. The INS driver and the steering actuator's driver are the
kite's own and are not started here. The simulated graph has no launch file:
``ros2 run kitetrack kite-fly --transport ros`` starts it, its sim clock in lockstep.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

PACKAGE = "kitetrack"


def generate_launch_description() -> LaunchDescription:
    namespace = LaunchConfiguration("namespace")
    config = PathJoinSubstitution([FindPackageShare(PACKAGE), "config"])
    record_out = LaunchConfiguration("record_out")
    return LaunchDescription([
        DeclareLaunchArgument("namespace", default_value="/kite1",
                              description="the kite's namespace: every contract topic is relative to it"),
        DeclareLaunchArgument("controller_params", default_value=PathJoinSubstitution([config, "controller.yaml"]),
                              description="kite-controller's parameters file (/**/kite_controller: ros__parameters)"),
        DeclareLaunchArgument("adapter", default_value="false",
                              description="start kite-nav-adapter (an INS's nav_msgs/Odometry and sensor_msgs/Imu "
                                          "into the measurement topics)"),
        DeclareLaunchArgument("adapter_params", default_value=PathJoinSubstitution([config, "nav_adapter.yaml"]),
                              description="kite-nav-adapter's parameters file (/**/kite_nav_adapter: ros__parameters)"),
        DeclareLaunchArgument("record", default_value="false",
                              description="start kite-record (--topics all) into record_out"),
        DeclareLaunchArgument("record_out", default_value="",
                              description="the bag directory kite-record writes (docs/ros.md, \"Recording\")"),
        Node(package=PACKAGE, executable="kite-controller", namespace=namespace,
             parameters=[LaunchConfiguration("controller_params")], output="screen"),
        Node(package=PACKAGE, executable="kite-nav-adapter", namespace=namespace,
             parameters=[LaunchConfiguration("adapter_params")], output="screen",
             condition=IfCondition(LaunchConfiguration("adapter"))),
        Node(package=PACKAGE, executable="kite-record", namespace=namespace,
             arguments=["--out", record_out, "--topics", "all"], output="screen",
             condition=IfCondition(LaunchConfiguration("record"))),
    ])
