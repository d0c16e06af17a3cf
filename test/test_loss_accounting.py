"""
What the compensator counts as lost, under an irregular stream and a burst, as a process.

A sample counts as lost only when a stamp says one is missing on the grid; the log's
words name the counter of the event.  The oracle is what was sent: the stamps the
test publishes (irregular ones where nothing is lost; a grid one where the queue
overflows, and then every sample is handled or lost), and the commands the node
answered with.
"""

import os
import subprocess
import sys

from helpers.compensator import reference, send, start_compensator
from helpers.parameters import write_params
from helpers.ros_harness import Harness, node_argv
import numpy as np
from preisach_ff.io import cdr
import pytest
from std_msgs.msg import Float64MultiArray

MS = 1_000_000
T0_NS = 1_700_000_000 * 10**9

# A burst of references on a 1 ms grid stamped long ago (every one arrives "late"), as
# fast as Python publishes, to a best-effort depth-1 subscription: the first and the
# last SLOW go out slowly, and five more after, so that every sample lost before the last
# handled one lies between two handled stamps.
BURST = '''
import sys, time
import rclpy
from preisach_ff.io import cdr
from preisach_ff.ros import runtime
from sensor_msgs.msg import JointState
count, slow = int(sys.argv[1]), 50
rclpy.init()
node = rclpy.create_node('burst')
pub = node.create_publisher(JointState, 'reference', runtime.qos('best_effort', 1))
end = time.monotonic() + 60.0
while pub.get_subscription_count() < 1 and time.monotonic() < end:
    rclpy.spin_once(node, timeout_sec=0.05)
time.sleep(0.5)
encode = cdr.JointStateCodec(['actuator']).encode
for k in range(count):
    pub.publish(encode(%d + k * 1_000_000, [0.001 * (k %% 500)]))
    if k < slow or k >= count - slow:
        time.sleep(0.003)
for k in range(count, count + 5):    # then a few more, slowly, to an idle node
    time.sleep(0.3)
    pub.publish(encode(%d + k * 1_000_000, [0.0]))
time.sleep(0.5)
print('published', count + 5, flush=True)
''' % (T0_NS, T0_NS)


@pytest.mark.ros
def test_stamps_at_irregular_times_lose_nothing(harness, ros_process, tmp_path):
    """
    ``ros2 topic pub -r 10000 /reference ... stamp: now``: every sample handled, 0 lost.

    The stamps step 0.3 to 3 periods of the configured 1 ms at random (a clock read
    at irregular times); each is answered.  The old rule counted every step over 1.5
    periods as lost samples; the node counts them as steps off the grid, each.
    """
    rng = np.random.default_rng(11)
    steps = (rng.uniform(0.3, 3.0, 400) * MS).astype(np.int64)
    steps[0] = int(0.37 * MS)                   # off the grid from the first step
    stamps = T0_NS + np.concatenate([[0], np.cumsum(steps)])
    params = write_params(tmp_path / 'p.yaml', compensator={'reference_period': 0.001})
    _, pub, commands, _ = start_compensator(harness, ros_process, params, tmp_path)
    msgs = [reference(['actuator'], [0.3 * np.sin(0.01 * k)], int(s))
            for k, s in enumerate(stamps)]
    send(harness, pub, msgs, commands, len(msgs), timeout=60)   # every one answered
    long_steps = int(np.sum(steps > 1.5 * MS))
    diag = harness.fresh_diagnostics(timeout=20, check=lambda d: d['handled'] == str(len(msgs)))
    assert diag is not None, harness.diagnostics.get('/compensator')
    assert diag['lost'] == '0' and diag['lost.stamp_step'] == '0', diag
    assert diag['gaps'] == '0' and int(diag['off_grid']) == long_steps > 50, diag
    assert f'{long_steps} steps off the grid' in diag['_message'], diag
    log = (tmp_path / 'compensator.log').read_text()
    assert 'off the grid: a step of' in log and 'compensator]: lost ' not in log, log


@pytest.mark.ros
def test_a_burst_that_overflows_the_queue_counts_every_sample_once(ros_env, ros_process,
                                                                   tmp_path):
    """
    A 6000-sample burst on the grid: handled + lost = sent, 0 gaps, the log says lost.

    Its samples arrive late (stamped long ago), so a step over ``reference_timeout``
    after a drop is a loss (the queue dropped them), not a pause: the log must say
    ``lost ...; holding the command and re-synchronizing``, never ``gap``.
    """
    count = 6000
    params = write_params(tmp_path / 'p.yaml', compensator={
        'reference_period': 0.001, 'reference_timeout': 0.005,
        'reference_reliability': 'best_effort', 'reference_depth': 1})
    node = ros_process(node_argv('compensator_node', params), name='compensator')
    harness = Harness(ros_env['ROS_DOMAIN_ID'])
    try:
        harness.watch_diagnostics()
        commands = harness.collect(Float64MultiArray, 'commands')
        assert harness.wait_for_nodes({'/compensator'}, 120), \
            (tmp_path / 'compensator.log').read_text()
        burst = subprocess.run([sys.executable, '-c', BURST, str(count)], env=ros_env,
                               capture_output=True, text=True, timeout=300)
        assert burst.returncode == 0 and f'published {count + 5}' in burst.stdout, \
            burst.stderr
        # the oracle of what was handled: the commands, each stamped with its reference's
        assert harness.spin_until(lambda: commands and cdr.command_stamp_ns(
            commands[-1]) >= T0_NS + count * MS, 60), len(commands)
        harness.spin_for(1.0)
        last = (cdr.command_stamp_ns(commands[-1]) - T0_NS) // MS   # the last handled
        count = last + 1          # every sample up to it: handled or lost, once

        def settled(d):
            return int(d['handled']) == len(commands)
        diag = harness.fresh_diagnostics(timeout=60, check=settled)
        last = harness.diagnostics.get('/compensator', {})
        assert diag is not None, {k: last.get(k) for k in (
            'handled', 'lost', 'gaps', 'off_grid', 'rejected', 'lost_longest_run')}
    finally:
        harness.close()
    handled, lost = int(diag['handled']), int(diag['lost'])
    assert lost > 0, diag                       # the queue overflowed (else nothing shown)
    assert handled + lost == count, (count, diag)   # every sample once: handled or lost
    assert diag['gaps'] == '0' and diag['off_grid'] == '0', diag
    assert diag['rejected'] == '0', diag
    os.kill(node.pid, 2)
    node.wait(timeout=60)
    log = (tmp_path / 'compensator.log').read_text()
    assert 'gap' not in log and 'off the grid' not in log, log
    assert 'reference step of' not in log, log          # the wording of a pause, gone
    resyncs = [line for line in log.splitlines() if 're-synchronizing' in line]
    assert resyncs and all('lost ' in line and '(stamp_step)' in line for line in resyncs), \
        resyncs
