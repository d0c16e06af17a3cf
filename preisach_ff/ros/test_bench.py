"""
ROS 2 executable ``test_bench``: the compensator's test equipment in one process.

The reference generator, the plant simulator and the recorder -- everything
around the compensator under test -- run as their three nodes on one
``EventsExecutor`` in one process (ordinary ROS 2 composition).  That costs a
fraction of three processes: one interpreter, one DDS participant, and the
recorder takes what the bench itself publishes (the reference, the outputs) and
the commands the plant takes as they pass, without a second delivery by the
middleware (:meth:`~preisach_ff.ros.recorder_node.RecorderNode.tap`).  Each
node reads its own section of the parameters files (``reference_generator``,
``plant_simulator``, ``recorder``, and ``/**``) exactly as its separate
executable does, and keeps its topics, services and ``/diagnostics``; the
executables stay for those who want them apart.

Options (before ``--ros-args``): ``--no-plant`` (a real actuator answers the
commands), ``--no-recorder``.

Start: besides its own conditions, the generator waits until the plant's
``commands`` subscription and every topic the recorder finds on the graph are
matched to their publishers (so the compensator is past its start-up, its
kernels compiled, before the first sample).  End: once the run is complete and
its ``N`` outputs are recorded -- or none came for :data:`QUIET_S` -- and, with
the recorder, a ``/diagnostics`` report of every node outside the bench (the
compensator) has come in after that (at most :data:`REPORT_WAIT_S`, so that the
recording holds the counts of the whole run), the plant publishes its final
``/diagnostics``, the recorder drains its queues and finalizes the file, and the
process exits with status 0.
SIGINT or SIGTERM stop it earlier, also with 0; a bad parameter exits with 2, an
output the recorder cannot write with 1.
"""

import argparse
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.utilities import remove_ros_args

from . import runtime
from ..experiment import contract, schema
from .plant_simulator_node import PlantSimulatorNode
from .recorder_node import drain, RecorderNode
from .reference_generator_node import ReferenceGeneratorNode

__all__ = ['Bench', 'main', 'QUIET_S', 'REPORT_WAIT_S']

#: Seconds without a new output, after the run, that end the bench.
QUIET_S = 1.0
#: Longest wait (s), once the outputs are in, for the other nodes' next ``/diagnostics``
#: (they report at 1 Hz).
REPORT_WAIT_S = 2.0

NAME = 'test_bench'


class Bench:
    """
    The bench's start condition and end of run over its nodes.

    Parameters
    ----------
    generator : ReferenceGeneratorNode
        Publishes the run; its ``ready`` hook is set to :meth:`ready`.
    plant : PlantSimulatorNode or None
        Answers the commands.
    recorder : RecorderNode or None
        Records the run.

    """

    def __init__(self, generator, plant=None, recorder=None):
        self.generator, self.plant, self.recorder = generator, plant, recorder
        generator.ready = self.ready
        self._outputs, self._since = -1, None
        self._complete_at = self._foreign_at = None
        self._own = {node.get_fully_qualified_name()
                     for node in (generator, plant, recorder) if node is not None}
        if recorder is not None:   # what passes through the bench is recorded as it passes
            generator.tap = recorder.tap(generator.topic_name)
            if plant is not None:
                plant.commands_tap = recorder.tap(contract.TOPICS['commands'].name)
                plant.output_tap = recorder.tap(contract.TOPICS['output'].name)
            # on the generator: the recorder's own subscriptions are its start condition
            generator.create_subscription(DiagnosticArray, contract.DIAGNOSTICS,
                                          self._on_diagnostics, runtime.qos('reliable', 10))

    def _on_diagnostics(self, msg):
        """Note when a report of a node outside the bench came in."""
        if any(status.hardware_id not in self._own for status in msg.status):
            self._foreign_at = time.monotonic()

    def ready(self):
        """Whether the plant's commands and every recorder topic are matched."""
        plant, recorder = self.plant, self.recorder
        if plant is not None and plant.commands_matched() < 1:
            return False
        return recorder is None or recorder.settled()

    def outputs(self):
        """Return the outputs of the run so far (recorded, else published by the plant)."""
        if self.recorder is not None:
            return self.recorder.counts.get(contract.TOPICS['output'].recorded, 0)
        return self.plant.health.handled if self.plant is not None else 0

    def done(self):
        """
        Whether the run is complete: every output in, or none for :data:`QUIET_S`.

        With the recorder, also a report of the other nodes after that (or
        :data:`REPORT_WAIT_S` without one).
        """
        if not self.generator.finished.done():
            return False
        if self.plant is None and self.recorder is None:
            return True
        now = time.monotonic()
        if self._complete_at is None:
            outputs = self.outputs()
            if outputs != self._outputs:
                self._outputs, self._since = outputs, now
            if outputs < self.generator.total and now - self._since <= QUIET_S:
                return False
            self._complete_at = now
        if self.recorder is None:
            return True
        reported = self._foreign_at is not None and self._foreign_at > self._complete_at
        return reported or now - self._complete_at > REPORT_WAIT_S

    def finish(self, executor):
        """After the run: the plant's final ``/diagnostics``, then record what is queued."""
        if self.plant is not None:
            self.plant.health.publish()
        if self.recorder is not None:
            drain(executor, self.recorder)


def _parser():
    parser = argparse.ArgumentParser(
        prog='ros2 run preisach_ff test_bench',
        usage='%(prog)s [--no-plant] [--no-recorder] [--ros-args --params-file FILE ...]',
        description=__doc__.strip().split('\n\n')[0])
    parser.add_argument('--no-plant', action='store_true',
                        help='no plant simulator (a real actuator answers the commands)')
    parser.add_argument('--no-recorder', action='store_true', help='no recorder')
    return parser


def main(args=None):
    """Run the test bench (see the module docstring); return the exit status."""
    argv = sys.argv if args is None else list(args)
    parser = _parser()
    if runtime.help_requested(argv):
        parser.print_help()
        print('\n' + __doc__.strip())
        for node_name in ('reference_generator', 'plant_simulator'):
            print(f'\n{node_name} parameters (see ros2 run preisach_ff {node_name} --help):')
            print('  ' + ', '.join(p.name for p in schema.SCHEMAS[node_name]))
        return 0
    options = parser.parse_args(remove_ros_args(argv)[1:])
    # the recorder first: it must not subscribe to what it is then handed over (taps)
    classes = ([] if options.no_recorder else [RecorderNode]) + [ReferenceGeneratorNode] \
        + ([] if options.no_plant else [PlantSimulatorNode])

    def compose(nodes):
        by_class = {type(node): node for node in nodes}
        bench = Bench(by_class[ReferenceGeneratorNode], by_class.get(PlantSimulatorNode),
                      by_class.get(RecorderNode))
        # destroyed in this order: the recorder last, once nothing publishes into it
        order = nodes[1:] + nodes[:1] if RecorderNode in by_class else nodes
        return order, bench.done, bench.finish
    return runtime.run_nodes(classes, argv, NAME, compose)


if __name__ == '__main__':
    raise SystemExit(main())
