"""
Every node kind keeps spinning when its input is flooded and samples are lost.

The condition of the AB-BA deadlock in the pinned ``rmw_fastrtps_cpp`` between a
lost sample and an ``EventsExecutor`` taking a QoS event (ros2/rmw_fastrtps#890,
regression test ros2/rmw_implementation#278): a depth-1 best-effort subscription
flooded far above 10 kHz (``test/helpers/flood.py``).  Each node must lose
samples (else the test proves nothing), count every one of them exactly from the
stamps, report no stall of its executor, still answer afterwards, and stop with
status 0 on SIGINT.
"""

import os
import subprocess
import sys

from helpers.ros_harness import Harness, node_argv
from preisach_ff.app import processes
import pytest
import yaml

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
FLOOD = os.path.join(REPO, 'test', 'helpers', 'flood.py')
COUNT = 20000
PERIOD_S = 1e-4    # the flood's stamp step
TIMEOUT_S = 60.0   # any step of the flood is a loss, none a pause of the stream

# node kind: (module, its section of the parameters, flooded topic, message kind,
#             the diagnostics key counting what it took, the key counting what it lost)
KINDS = {
    'compensator': ('compensator_node', {'reference_reliability': 'best_effort',
                                         'reference_depth': 1,
                                         'reference_period': PERIOD_S,
                                         'reference_timeout': TIMEOUT_S},
                    'reference', 'reference', 'handled', 'lost'),
    'plant_simulator': ('plant_simulator_node', {'command_reliability': 'best_effort',
                                                 'command_depth': 1,
                                                 'command_period': PERIOD_S,
                                                 'command_timeout': TIMEOUT_S},
                        'commands', 'commands', 'handled', 'lost'),
    'recorder': ('recorder_node', {'queue_depth': 1, 'topics': ['reference'],
                                   'stamp_timeout': TIMEOUT_S},
                 'reference', 'reference', 'recorded./reference', 'lost./reference'),
}


@pytest.mark.ros
@pytest.mark.parametrize('kind', sorted(KINDS))
def test_a_flooded_node_counts_its_losses_and_keeps_spinning(kind, ros_env, ros_process,
                                                             tmp_path):
    module, values, topic, message, taken_key, lost_key = KINDS[kind]
    with open(os.path.join(REPO, 'config', 'demo.yaml')) as f:
        doc = yaml.safe_load(f)
    doc['/**']['ros__parameters']['mesh'] = 50
    if kind == 'recorder':
        values = dict(values, output=str(tmp_path / 'flood.mcap'))
    doc[kind] = {'ros__parameters': values}
    params = tmp_path / 'params.yaml'
    params.write_text(yaml.safe_dump(doc))
    node = ros_process(node_argv(module, params), name=kind)
    harness = Harness(ros_env['ROS_DOMAIN_ID'])
    try:
        harness.watch_diagnostics()
        assert harness.wait_for_nodes({f'/{kind}'}, 60), (tmp_path / f'{kind}.log').read_text()
        flood = subprocess.run([sys.executable, FLOOD, topic, message, str(COUNT)],
                               env=ros_env, capture_output=True, text=True, timeout=300)
        assert flood.returncode == 0 and f'published {COUNT}' in flood.stdout, flood.stderr

        def settled(d):
            return int(d.get(taken_key, 0)) + int(d.get(lost_key, 0)) >= COUNT - 1
        diag = harness.fresh_diagnostics(f'/{kind}', timeout=60, check=settled)
        assert diag is not None, harness.diagnostics.get(f'/{kind}')
        taken, lost = int(diag[taken_key]), int(diag[lost_key])
        assert lost > 0, diag                      # the loss-under-load condition happened
        # every sample accounted for (the last one, if lost, leaves no later stamp)
        assert taken + lost in (COUNT, COUNT - 1), diag
        assert diag['stalls'] == '0', diag
        # ... and it still spins: a later report, then a clean stop
        assert harness.fresh_diagnostics(f'/{kind}', timeout=10) is not None
    finally:
        harness.close()
    assert processes.stop(node, timeout=30) == 0
    log = (tmp_path / f'{kind}.log').read_text()
    assert 'Traceback' not in log and 'stalled' not in log, log
    if kind == 'recorder':
        from mcap.reader import make_reader
        with open(tmp_path / 'flood.mcap', 'rb') as f:
            summary = make_reader(f, validate_crcs=True).get_summary()
        assert sum(summary.statistics.channel_message_counts.values()) == taken


@pytest.mark.ros
@pytest.mark.parametrize('kind', ['compensator', 'plant_simulator'])
def test_bytes_that_are_no_message_are_counted_and_the_node_goes_on(kind, ros_env,
                                                                    ros_process, tmp_path):
    from preisach_ff.io import cdr
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray
    module, _, topic, _, _, _ = KINDS[kind]
    with open(os.path.join(REPO, 'config', 'demo.yaml')) as f:
        doc = yaml.safe_load(f)
    doc['/**']['ros__parameters']['mesh'] = 50
    params = tmp_path / 'params.yaml'
    params.write_text(yaml.safe_dump(doc))
    ros_process(node_argv(module, params), name=kind)
    harness = Harness(ros_env['ROS_DOMAIN_ID'])
    try:
        harness.watch_diagnostics()
        answer = 'commands' if kind == 'compensator' else 'output'
        answers = harness.collect(Float64MultiArray if answer == 'commands' else JointState,
                                  answer)
        msg_type = JointState if topic == 'reference' else Float64MultiArray
        pub = harness.node.create_publisher(msg_type, topic, 10)
        assert harness.spin_until(lambda: pub.get_subscription_count() > 0, 60)
        assert harness.wait_matched([answer], 60)
        pub.publish(b'\x00\x01\x00\x00\x05\x00\x00\x00')   # a field that ends early
        good = (cdr.JointStateCodec(['actuator']).encode if kind == 'compensator'
                else cdr.encode_commands)
        pub.publish(good(123_000_000, [0.25]))
        assert harness.spin_until(lambda: len(answers) == 1, 30)
        diag = harness.fresh_diagnostics(f'/{kind}', timeout=10,
                                         check=lambda d: d['handled'] == '1')
        assert diag['rejected.malformed'] == '1' and diag['rejected'] == '1', diag
    finally:
        harness.close()
