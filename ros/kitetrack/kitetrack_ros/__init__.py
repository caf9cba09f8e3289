"""kitetrack's ROS 2 package (ament_python): its programs, launch files and parameter files
in a colcon workspace. The code they run is the pip-installed kitetrack."""
