"""Pure, ROS-free core shared by every node: parameters, vehicle model, exploration grid.

Nothing in this package imports rclpy, so it is tested directly and reused by the
simulator, the agents, the allocator and the orchestrator alike.
"""
