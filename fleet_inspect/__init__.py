"""The ros2cli inspection verbs for a running fleet (``cli``: topic, node and param commands on
rclpy) and their output formats (``fmt``, no rclpy)."""
