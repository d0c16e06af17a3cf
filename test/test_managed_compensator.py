"""
The managed compensator (``managed_compensator``) driven through its lifecycle services.

No ros2cli: the transitions are requested with rclpy clients of ``/compensator/change_state``
and ``get_state`` as ``ros2 lifecycle set/get`` sends them.  A recorder (its own
process) records ``/reference`` and ``/commands``; the test publishes three blocks of
references on one 1 ms stamp grid -- active, inactive, active again -- and counts from
the recording, decoded with ``mcap_ros2`` (not the package's reader), which stamps were
answered: every one of the active blocks exactly once, none of the inactive one.
"""

import json
import os

import pytest
import yaml

from helpers.ros_harness import node_argv, REPO_ROOT

BLOCK = 300
NS = 10**9


def _params(path, **compensator):
    with open(f'{REPO_ROOT}/config/demo.yaml') as f:
        doc = yaml.safe_load(f)
    doc['/**']['ros__parameters']['mesh'] = 100
    doc['compensator']['ros__parameters'].update(reference_depth=1000, **compensator)
    path.write_text(yaml.safe_dump(doc))
    return path


def _transition(harness, label):
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState
    ids = {'configure': Transition.TRANSITION_CONFIGURE,
           'activate': Transition.TRANSITION_ACTIVATE,
           'deactivate': Transition.TRANSITION_DEACTIVATE,
           'cleanup': Transition.TRANSITION_CLEANUP,
           'shutdown': Transition.TRANSITION_UNCONFIGURED_SHUTDOWN}
    request = ChangeState.Request()
    request.transition.id = ids[label]
    response = harness.call(ChangeState, '/compensator/change_state', request, timeout=60)
    assert response is not None, label
    return response.success


def _state(harness):
    from lifecycle_msgs.srv import GetState
    response = harness.call(GetState, '/compensator/get_state', timeout=60)
    return response.current_state.label


def _command_stamps(path):
    """Return the stamps of the recorded commands (their layout label), independently."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    stamps = []
    with open(path, 'rb') as f:
        for _, _, _, msg in make_reader(f, decoder_factories=[DecoderFactory()]) \
                .iter_decoded_messages(topics=['/commands']):
            label = msg.layout.dim[0].label
            assert label.startswith('stamp_ns=')
            stamps.append(int(label[len('stamp_ns='):]))
    return stamps


@pytest.mark.ros
def test_configure_activate_deactivate_activate_answers_exactly_the_active_references(
        harness, ros_process, tmp_path):
    from builtin_interfaces.msg import Time
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray
    from helpers.ros_harness import reliable
    from preisach_ff.app import processes
    state_file = tmp_path / 'compensator.state.json'
    params = _params(tmp_path / 'p.yaml', density=str(tmp_path / 'no_such_density.yaml'),
                     state_file=str(state_file))
    recording = tmp_path / 'run.mcap'
    recorder = ros_process(node_argv('recorder_node', params, '-p', f'output:={recording}',
                                     '-p', 'topics:=[reference, commands]'), name='recorder')
    ros_process(node_argv('managed_compensator', params), name='compensator')
    log = tmp_path / 'compensator.log'
    assert harness.wait_for_nodes({'/compensator', '/recorder'}, 120), log.read_text()
    assert _state(harness) == 'unconfigured'

    # a model file that does not load fails the transition, with the reason in the log
    assert not _transition(harness, 'configure')
    assert _state(harness) == 'unconfigured'
    assert 'configure failed' in log.read_text() and 'no_such_density' in log.read_text()
    fix = SetParameters.Request(parameters=[Parameter(name='density', value=ParameterValue(
        type=ParameterType.PARAMETER_STRING, string_value='gaussian'))])
    result = harness.call(SetParameters, '/compensator/set_parameters', fix)
    assert result is not None and result.results[0].successful, result
    assert _transition(harness, 'configure'), log.read_text()
    assert _state(harness) == 'inactive'

    commands = harness.collect(Float64MultiArray, '/commands')
    harness.watch_diagnostics()
    pub = harness.node.create_publisher(JointState, '/reference', reliable(1000))
    assert harness.spin_until(lambda: pub.get_subscription_count() >= 2, 60)   # both nodes
    assert harness.wait_matched(['/commands'], 60)
    # the recorder subscribes to a topic once it sees it on the graph (the commands'
    # publisher came with configure): wait until its subscription is matched
    assert harness.first_report('/recorder', lambda d: int(d.get(
        'publishers./commands', 0)) >= 1, 60) is not None, harness.diagnostics
    t0 = 1_000 * NS
    stamps = [t0 + k * 1_000_000 for k in range(3 * BLOCK)]
    blocks = [stamps[:BLOCK], stamps[BLOCK:2 * BLOCK], stamps[2 * BLOCK:]]

    def send(block):
        for stamp in block:
            msg = JointState(name=['actuator'], position=[0.3])
            msg.header.stamp = Time(sec=stamp // NS, nanosec=stamp % NS)
            pub.publish(msg)

    assert _transition(harness, 'activate') and _state(harness) == 'active'
    send(blocks[0])
    assert harness.spin_until(lambda: len(commands) == BLOCK, 60), len(commands)

    assert _transition(harness, 'deactivate') and _state(harness) == 'inactive'
    saved = json.loads(state_file.read_text())      # the state file, written on deactivate
    assert saved['last_stamp_ns'] == blocks[0][-1], saved.get('last_stamp_ns')
    send(blocks[1])
    assert harness.first_report('/compensator', lambda d: int(d.get(
        'ignored_inactive', 0)) == BLOCK, 60) is not None, harness.diagnostics
    assert len(commands) == BLOCK         # nothing published while inactive

    assert _transition(harness, 'activate')
    send(blocks[2])
    assert harness.spin_until(lambda: len(commands) == 2 * BLOCK, 60), len(commands)
    assert _transition(harness, 'deactivate') and _transition(harness, 'cleanup')
    assert _state(harness) == 'unconfigured'
    assert processes.stop(recorder) == 0

    answered = _command_stamps(recording)
    assert sorted(answered) == blocks[0] + blocks[2]          # each once, none inactive
    assert not set(answered) & set(blocks[1])
    assert _transition(harness, 'shutdown')
    assert harness.spin_until(lambda: '/compensator' not in harness.node_names(), 60)
    assert os.path.exists(state_file)
