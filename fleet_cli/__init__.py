"""The command-line toolkit every fleet command shares, with no ROS import.

``args``: the one-line argument parser, number checks, the program's name and its one-line
errors; ``ros_env``: the checks of the ROS environment a command inherits
(``ROS_DOMAIN_ID``); ``children``: what a supervised child process needs (die with its
parent, be stopped in order).
"""
