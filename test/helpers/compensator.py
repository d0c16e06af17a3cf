"""
A compensator under test: its process, the references sent to it, the commands counted.

Shared by the node tests (``test_nodes``, ``test_channels``, ``test_live_swap``, ...).
"""

import time

from builtin_interfaces.msg import Time
from helpers.ros_harness import node_argv
from preisach_ff.io import cdr
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

NS = 1_000_000_000
#: Stamps of the references the tests publish: an hour ahead of the clock (taken at
#: collection, so ahead for the whole session), so a pause in them is a gap, never a
#: sample that waited in a queue (see StampGrid).
T0_NS = time.time_ns() + 3600 * NS


def reference(names, positions, stamp_ns):
    """Return a JointState reference sample."""
    msg = JointState(name=list(names), position=[float(p) for p in positions])
    msg.header.stamp = Time(sec=stamp_ns // NS, nanosec=stamp_ns % NS)
    return msg


def stamp_of(msg):
    """Return the header stamp of ``msg`` in nanoseconds."""
    return msg.header.stamp.sec * NS + msg.header.stamp.nanosec


def start_compensator(harness, ros_process, params, tmp_path):
    """Start the compensator; return (process, reference publisher, commands, states)."""
    proc = ros_process(node_argv('compensator_node', params), name='compensator')
    commands = harness.collect(Float64MultiArray, 'commands')
    states = harness.collect(JointState, '/compensator/state')
    harness.watch_diagnostics()
    pub = harness.node.create_publisher(JointState, 'reference', 100)
    ok = harness.wait_for_nodes({'/compensator'}, 60) and harness.wait_matched(
        ['commands', '/compensator/state'], 60) and harness.spin_until(
        lambda: pub.get_subscription_count() > 0, 60)
    assert ok, (tmp_path / 'compensator.log').read_text()
    return proc, pub, commands, states


def send(harness, pub, msgs, commands, expected, timeout=20.0):
    """
    Publish ``msgs`` one at a time; wait for the command answering the last; count them.

    Commands arrive in order and carry the stamp of the reference they answer,
    so once the last message's answer is in, ``commands`` holds every answer
    (``expected`` in all): none is still on its way.
    """
    last = stamp_of(msgs[-1])
    for msg in msgs:
        pub.publish(msg)
        harness.spin_for(0.005)
    assert harness.spin_until(
        lambda: commands and cdr.command_stamp_ns(commands[-1]) == last, timeout), \
        f'{len(commands)} commands, none for stamp {last}'
    assert len(commands) == expected
