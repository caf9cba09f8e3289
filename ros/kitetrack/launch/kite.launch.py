"""One kite's ground-station side (docs/hardware.md, sections 1-5): the controller, and on
request the navigation adapter, the view and the recorder, in the kite's namespace.

    ros2 launch kitetrack kite.launch.py namespace:=kite1 controller_params:=$PWD/kite1.yaml \
        adapter:=true adapter_params:=$PWD/ins.yaml odometry_topic:=/ins/odometry imu_topic:=/ins/imu \
        wind_topic:=/station/wind viz:=true record:=true record_out:=flights/kite1-$(date +%Y%m%d-%H%M)

With the example parameters' ``autostart: false`` the controller starts unconfigured and
steers nothing until ``kite-operator --namespace /kite1 fly``. Ctrl-C (SIGINT to every node)
stops the nodes and closes the bag; a controller that ends (a bad parameter: exit
2, naming the file or the value) ends the launch, so the recorder closes its bag too, while a recorder that ends leaves the
controller flying. The INS driver and the steering actuator's driver are the kite's own and
are not started here. The simulated graph has no launch file:
``ros2 run kitetrack kite-fly --transport ros`` starts it, its sim clock in lockstep.

The parameter files go to the nodes as ROS arguments (``--params-file FILE``), not as launch_ros'
``parameters``: for a path that is not a file launch_ros only warns and starts the node without
it (ros2/launch_ros#401): the controller then flies on its built-in defaults (the thesis' kite,
not yours; they included ``autostart: true`` until the thirtieth session). As a ROS argument a
missing file ends the node at start-up (exit 2, the file named).
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction, Shutdown
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

PACKAGE = "kitetrack"


def _check_record_out(context, *args, **kwargs):
    """record:=true needs record_out: refused before any node starts."""
    record = context.launch_configurations.get("record", "false").strip().lower()
    if record in ("true", "1") and not context.launch_configurations.get("record_out", "").strip():
        raise RuntimeError("record:=true needs record_out:=DIR, the bag directory kite-record writes")
    return []


def generate_launch_description() -> LaunchDescription:
    namespace = LaunchConfiguration("namespace")
    config = PathJoinSubstitution([FindPackageShare(PACKAGE), "config"])
    return LaunchDescription([
        DeclareLaunchArgument("namespace", default_value="kite1",
                              description="the kite's namespace: every contract topic is relative to it "
                                          "(relative: under a PushROSNamespace of an including launch file)"),
        DeclareLaunchArgument("controller_params", default_value=PathJoinSubstitution([config, "controller.yaml"]),
                              description="kite-controller's parameters file (/**/kite_controller: ros__parameters)"),
        DeclareLaunchArgument("adapter", default_value="false",
                              description="start kite-nav-adapter (an INS's nav_msgs/Odometry and sensor_msgs/Imu "
                                          "into the measurement topics)"),
        DeclareLaunchArgument("adapter_params", default_value=PathJoinSubstitution([config, "nav_adapter.yaml"]),
                              description="kite-nav-adapter's parameters file (/**/kite_nav_adapter: ros__parameters)"),
        DeclareLaunchArgument("odometry_topic", default_value="nav/odometry",
                              description="the INS driver's nav_msgs/Odometry topic the adapter reads"),
        DeclareLaunchArgument("imu_topic", default_value="nav/imu",
                              description="the INS driver's sensor_msgs/Imu topic the adapter reads"),
        DeclareLaunchArgument("wind_topic", default_value="nav/wind",
                              description="the ground station's wind (geometry_msgs/Vector3Stamped) the adapter reads"),
        DeclareLaunchArgument("record", default_value="false",
                              description="start kite-record (--topics all) into record_out"),
        DeclareLaunchArgument("record_out", default_value="",
                              description="the bag directory kite-record writes (docs/ros.md, \"Recording\")"),
        DeclareLaunchArgument("viz", default_value="false",
                              description="start kite-viz: the flight for RViz 2 / Foxglove, viz/* in the namespace, "
                                          "frame ground (docs/ros.md, \"Viewing a flight\")"),
        OpaqueFunction(function=_check_record_out),
        Node(package=PACKAGE, executable="kite-controller", namespace=namespace,
             ros_arguments=["--params-file", LaunchConfiguration("controller_params")], output="screen",
             on_exit=Shutdown(reason="kite-controller ended")),
        Node(package=PACKAGE, executable="kite-nav-adapter", namespace=namespace,
             ros_arguments=["--params-file", LaunchConfiguration("adapter_params")],
             remappings=[("nav/odometry", LaunchConfiguration("odometry_topic")),
                         ("nav/imu", LaunchConfiguration("imu_topic")),
                         ("nav/wind", LaunchConfiguration("wind_topic"))],
             output="screen", condition=IfCondition(LaunchConfiguration("adapter"))),
        Node(package=PACKAGE, executable="kite-viz", namespace=namespace, output="screen",
             condition=IfCondition(LaunchConfiguration("viz"))),
        Node(package=PACKAGE, executable="kite-record", namespace=namespace,
             arguments=["--out", LaunchConfiguration("record_out"), "--topics", "all"], output="screen",
             condition=IfCondition(LaunchConfiguration("record"))),
    ])
