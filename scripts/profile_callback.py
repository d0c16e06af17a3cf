#!/usr/bin/env python3
"""
CPU per message of a loop node's callbacks, in process, against the floor's.

``--node compensator`` (default):

Builds a :class:`~preisach_ff.ros.compensator_node.CompensatorNode` of
``config/demo.yaml``'s loop (one channel, mesh 400, continuous, implicit, K = 6000,
``reference_period`` 1 ms) in this process and hands its callback ``--messages``
common references (bytes, 1 ms apart) directly, no executor; then the floor relay's
work (two publishes of the same bytes, as ``scripts/benchmark_rclpy_floor.py`` with
N = 2) and the callback's parts alone.  CPU is this process's ``user + sys``
(``resource.getrusage``) over the messages, per message in microseconds: robust under
load, but without DDS delivery (the publishers have no subscriber) and without the
executor's wake-ups, which the floor relay pays alike.

``--node bench``: the test bench's three nodes of ``config/demo.yaml`` composed as
:mod:`preisach_ff.ros.test_bench` composes them (the recorder's taps wired by its
``Bench``), its callbacks handed ``--messages`` samples directly: the generator's
tick publishing one sample (its reference tap into the recorder included, and
without it), a tick with nothing due, the plant's command callback (its two taps
included, and without them), the recorder's ``/compensator/state`` callback, the
parts alone (``McapWriter.write``, ``StampGrid.observe``, the stamp reads, one
publish) and the wake-up of a 1 kHz timer doing nothing on the ``EventsExecutor``
against none (and against a thread sleeping to the same absolute deadlines),
spun for ``--seconds`` s each: CPU per wake-up.

Example::

    .venv/bin/python scripts/profile_callback.py --messages 20000
    .venv/bin/python scripts/profile_callback.py --node bench --messages 20000
"""

import argparse
import os
import resource
import sys
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)

from benchmarks.cpu import machine  # noqa: E402
from preisach_ff.app import processes  # noqa: E402


def cpu_s():
    """Return this process's ``user + sys`` CPU time (s)."""
    use = resource.getrusage(resource.RUSAGE_SELF)
    return use.ru_utime + use.ru_stime


def per_message(work, items):
    """Return the CPU per item (us) of ``work`` over ``items``."""
    start = cpu_s()
    for item in items:
        work(item)
    return (cpu_s() - start) / len(items) * 1e6


def main(argv=None):
    """Run the profile; print a markdown table; return 0."""
    p = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    p.add_argument('--node', choices=('compensator', 'bench'), default='compensator',
                   help='whose callbacks (default compensator)')
    p.add_argument('--messages', type=int, default=20000, help='messages per measurement')
    p.add_argument('--seconds', type=float, default=5.0,
                   help='seconds of each timer wake-up measurement (--node bench)')
    args = p.parse_args(argv)
    os.environ.update(processes.ros_environment(processes.pick_domain_id(),
                                                os.path.join(REPO, 'build', 'ros_home')))
    rows, note = (bench_rows if args.node == 'bench' else compensator_rows)(args)
    print(f'{machine()}, load average {os.getloadavg()[0]:.1f}; '
          f'{args.messages} messages each, {note}\n')
    print('| work per message | CPU (us) |\n|---|---:|')
    for name, value in rows:
        print(f'| {name} | {value:.2f} |')
    return 0


def compensator_rows(args):
    """Return the compensator's ``[(work, us per message)]`` and a note."""
    import rclpy
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import JointState

    from preisach_ff.io import cdr
    from preisach_ff.ros import runtime
    from preisach_ff.ros.compensator_node import CompensatorNode
    rclpy.init(domain_id=int(os.environ['ROS_DOMAIN_ID']))
    node = CompensatorNode(parameter_overrides=[
        Parameter('channels', value=['actuator']), Parameter('mesh', value=400),
        Parameter('gain', value=6000.0), Parameter('reference_period', value=0.001)])
    codec, n = cdr.JointStateCodec(['actuator']), args.messages
    t0 = time.time_ns()
    refs = [codec.encode(t0 + k * 1_000_000, [0.5 * ((k % 400) / 200 - 1)])
            for k in range(3 * n + 2)]
    node.handle_reference(refs[0])
    node.handle_reference(refs[1])
    floor = [node.create_publisher(JointState, f'floor{k}', runtime.qos('reliable', 1000))
             for k in range(2)]
    step = node.step
    rows = [
        ('the callback (`handle_reference`)',
         per_message(node.handle_reference, refs[2:n + 2])),
        ('floor relay: two publishes of the bytes', per_message(
            lambda data: [pub.publish(data) for pub in floor], refs[2:n + 2])),
        ('compiled step (`CompensatorStep.__call__`)', per_message(
            lambda data: step(data, time.time_ns()), refs[n + 2:2 * n + 2])),
        ('`command()` + `state()` to bytes', per_message(
            lambda data: (step.command(), step.state()), refs[:n])),
        ('`Health.record`', per_message(lambda data: node.health.record(1e-5, 2e-5),
                                        refs[:n])),
    ]
    handled = node.health.handled
    node.destroy_node()
    rclpy.try_shutdown()
    return rows, f'{handled} handled'


def wake_ups(seconds):
    """
    Return the CPU (us) per wake-up of a 1 kHz timer doing nothing, and of a thread.

    Each spun on its own ``EventsExecutor`` as :func:`preisach_ff.ros.runtime.spin` spins,
    against the same spin without it, ``seconds`` each: ``(timer, thread)``.
    """
    import threading

    import rclpy
    from rclpy.clock import Clock, ClockType
    from rclpy.experimental import EventsExecutor

    from preisach_ff.ros import runtime

    def spun(with_timer=False, with_thread=False):
        node = rclpy.create_node('wake_up')
        executor = EventsExecutor()
        executor.add_node(node)
        ticks, stop = [0], threading.Event()

        def tick():
            ticks[0] += 1
        if with_timer:
            node.create_timer(0.001, tick, clock=Clock(clock_type=ClockType.STEADY_TIME))
        thread = None
        if with_thread:
            def sleeper():
                start = time.monotonic_ns()
                while not stop.is_set():
                    ticks[0] += 1
                    pause = start + ticks[0] * 1_000_000 - time.monotonic_ns()
                    if pause > 0:
                        time.sleep(pause * 1e-9)
            thread = threading.Thread(target=sleeper, daemon=True)
        deadline = time.monotonic() + seconds
        begin = cpu_s()
        if thread is not None:
            thread.start()
        runtime.spin(executor, stop, done=lambda: time.monotonic() > deadline)
        stop.set()
        if thread is not None:
            thread.join()
        used = cpu_s() - begin
        executor.remove_node(node)
        node.destroy_node()
        executor.shutdown()
        return used, max(ticks[0], 1)

    idle, _ = spun()
    timer, timer_ticks = spun(with_timer=True)
    thread, thread_ticks = spun(with_thread=True)
    return ((timer - idle) / timer_ticks * 1e6, (thread - idle) / thread_ticks * 1e6,
            idle / seconds)


def bench_rows(args):
    """Return the test bench's ``[(work, us per message)]`` and a note."""
    import tempfile

    import rclpy
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    from preisach_ff.experiment import contract
    from preisach_ff.experiment.pairing import StampGrid
    from preisach_ff.io import cdr
    from preisach_ff.io.recording import McapWriter
    from preisach_ff.ros import runtime
    from preisach_ff.ros.plant_simulator_node import PlantSimulatorNode
    from preisach_ff.ros.recorder_node import RecorderNode
    from preisach_ff.ros.reference_generator_node import ReferenceGeneratorNode
    from preisach_ff.ros.test_bench import Bench

    out, n = tempfile.mkdtemp(prefix='profile_bench_'), args.messages
    rclpy.init(domain_id=int(os.environ['ROS_DOMAIN_ID']), args=[
        'profile', '--ros-args', '--params-file', os.path.join(REPO, 'config', 'demo.yaml'),
        '-p', f'recorder:output:={os.path.join(out, "bench.mcap")}',
        '-p', 'reference_generator:duration:=100000.0'])
    recorder = RecorderNode()
    generator, plant = ReferenceGeneratorNode(), PlantSimulatorNode()
    Bench(generator, plant, recorder)
    peer = rclpy.create_node('compensator')     # the compensator's publishers, no traffic
    qos = runtime.qos('reliable', 1000)
    peer.create_publisher(Float64MultiArray, contract.TOPICS['commands'].name, qos)
    peer.create_publisher(JointState, contract.TOPICS['state'].name, qos)
    state_topic = contract.TOPICS['state'].recorded
    deadline = time.monotonic() + 10.0
    while state_topic in recorder._pending and time.monotonic() < deadline:
        recorder._poll_graph()
        time.sleep(0.05)
    on_state = next(s.callback for s in recorder.subscriptions if s.topic_name == state_topic)

    t0 = time.time_ns()
    generator._t0_ns = t0

    def catch_up(tap):
        """Publish ``n`` samples due at once: the generator's cost per sample."""
        generator.tap = tap
        now_ns = time.monotonic_ns()
        generator._start_ns = now_ns - (generator.published + n - 1) * 1_000_000
        start = cpu_s()
        generator._publish_due(now_ns)
        return (cpu_s() - start) / n * 1e6

    reference_tap = generator.tap
    per_sample_tapped = catch_up(reference_tap)
    per_sample = catch_up(None)
    generator.tap = reference_tap
    generator._start_ns = time.monotonic_ns() + 10 ** 15          # nothing due
    idle_tick = per_message(lambda _: generator._publish_due(time.monotonic_ns()), range(n))

    commands = [cdr.encode_commands(t0 + k * 1_000_000, [0.5 * ((k % 400) / 200 - 1)])
                for k in range(4 * n)]
    taps = plant.commands_tap, plant.output_tap
    plant.commands_tap = plant.output_tap = None
    plant_alone = per_message(plant.handle_commands, commands[:n])
    plant.commands_tap, plant.output_tap = taps
    plant_tapped = per_message(plant.handle_commands, commands[n:2 * n])
    commands_tap = per_message(taps[0], commands[2 * n:3 * n])
    outputs = [plant._codec.encode(t0 + k * 1_000_000, [0.3]) for k in range(2 * n, 3 * n)]
    output_tap = per_message(taps[1], outputs)
    state_codec = cdr.JointStateCodec(contract.state_names(plant.channels))
    states = [state_codec.encode(t0 + k * 1_000_000, [0.1, 0.2, 0.3]) for k in range(n)]
    record_state = per_message(on_state, states)

    references = [generator._codec.encode(t0 + k * 1_000_000, [0.3]) for k in range(n)]
    writer = McapWriter(os.path.join(out, 'alone.mcap'))
    writer.add_channel('/reference', 'sensor_msgs/msg/JointState')
    mcap_write = per_message(lambda data: writer.write('/reference', data, t0, t0), references)
    writer.close()
    grid = StampGrid(1_000_000, 1e8)
    grid_observe = per_message(lambda k: grid.observe(t0 + k * 1_000_000, 1000), range(n))
    header_stamp = per_message(cdr.header_stamp_ns, outputs)
    command_stamp = per_message(cdr.command_stamp_ns, commands[:n])
    publish = per_message(generator._pub.publish, references)
    encode = per_message(lambda k: generator._codec.encode(t0 + k, [0.3]), range(n))
    signal = per_message(lambda k: generator.signal(k / 1000.0), range(n))
    value = per_message(generator.value, range(n))
    clock = per_message(lambda k: generator._steady.now().nanoseconds, range(n))
    monotonic = per_message(lambda k: time.monotonic_ns(), range(n))
    timer, thread, idle = wake_ups(args.seconds)
    handled, counts = plant.health.handled, recorder.counts
    for node in (peer, plant, generator, recorder):
        node.destroy_node()
    rclpy.try_shutdown()
    rows = [
        ('generator: per sample published, with its reference tap', per_sample_tapped),
        ('generator: per sample published, without the tap', per_sample),
        ('generator: a wake-up with nothing due', idle_tick),
        ('plant: the command callback, with its two taps', plant_tapped),
        ('plant: the command callback, without taps', plant_alone),
        ('recorder: the `/commands` tap', commands_tap),
        ('recorder: the `/output` tap', output_tap),
        ('recorder: the `/compensator/state` callback', record_state),
        ('`McapWriter.write` (zstd, 1 MiB chunks)', mcap_write),
        ('`StampGrid.observe`', grid_observe),
        ('`header_stamp_ns`', header_stamp),
        ('`command_stamp_ns`', command_stamp),
        ('one publish of the bytes (no subscriber)', publish),
        ('`JointStateCodec.encode`', encode),
        ('`signal(t)` (the chirp), one call per sample', signal),
        ('`ReferenceGeneratorNode.value(k)` (blocks of the signal)', value),
        ('`Clock.now().nanoseconds` (steady)', clock),
        ('`time.monotonic_ns()`', monotonic),
        ('wake-up of a 1 kHz timer doing nothing (EventsExecutor)', timer),
        ('wake-up of a thread sleeping to absolute deadlines', thread),
    ]
    return rows, (f'{handled} commands handled, recorded {counts}; the idle spin alone '
                  f'{idle:.3f} of a core')


if __name__ == '__main__':
    raise SystemExit(main())
