"""The fleet's shared ROS 2 vocabulary: topic names, QoS profiles, message encodings.

Every message is a standard common_interfaces type (custom IDL needs a rosidl CMake build
that the PyPI wheels cannot do), so stock ROS 2 tools can read every topic.  Encodings and
their validation live in :mod:`uav_msgs_py.codec`; nothing else in the project builds or
parses these messages by hand.
"""
