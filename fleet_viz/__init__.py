"""RViz view of a running fleet: marker records as plain data (``markers``, no rclpy) and the
``fleet_viz`` node that publishes them as ``visualization_msgs/MarkerArray`` (``node``)."""
