"""
The ROS user's path (issue 23): one parameters file, one meaning; live sets as typed.

Real node processes on DDS in a private domain; ``ros2 param set`` is stood in for
by what it sends (``rclpy.parameter.get_parameter_value`` of the typed text, the
ros2cli ``param set`` verb's own call, to ``<node>/set_parameters``).
"""

import os
import shutil

from helpers.parameters import write_params
from helpers.ros_harness import Harness, node_argv, REPO_ROOT
from preisach_ff.app import launch_support
from preisach_ff.experiment import params_file, schema
import pytest
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.parameter import get_parameter_value

DEMO = os.path.join(REPO_ROOT, 'config', 'demo.yaml')
PLANT = os.path.join(REPO_ROOT, 'config', 'identify_plant.npy')


def demo_params(path, **sections):
    """Write config/demo.yaml (mesh 100) with ``{node: values}`` changes; return the path."""
    return str(write_params(path, **sections))


@pytest.fixture
def harness(ros_env):
    h = Harness(ros_env['ROS_DOMAIN_ID'])
    yield h
    h.close()


def get(harness, node, *names):
    """Return the values of a node's parameters (GetParameters service)."""
    got = harness.call(GetParameters, f'{node}/get_parameters',
                       GetParameters.Request(names=list(names)))
    assert got is not None, node
    return [getattr(v, field) for v in got.values for field in (
        {1: 'bool_value', 2: 'integer_value', 3: 'double_value', 4: 'string_value',
         8: 'double_array_value'}[v.type],)]


def ros2_param_set(harness, node, name, text):
    """Do what ``ros2 param set <node> <name> <text>`` does; return the SetParametersResult."""
    request = SetParameters.Request(parameters=[
        ParameterMsg(name=name, value=get_parameter_value(string_value=text))])
    response = harness.call(SetParameters, f'{node}/set_parameters', request)
    assert response is not None
    result, = response.results
    return result


@pytest.mark.ros
def test_a_relative_density_resolves_against_the_params_file(harness, ros_process, tmp_path):
    """
    ``ros2 run <node> --ros-args --params-file sub/p.yaml`` reads sub/w.npy, as simulate.

    Every file key (``params_file.FILE_KEYS``): the drift's ``density_after`` too.
    """
    (tmp_path / 'sub').mkdir()
    shutil.copy(PLANT, tmp_path / 'sub' / 'w.npy')
    params = demo_params(str(tmp_path / 'sub' / 'p.yaml'), **{'/**': {'density': 'w.npy'}},
                         plant_simulator={'density_after': 'w.npy', 'change_at': 100.0})
    assert not os.path.exists('w.npy')        # the tests' working directory: not there
    expected = str(tmp_path / 'sub' / 'w.npy')
    assert params_file.load_config(params)['compensator']['density'] == expected
    for module in ('compensator_node', 'plant_simulator_node'):
        ros_process(node_argv(module, params), name=module)
    assert harness.wait_for_nodes({'/compensator', '/plant_simulator'}, 60), \
        [(tmp_path / f'{m}.log').read_text()
         for m in ('compensator_node', 'plant_simulator_node')]
    assert get(harness, '/compensator', 'density') == [expected]
    assert get(harness, '/plant_simulator', 'density') == [expected]
    assert get(harness, '/plant_simulator', 'density_after') == [expected]


@pytest.mark.ros
def test_an_unknown_channel_is_refused_the_same_three_ways(ros_process, tmp_path):
    """``compensator.q.gain``: simulate, the launch check and ``ros2 run`` say the same."""
    params = demo_params(str(tmp_path / 'p.yaml'), compensator={'q': {'gain': 1.0}})
    with pytest.raises(schema.ConfigError) as offline:
        params_file.load_config(params)
    reason = str(offline.value)
    assert reason.startswith("compensator.q.gain: no channel 'q'"), reason
    with pytest.raises(launch_support.LaunchError) as launch:
        launch_support.check_closed_loop(params, 'false')
    assert str(launch.value) == f'config:={params}: bad parameter {reason}'
    proc = ros_process(node_argv('compensator_node', params), name='compensator')
    assert proc.wait(timeout=60) == 2
    log = (tmp_path / 'compensator.log').read_text()
    assert f'bad parameter {reason}' in log, log
    assert 'Traceback' not in log


@pytest.mark.ros
def test_live_sets_as_ros2_param_set_types_them(harness, ros_process, tmp_path):
    """An integer for a double is the double, range-checked; an unknown channel is refused."""
    params = demo_params(str(tmp_path / 'p.yaml'))
    ros_process(node_argv('compensator_node', params), name='compensator')
    assert harness.wait_for_nodes({'/compensator'}, 60), \
        (tmp_path / 'compensator.log').read_text()
    result = ros2_param_set(harness, '/compensator', 'gain', '20000')
    assert result.successful, result.reason
    assert get(harness, '/compensator', 'gain') == [20000.0]
    result = ros2_param_set(harness, '/compensator', 'command_limits', '[-2, 2]')
    assert result.successful, result.reason
    assert list(get(harness, '/compensator', 'command_limits')[0]) == [-2.0, 2.0]
    result = ros2_param_set(harness, '/compensator', 'gain', '0')     # below the range
    assert not result.successful and 'gain' in result.reason, result.reason
    assert get(harness, '/compensator', 'gain') == [20000.0]
    result = ros2_param_set(harness, '/compensator', 'reference_depth', '50')  # read-only
    assert not result.successful and 'read-only' in result.reason, result.reason
    result = ros2_param_set(harness, '/compensator', 'q.gain', '1.0')  # no channel q
    assert not result.successful, result.reason
    result = ros2_param_set(harness, '/compensator', 'actuator.gain', 'fast')
    assert not result.successful, result.reason


@pytest.mark.ros
def test_the_bench_with_a_bad_parameter_leaves_no_recording(ros_process, tmp_path):
    out = tmp_path / 'runs'
    out.mkdir()
    params = demo_params(str(tmp_path / 'p.yaml'), reference_generator={'rate': -1.0},
                         recorder={'output': str(out)})
    proc = ros_process(node_argv('test_bench', params), name='bench')
    assert proc.wait(timeout=60) == 2
    log = (tmp_path / 'bench.log').read_text()
    assert 'bad parameter reference_generator.rate' in log, log
    assert 'recording to' in log, log               # the recorder had opened its file
    assert os.listdir(out) == [], os.listdir(out)


@pytest.mark.ros
def test_rejected_samples_count_as_rejected_only(harness, ros_process, tmp_path):
    """
    A rejected reference is neither late, nor a gap, nor a hole in the stamp grid.

    On a 1 ms grid: two NaN references on the grid, a NaN stamped 0 and one stamped an
    hour ahead are rejected (4); one sample never sent is lost (1); no pause (0 gaps);
    the lateness is that of the accepted ones (not 56 years for the stamp 0).
    """
    import math
    import time
    from builtin_interfaces.msg import Time
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray
    params = demo_params(str(tmp_path / 'p.yaml'))
    ros_process(node_argv('compensator_node', params), name='compensator')
    commands = harness.collect(Float64MultiArray, 'commands')
    harness.watch_diagnostics()
    pub = harness.node.create_publisher(JointState, 'reference', 100)
    assert harness.wait_for_nodes({'/compensator'}, 60) and harness.spin_until(
        lambda: pub.get_subscription_count() > 0, 60), (tmp_path / 'compensator.log').read_text()

    def ref(value, stamp_ns):
        msg = JointState(name=['actuator'], position=[value])
        msg.header.stamp = Time(sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9)
        return msg
    t0 = time.time_ns() - 10**9          # a second old: late by a second, not by years
    msgs = []
    for k in range(40):
        if k == 35:
            continue                     # never sent: lost
        msgs.append(ref(math.nan if k in (10, 11) else 0.01 * k, t0 + k * 10**6))
        if k == 20:
            msgs.append(ref(math.nan, 0))
        if k == 25:
            msgs.append(ref(math.nan, t0 + 3600 * 10**9))
    for msg in msgs:
        pub.publish(msg)
        harness.spin_for(0.005)
    assert harness.spin_until(lambda: len(commands) == 37, 30), len(commands)
    diag = harness.fresh_diagnostics(check=lambda d: d['handled'] == '37')
    assert diag is not None, harness.diagnostics
    assert (diag['rejected'], diag['rejected.non_finite'], diag['lost'], diag['gaps']) == \
        ('4', '4', '1', '0'), diag
    assert float(diag['late_ms_max']) < 1e9, diag      # the stamp-0 NaN: 1.8e12 ms
