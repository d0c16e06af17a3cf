"""Parameters files the package writes are read back by ROS 2 exactly as by ``load_config``."""

import os
import sys

from preisach_ff.experiment import params_file, schema
import pytest

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), 'helpers'))

CHANNELS = ['x', 'y', 'n', 'on', 'No', 'z']


def _ros_channels(path, domain_id):
    """Return ``channels`` and ``y.gain`` of node ``compensator`` as rcl parses the file."""
    import ros_harness  # noqa: F401  (localhost-only discovery, log directory)
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    context = rclpy.Context()
    rclpy.init(args=['--ros-args', '--params-file', str(path)], context=context,
               domain_id=domain_id, signal_handler_options=SignalHandlerOptions.NO)
    try:
        node = rclpy.create_node('compensator', context=context,
                                 automatically_declare_parameters_from_overrides=True)
        values = list(node.get_parameter('channels').value), node.get_parameter('y.gain').value
        node.destroy_node()
        return values
    finally:
        rclpy.try_shutdown(context=context)


@pytest.mark.ros
def test_dumped_channel_names_survive_the_ros_parser(tmp_path, ros_env):
    path = tmp_path / 'params.yaml'
    with open(path, 'w') as f:
        params_file.dump_file({'compensator': {'ros__parameters': {
            'channels': CHANNELS, 'y': {'gain': 8000.0}}}}, f)
    assert _ros_channels(path, int(ros_env['ROS_DOMAIN_ID'])) == (CHANNELS, 8000.0)
    values = params_file.load_config(path)['compensator']
    assert values['channels'] == CHANNELS and values['y.gain'] == 8000.0


def test_unquoted_ros_booleans_are_refused_as_ros_refuses_them(tmp_path):
    path = tmp_path / 'params.yaml'
    path.write_text('compensator:\n  ros__parameters:\n    channels: [x, y, z]\n')
    with pytest.raises(schema.ConfigError) as err:
        params_file.load_config(path)
    assert err.value.key == 'channels' and 'True' in str(err.value)
