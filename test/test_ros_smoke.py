"""Smoke test: two ROS 2 processes exchange std_msgs/String in a private domain."""

import sys

import pytest

TALKER = """
import rclpy
from rclpy.executors import ExternalShutdownException
from std_msgs.msg import String

rclpy.init()
node = rclpy.create_node('talker')
node.declare_parameter('prefix', 'unset')
pub = node.create_publisher(String, 'chatter', 10)
prefix = node.get_parameter('prefix').value
node.create_timer(0.05, lambda: pub.publish(String(data=prefix + ' hello')))
try:
    rclpy.spin(node)
except (KeyboardInterrupt, ExternalShutdownException):
    pass
finally:
    node.destroy_node()
    rclpy.try_shutdown()
"""

LISTENER = """
import sys
import time

import rclpy
from std_msgs.msg import String

rclpy.init()
node = rclpy.create_node('listener')
got = []
node.create_subscription(String, 'chatter', lambda m: got.append(m.data), 10)
deadline = time.monotonic() + 20.0
while len(got) < 3 and time.monotonic() < deadline:
    rclpy.spin_once(node, timeout_sec=0.1)
print(got[:1])
node.destroy_node()
rclpy.shutdown()
sys.exit(0 if len(got) >= 3 else 1)
"""


@pytest.mark.ros
def test_pub_sub_with_params_file(ros_env, ros_process, tmp_path):
    assert ros_env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    assert 1 <= int(ros_env['ROS_DOMAIN_ID']) <= 101
    params = tmp_path / 'params.yaml'
    params.write_text('talker:\n  ros__parameters:\n    prefix: yaml\n')
    ros_process([sys.executable, '-c', TALKER, '--ros-args', '--params-file', str(params)],
                name='talker')
    listener = ros_process([sys.executable, '-c', LISTENER], name='listener')
    assert listener.wait(timeout=60) == 0, (tmp_path / 'listener.log').read_text()
    assert "['yaml hello']" in (tmp_path / 'listener.log').read_text()
