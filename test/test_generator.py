"""
The reference generator's publishing thread: every sample once, late wake-ups catch up.

In process, on a real ROS context of the test's own domain: the generator publishes
to a raw subscription of another node on the same ``EventsExecutor``; its ``tap``
hook (what a composed recorder gets) holds the thread now and then, as a stall of
the machine would (no timing is asserted: what a late wake-up must do is publish
every sample due, none skipped or repeated).  The oracle is the grid itself:
stamp ``t0 + round(k * 1e9 / rate)`` and position ``r(k / rate)`` of the chirp
written in the test (numpy), decoded by rclpy, ``k = 0 .. N - 1``, each once and in order.
"""

import time

from helpers import independent
import numpy as np
import pytest


def _run(context, values, stall_at=(), stall_s=0.03, halt_after_s=None):
    """Run one generator of ``values``; return (received bytes, tap times, generator)."""
    from rclpy.experimental import EventsExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import JointState

    from preisach_ff.ros import runtime
    from preisach_ff.ros.reference_generator_node import ReferenceGeneratorNode

    generator = ReferenceGeneratorNode(context=context, parameter_overrides=[
        Parameter(k, value=v) for k, v in values.items()])
    sink = Node('sink', context=context)
    received, tapped = [], []
    sink.create_subscription(JointState, 'reference', received.append,
                             runtime.qos('reliable', 1000), raw=True)

    def tap(data):
        tapped.append(time.monotonic_ns())
        if len(tapped) - 1 in stall_at:
            time.sleep(stall_s)          # the thread is late: the next wake-up catches up
    generator.tap = tap
    executor = EventsExecutor(context=context)
    for node in (generator, sink):
        executor.add_node(node)
    deadline = time.monotonic() + 30.0

    def done():
        if halt_after_s is not None and tapped \
                and time.monotonic_ns() - tapped[0] > halt_after_s * 1e9:
            generator.halt()
            return True
        return generator.finished.done() or time.monotonic() > deadline
    while not done():       # runtime.spin, on this context (rclpy.ok() is the default's)
        executor.spin_once(timeout_sec=0.05)
    if halt_after_s is None:    # the last samples' delivery (acknowledged before finished)
        for _ in range(50):
            executor.spin_once(timeout_sec=0.01)
    else:
        halted_at = generator.published
        time.sleep(0.05)
        assert generator.published == halted_at, 'the thread went on after halt()'
        for _ in range(50):
            executor.spin_once(timeout_sec=0.01)
    for node in (generator, sink):
        executor.remove_node(node)
        node.destroy_node()
    executor.shutdown()
    return received, tapped, generator


def _grid(generator, values, received):
    """Check ``received`` is the run's first ``len(received)`` samples, in order."""
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState
    assert values['signal'] == 'chirp' and values.get('offset', 0.0) == 0.0
    decoded = [deserialize_message(data, JointState) for data in received]
    assert all(list(msg.name) == values['channels'] for msg in decoded)
    stamps = [msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec for msg in decoded]
    t0, rate = stamps[0], values['rate']
    assert stamps == [t0 + round(k * 1e9 / rate) for k in range(len(stamps))]
    t = np.arange(len(stamps)) / rate
    expected = np.repeat(independent.chirp(values, t)[:, None], len(values['channels']), axis=1)
    np.testing.assert_allclose(np.array([list(msg.position) for msg in decoded]), expected,
                               rtol=0, atol=1e-12)


VALUES = dict(channels=['a', 'b'], signal='chirp', rate=1000.0, duration=0.6,
              start_delay=0.0, min_subscribers=1, f0=0.5, f1=20.0, amplitude=0.8)


@pytest.mark.ros
def test_late_wake_ups_publish_every_due_sample_once(context):
    received, tapped, generator = _run(context, VALUES, stall_at=(100, 300))
    assert generator.finished.done() and generator.published == generator.total == 601
    assert len(received) == 601
    _grid(generator, VALUES, received)      # the 30 due during each stall: once each


@pytest.mark.ros
def test_rates_above_the_wake_up_limit_lose_no_sample(context):
    values = dict(VALUES, rate=5000.0, duration=0.3)
    received, tapped, generator = _run(context, values)
    assert generator.published == generator.total == len(received) == 1501
    _grid(generator, values, received)


@pytest.mark.ros
def test_halt_stops_between_two_samples(context):
    values = dict(VALUES, duration=10.0)
    received, tapped, generator = _run(context, values, halt_after_s=0.2)
    assert not generator.finished.done()
    assert 100 < generator.published < generator.total
    assert len(received) == generator.published == len(tapped)
    _grid(generator, values, received)
