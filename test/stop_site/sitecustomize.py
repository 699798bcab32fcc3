"""For test_faults only: the node process of ``uav_agent_<V>`` stops itself (SIGSTOP) right after
the first of its two publications of tick K (its command and its cooperation update), where
``$FLEET_TEST_STOP_AT`` is ``V:K`` and this directory is on the process's PYTHONPATH.  Every
other process ignores it."""
import os
import signal

_AT = os.environ.get("FLEET_TEST_STOP_AT", "")
with open("/proc/self/cmdline", "rb") as _f:
    _CMDLINE = _f.read().split(b"\0")
if _AT and f"__node:=uav_agent_{_AT.split(':')[0]}".encode() in _CMDLINE:
    import rclpy.publisher

    from uav_msgs_py import topics

    _vehicle, _tick = (int(x) for x in _AT.split(":"))
    _watched = {topics.cmd_accel(_vehicle), topics.COOP}
    _publish = rclpy.publisher.Publisher.publish
    _count = [0]

    def _publish_then_stop(self, msg):
        _publish(self, msg)
        if self.topic_name in _watched:
            _count[0] += 1
            if _count[0] == 2 * _tick + 1:        # ticks 0 .. K-1 made two each
                os.kill(os.getpid(), signal.SIGSTOP)
    rclpy.publisher.Publisher.publish = _publish_then_stop
