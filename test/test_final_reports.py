"""
Final reports: a recording holds each loop node's final count, also from one reporting late.

The test bench (generator and recorder, no plant) runs 201 references at 200 Hz into
a stand-in loop node of the test: it counts the references it takes, reports once
(``stream: running``, 1 handled) when the first comes and then nothing until its
stream has ended, when it reports its final count (``stream: ended``, every
reference, the last one's stamp) ``late_s`` seconds late.  Within the recorder's
bounded wait (``recorder_node.FINAL_REPORT_WAIT_S``) the recording ends with that
final report; beyond it the recorder closes without it and says so in its log.
The oracle is the stand-in's own count of what it received.
"""

import time

import pytest
import yaml

from helpers.ros_harness import node_argv, REPO_ROOT

N = 201


def _params(path, recording):
    with open(f'{REPO_ROOT}/config/demo.yaml') as f:
        doc = yaml.safe_load(f)
    doc['reference_generator']['ros__parameters'].update(
        rate=200.0, duration=1.0, start_delay=0.5, wait_for=[''])
    doc['recorder'] = {'ros__parameters': {'output': str(recording)}}
    path.write_text(yaml.safe_dump(doc))
    return path


def _report(harness, pub, handled, stream, last_stamp_ns):
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    values = {'handled': handled, 'rejected': 0, 'lost': 0, 'stream': stream,
              'last_stamp_ns': last_stamp_ns, 'publishers./reference': 1}
    msg = DiagnosticArray(status=[DiagnosticStatus(
        name='late_node: messages', hardware_id='/late_node',
        values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])])
    pub.publish(msg)


@pytest.mark.ros
@pytest.mark.parametrize('late_s, in_time', [(1.5, True), (8.0, False)])
def test_the_recording_ends_with_a_late_node_s_final_report(
        harness, ros_process, tmp_path, late_s, in_time):
    from diagnostic_msgs.msg import DiagnosticArray
    from preisach_ff.io import recording
    from preisach_ff.io.cdr import stamp_ns
    from preisach_ff.ros.recorder_node import FINAL_REPORT_WAIT_S
    from sensor_msgs.msg import JointState
    assert (late_s < FINAL_REPORT_WAIT_S) == in_time
    path = tmp_path / 'run.mcap'
    pub = harness.node.create_publisher(DiagnosticArray, '/diagnostics', 10)
    refs = harness.collect(JointState, '/reference')
    argv = node_argv('test_bench', _params(tmp_path / 'p.yaml', path))
    bench = ros_process(argv[:3] + ['--no-plant'] + argv[3:], name='bench')
    # the recorder records /diagnostics (it subscribes once a publisher offers it)
    assert harness.spin_until(lambda: pub.get_subscription_count() >= 1, 60), \
        (tmp_path / 'bench.log').read_text()
    assert harness.spin_until(lambda: refs, 60), (tmp_path / 'bench.log').read_text()
    _report(harness, pub, 1, 'running', stamp_ns(refs[0].header.stamp))
    while bench.poll() is None and len(refs) < N:      # the stream, then its end
        harness.spin_for(0.05)
    ended = time.monotonic()
    final = False
    while bench.poll() is None:
        harness.spin_for(0.05)
        if not final and time.monotonic() - ended >= late_s:
            final = True
            _report(harness, pub, len(refs), 'ended', stamp_ns(refs[-1].header.stamp))
    assert bench.returncode == 0
    log = (tmp_path / 'bench.log').read_text()
    last = recording.last_diagnostics(str(path))['/late_node']
    assert len(refs) == N
    if in_time:         # the recorder waited: its last report is the final one
        assert (last['stream'], int(last['handled'])) == ('ended', N), last
        assert 'closing without the final' not in log, log
    else:               # the wait is bounded, and its end is logged
        assert (last['stream'], int(last['handled'])) == ('running', 1), last
        assert 'closing without the final /diagnostics of /late_node' in log, log
