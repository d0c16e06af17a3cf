"""
ROS 2 executable ``test_bench``: the compensator's test equipment in one process.

The reference generator, the plant simulator and the recorder -- everything around the
compensator under test -- as their three nodes on one ``EventsExecutor`` (ordinary ROS 2
composition): one interpreter, one DDS participant, and the recorder takes what the
bench publishes and the commands the plant takes as they pass
(:meth:`~preisach_ff.ros.recorder_node.RecorderNode.tap`).  Each node reads its own
section of the parameters files and keeps its topics, services and ``/diagnostics``.
Options (before ``--ros-args``): ``--no-plant``, ``--no-recorder``, ``--identifier``.
Exit status 0 once the run is complete and recorded (or on SIGINT/SIGTERM), 2 on a bad
parameter, 1 when the output cannot be written, 3 when the loop never connected.

What the graph does not show, start and end: ``docs/nodes.md``.
"""

import argparse
import sys
import time

from rclpy.utilities import remove_ros_args

from . import runtime
from ..experiment import contract, schema
from .online_identifier_node import OnlineIdentifierNode
from .plant_simulator_node import PlantSimulatorNode
from .recorder_node import drain, FINAL_REPORT_WAIT_S, RecorderNode
from .reference_generator_node import ReferenceGeneratorNode

__all__ = ['Bench', 'main', 'QUIET_S', 'REPORT_WAIT_S']

#: Seconds without a new output, after the run, that end the bench.
QUIET_S = 1.0
#: Longest wait (s), once the outputs are in, for the loop nodes' final ``/diagnostics``.
REPORT_WAIT_S = FINAL_REPORT_WAIT_S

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

    def __init__(self, generator, plant=None, recorder=None, identifier=None):
        self.generator, self.plant, self.recorder = generator, plant, recorder
        generator.ready = self.ready
        self._outputs, self._since = -1, None
        self._complete_at = None
        if plant is not None:
            commands = generator.resolve_topic_name(contract.TOPICS['commands'].name)
            generator.wait_for += [] if commands in generator.wait_for else [commands]
            if recorder is not None:
                generator.inside.add(generator.resolve_topic_name(
                    contract.TOPICS['output'].name))
        if recorder is not None:   # what passes through the bench is recorded as it passes
            generator.tap = recorder.tap(generator.topic_name)
            if plant is not None:
                plant.commands_tap = recorder.tap(contract.TOPICS['commands'].name)
                output = contract.TOPICS['output'].name
                plant.output_tap = recorder.tap(output)
                if plant.output_tap is not None:   # what /diagnostics says, the graph cannot
                    plant.health.in_process[recorder.resolve_topic_name(output)] = 1
            recorder.describe_taps()           # and ros2 param get /recorder
        if identifier is not None and plant is not None:    # handed over too, as they pass
            plant.commands_tap = _both(plant.commands_tap, identifier.take_commands)
            plant.output_tap = _both(plant.output_tap, identifier.take_output)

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

        With the recorder, also the final report of every loop node it records
        (or :data:`REPORT_WAIT_S` without, logged).
        """
        if not self.generator.finished.done():
            return False
        if self.generator.exit_status or self.plant is None and self.recorder is None:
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
        waited = now - self._complete_at
        if not self.recorder.missing_final_reports():
            return True
        return waited > REPORT_WAIT_S and self.recorder.final_reports_expired(waited)

    def finish(self, executor):
        """After the run: the plant's last ``/diagnostics``, then record what is queued."""
        if self.plant is not None:
            self.plant.health.final()
        if self.recorder is not None:
            drain(executor, self.recorder)


def _parser():
    parser = argparse.ArgumentParser(
        prog='ros2 run preisach_ff test_bench',
        usage='%(prog)s [--no-plant] [--no-recorder] [--identifier] '
        '[--ros-args --params-file FILE ...]',
        description=__doc__.strip().split('\n\n')[0])
    parser.add_argument('--no-plant', action='store_true',
                        help='no plant simulator (a real actuator answers the commands)')
    parser.add_argument('--no-recorder', action='store_true', help='no recorder')
    parser.add_argument('--identifier', action='store_true',
                        help='the online identifier too (refits the compensator\'s model)')
    return parser


class _TappedIdentifier(OnlineIdentifierNode):
    """The online identifier fed by the plant's taps (no subscriptions of its own)."""

    def __init__(self, **kwargs):
        super().__init__(subscribe=False, **kwargs)


def _both(first, second):
    """Return a tap calling ``first`` (if any), then ``second``."""
    if first is None:
        return second

    def tap(data):
        first(data)
        second(data)
    return tap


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
        + ([] if options.no_plant else [PlantSimulatorNode]) \
        + ([] if not options.identifier else [OnlineIdentifierNode] if options.no_plant
           else [_TappedIdentifier])

    def compose(nodes):
        by_class = {type(node): node for node in nodes}
        identifier = next((n for n in nodes if isinstance(n, OnlineIdentifierNode)), None)
        bench = Bench(by_class[ReferenceGeneratorNode], by_class.get(PlantSimulatorNode),
                      by_class.get(RecorderNode), identifier)
        # destroyed in this order: the recorder last, once nothing publishes into it
        order = nodes[1:] + nodes[:1] if RecorderNode in by_class else nodes
        return order, bench.done, bench.finish
    return runtime.run_nodes(classes, argv, NAME, compose)


if __name__ == '__main__':
    raise SystemExit(main())
