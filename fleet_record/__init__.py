"""Recording a mission as a rosbag2 bag: the bag writer on ``rosbags`` (``bag``, no rclpy) and
the ``fleet_recorder`` node that feeds it every fleet topic raw (``node``)."""
