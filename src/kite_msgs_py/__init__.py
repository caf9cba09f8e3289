"""kitetrack interface contract: topic names, message conversions, QoS, stamp
synchronisation, bag schemas and the shared typed-configuration machinery.

Importing this package does not import rclpy; the ROS-specific modules do so lazily.
"""
