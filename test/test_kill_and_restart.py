"""
What a killed recorder leaves, and what a restarted compensator remembers.

``McapWriter.flush`` writes the open chunk: an unclosed file reads back up to
the flush with the project's reader (:mod:`preisach_ff.io.recording`), and the
recorder node flushes every second, so a SIGKILL loses only the last second.
The compensator's state file keeps the last answered stamp (``last_stamp_ns``):
after a restart, references at or before it are refused.  Real processes on
real DDS; every wait polls a condition.
"""

import os
import shutil
import signal
import subprocess
import sys
import time

from builtin_interfaces.msg import Time
from helpers.ros_harness import node_argv, REPO_ROOT
from preisach_ff.experiment import build, params_file
from preisach_ff.io import cdr, recording, state_file
from preisach_ff.io.recording import McapWriter
from preisach_ff.ros.state import RANGE_KEYS
import pytest
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
import yaml

NS = 1_000_000_000
MS = 1_000_000
#: Reference stamps an hour ahead of the clock (a pause before them is a gap).
T0_NS = time.time_ns() + 3600 * NS


def reference(position, stamp_ns, names=('actuator',)):
    msg = JointState(name=list(names), position=[float(position)] * len(names))
    msg.header.stamp = Time(sec=stamp_ns // NS, nanosec=stamp_ns % NS)
    return msg


def readable(path, topic='/reference'):
    """Return the messages of ``topic`` the project's reader finds in ``path`` (also unclosed)."""
    try:
        _, messages = recording.read_messages(path, [topic])
    except recording.RecordingError:      # no complete chunk yet
        return []
    return messages[topic]


def test_a_flushed_unclosed_file_reads_back_up_to_the_flush(tmp_path):
    path, copy = tmp_path / 'open.mcap', tmp_path / 'killed.mcap'
    recorder = McapWriter(path)                    # 1 MB chunks: these all fit in one
    recorder.add_channel('/reference', 'sensor_msgs/msg/JointState')
    sent = [serialize_message(reference(0.01 * k, T0_NS + k * MS)) for k in range(80)]
    for k, data in enumerate(sent[:50]):
        recorder.write('/reference', data, T0_NS + k * MS)
    shutil.copyfile(path, copy)                      # a SIGKILL before the flush
    assert readable(copy) == []
    recorder.flush()
    for k, data in enumerate(sent[50:], 50):
        recorder.write('/reference', data, T0_NS + k * MS)
    shutil.copyfile(path, copy)                      # a SIGKILL after it
    recorder.close()
    back = readable(copy)
    assert [round(m.position[0] * 100) for _, m in back] == list(range(50))
    assert [log for log, _ in back] == [T0_NS + k * MS for k in range(50)]
    assert recording.open_bag(copy).truncated     # said, not hidden
    assert len(readable(path)) == 80                 # the closed file holds every one


@pytest.mark.ros
def test_a_killed_recorder_leaves_every_message_of_before_its_last_flush(
        harness, ros_process, tmp_path):
    output = tmp_path / 'run.mcap'
    recorder = ros_process([sys.executable, '-m', 'preisach_ff.ros.recorder_node',
                            '--ros-args', '-p', f'output:={output}',
                            '-p', "topics:=['reference']"], name='recorder')
    pub = harness.node.create_publisher(JointState, 'reference', 1000)
    assert harness.spin_until(lambda: pub.get_subscription_count() > 0, 60), \
        (tmp_path / 'recorder.log').read_text()
    count = 50                                       # a few kB: far from a full chunk
    for k in range(count):
        pub.publish(reference(0.01 * k, T0_NS + k * MS))
    # The recorder's periodic flush puts them on disk; without it they stay in memory.
    assert harness.spin_until(lambda: len(readable(output)) == count, 60)
    os.killpg(recorder.pid, signal.SIGKILL)
    recorder.wait(timeout=30)
    back = readable(output)
    assert [cdr.stamp_ns(m.header.stamp) for _, m in back] == \
        [T0_NS + k * MS for k in range(count)]


def restart_files(tmp_path, last):
    """Write a parameters file and the state file a compensator leaves at ``last``."""
    with open(os.path.join(REPO_ROOT, 'config', 'demo.yaml')) as f:
        doc = yaml.safe_load(f)
    doc['/**']['ros__parameters']['mesh'] = 100
    state = tmp_path / 'compensator_state.json'
    doc['compensator']['ros__parameters'].update(state_file=str(state), state_period=0.0)
    params = tmp_path / 'p.yaml'
    params.write_text(yaml.safe_dump(doc))
    values = params_file.load_config(params)['compensator']
    state_file.write(state, 'compensator', {
        'model': {k: v for k, v in sorted(values.items()) if k in RANGE_KEYS},
        'bank': build.build_bank(values).snapshot(), 'written_ns': time.time_ns(),
        'last_stamp_ns': last})
    return params


@pytest.mark.ros
def test_a_restarted_compensator_refuses_the_stamps_it_answered_before(
        harness, ros_process, tmp_path):
    last = T0_NS + 500 * MS
    params = restart_files(tmp_path, last)
    commands = harness.collect(Float64MultiArray, 'commands')
    harness.watch_diagnostics()
    ros_process(node_argv('compensator_node', params), name='compensator')
    pub = harness.node.create_publisher(JointState, 'reference', 100)
    assert harness.spin_until(lambda: pub.get_subscription_count() > 0, 60) and \
        harness.wait_matched(['commands'], 60), (tmp_path / 'compensator.log').read_text()
    for stamp in (last - MS, last, last + MS):      # answered before the restart, then new
        pub.publish(reference(0.1, stamp))
    assert harness.spin_until(lambda: len(commands) >= 1, 30)
    assert [cdr.command_stamp_ns(m) for m in commands] == [last + MS]
    diag = harness.fresh_diagnostics(check=lambda d: int(d['handled']) == 1)
    assert diag is not None, harness.diagnostics
    assert (diag['rejected'], diag['rejected.stamp_backwards']) == ('2', '2'), diag
    log = (tmp_path / 'compensator.log').read_text()
    assert 'references not after it are refused' in log, log


@pytest.mark.ros
def test_a_state_file_with_a_bad_last_stamp_is_refused(ros_process, tmp_path):
    proc = ros_process(node_argv('compensator_node', restart_files(tmp_path, 'soon')),
                       name='compensator')
    assert proc.wait(timeout=60) == 2
    errors = [line for line in (tmp_path / 'compensator.log').read_text().splitlines()
              if 'last_stamp_ns' in line]
    assert len(errors) == 1 and "'soon' is not integer nanoseconds" in errors[0], errors


def test_the_recorder_imports_nothing_numerical():
    code = 'import sys, preisach_ff.ros.recorder_node; assert "numba" not in sys.modules'
    proc = subprocess.run([sys.executable, '-c', code], cwd=REPO_ROOT, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr


def _stamps(path, topic):
    """Return the header stamps of ``topic`` in a recording, decoded with ``mcap_ros2``."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    with open(path, 'rb') as f:
        return sorted(msg.header.stamp.sec * NS + msg.header.stamp.nanosec
                      for _, _, _, msg in make_reader(f, decoder_factories=[DecoderFactory()])
                      .iter_decoded_messages(topics=[topic]))


@pytest.mark.ros
def test_a_killed_and_respawned_compensator_misses_exactly_the_samples_of_its_downtime(
        harness, ros_process, tmp_path):
    """
    ``kill -9`` of the compensator mid-run, started again as ``respawn:=true`` does.

    The run completes; the references without an answer are exactly those after the last
    one answered before the kill and before the first one answered after the restart
    (from the recording, decoded independently), and ``analyze``'s pairing counts the same.
    """
    with open(os.path.join(REPO_ROOT, 'config', 'demo.yaml')) as f:
        doc = yaml.safe_load(f)
    doc['/**']['ros__parameters']['mesh'] = 100
    doc['compensator']['ros__parameters'].update(
        state_file=str(tmp_path / 'compensator.json'), state_period=0.2)
    doc['reference_generator']['ros__parameters'].update(rate=100.0, duration=20.0)
    doc['recorder'] = {'ros__parameters': {'output': str(tmp_path / 'run.mcap')}}
    params = tmp_path / 'p.yaml'
    params.write_text(yaml.safe_dump(doc))
    states = harness.collect(JointState, '/compensator/state')
    argv = node_argv('compensator_node', params)
    compensator = ros_process(argv, name='compensator')
    bench = ros_process(node_argv('test_bench', params), name='bench')
    assert harness.spin_until(lambda: len(states) >= 300, 120), \
        (tmp_path / 'bench.log').read_text()[-2000:]
    compensator.send_signal(signal.SIGKILL)
    assert compensator.wait(timeout=30) == -signal.SIGKILL
    ros_process(argv, name='compensator2')              # what launch's respawn does
    assert bench.wait(timeout=180) == 0, (tmp_path / 'bench.log').read_text()[-2000:]
    path = str(tmp_path / 'run.mcap')
    refs, answered = _stamps(path, '/reference'), set(_stamps(path, '/compensator/state'))
    assert len(refs) == 2001
    unanswered = [k for k, s in enumerate(refs) if s not in answered]
    assert unanswered, 'the kill lost no sample?'
    # one block: from the first reference after the last answer before the kill to the
    # last one before the first answer after the restart
    assert unanswered == list(range(unanswered[0], unanswered[-1] + 1)), unanswered
    assert 0 < unanswered[0] and unanswered[-1] < len(refs) - 1
    p = recording.read_run(path).losses
    assert (p.references, p.missing_commands) == (len(refs), len(unanswered))
    # a command the killed compensator sent the recorder but not the plant (a SIGKILL
    # between its sends to the two; seen once in CI) lacks only its output, just before
    # the block; one the new compensator sent before the plant matched, just after it
    outputs = set(_stamps(path, '/output'))
    lacking = [k for k, s in enumerate(refs) if s in answered and s not in outputs]
    assert set(lacking) <= {unanswered[0] - 1, unanswered[-1] + 1}, lacking
    assert p.missing_outputs == len(lacking)
    assert p.longest_miss_run == len(unanswered) + len(lacking)
