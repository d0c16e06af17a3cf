"""
ROS 2 node ``compensator``: the inversion-free feedforward compensator bank.

Executable ``compensator`` (``ros2 run preisach_ff compensator``).  Message-driven: every
reference sample (``reference``, ``sensor_msgs/JointState``) advances the bank, one
:class:`~preisach_ff.core.compensator.Compensator` per channel, from the previous
sample's stamp to this one and publishes the command (``commands``,
``std_msgs/Float64MultiArray``) at once, the model's state on ``~/state``, the running
model on ``~/model``, its counts on ``/diagnostics``; ``~/reset`` resets it.  Its model
and loop parameters can be set while it runs (a live model swap); with ``state_file``
its memory survives restarts.  A bad value at start-up logs one error line and exits
with status 2.

Topics, services, timing, the reasons a reference is rejected, the live parameters:
``docs/nodes.md``; losses and gaps: ``docs/closed_loop.md``; restarts:
``docs/restarts.md``; the model swap: ``docs/keeping_current.md``; the parameters
(listed by ``--help``): ``docs/configuration.md``.
"""

import math
import time

import numpy as np
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import Trigger

from . import params, runtime
from ..core.compensator import InvalidSetting
from ..experiment import build, contract, schema
from ..core import kernels
from ..experiment.pairing import StampGrid
from ..io import cdr, loop_step
from .health import Histogram, listing, non_finite
from .live_parameters import LiveParameters
from .loop import LoopNode
from .runtime import wall_seconds
from .state import model_digests, state_model, StateKeeper

__all__ = ['CompensatorNode', 'REASONS', 'LIVE_PARAMETERS', 'warm_up', 'main']

#: Reasons a reference is dropped for, as counted in the diagnostics.
REASONS = ('non_finite', 'short_array', 'duplicate_channel', 'unknown_channel',
           'missing_channel', 'stamp_backwards', 'invalid', 'non_finite_command', 'malformed')

#: Parameters that may change while the node runs (the model keys swap the model).
LIVE_PARAMETERS = ('gain', 'method', 'max_step', 'command_limits', 'reference_timeout',
                   'swap_time', 'channels') + schema.LIVE_MODEL_KEYS

_QOS_OUT_DEPTH = 1000


class CompensatorNode(LoopNode, Node):
    """The compensator bank behind ROS topics (see the module docstring)."""

    NODE_NAME = 'compensator'
    PERIOD_KEY, TIMEOUT_KEY, REASONS = 'reference_period', 'reference_timeout', REASONS

    def __init__(self, **kwargs):
        super().__init__(self.NODE_NAME, **params.NODE_OPTIONS, **kwargs)
        self._start(None, self.create_publisher)
        self.live = LiveParameters(self, 'compensator', self._values, LIVE_PARAMETERS,
                                   self._check_change, self._apply_change)

    def _start(self, values, create_publisher):
        """
        Build the bank of ``values`` (None: the node's parameters), restore its memory, connect.

        ``create_publisher`` makes the ``commands`` and ``~/state`` publishers (a managed
        node's lifecycle ones).  Raises :class:`~preisach_ff.experiment.schema.ConfigError`
        (or ``OSError``) with the reason.
        """
        self._start_loop(values, saturation=True)
        self.bank = build.build_bank(self._values)
        self._index = {name: k for k, name in enumerate(self.channels)}
        self._state_codec = cdr.JointStateCodec(contract.state_names(self.channels))
        self._timeout_ns = self._values['reference_timeout'] * 1e9
        self.model_swaps = 0
        #: The compiled way of the common reference; holds the first and last stamps.
        self.step = loop_step.CompensatorStep(
            self.bank, self._codec, self._state_codec, self.health.grid, self.health.late,
            self.health.saturation, self._values['state_decimation'])
        self._update_extra()
        self._warm_up()
        self.state = StateKeeper(self, self._values, self.bank,
                                 extra=lambda: {'last_stamp_ns': self.step.last_ns},
                                 model=state_model(self._values, self.bank))
        restored = self.state.load()
        if restored is not None:
            self.bank.resync()  # the first reference after a restart sets the time base
            self.step.last_ns = self._restored_stamp(restored)
        self._commands = create_publisher(
            Float64MultiArray, contract.TOPICS['commands'].name,
            runtime.qos('reliable', _QOS_OUT_DEPTH))
        self._state = create_publisher(
            JointState, contract.TOPICS['state'].name, runtime.qos('reliable', _QOS_OUT_DEPTH))
        self.health.watch_output(self._commands, 'commands have no subscriber')
        self._reference = self.create_subscription(
            JointState, contract.TOPICS['reference'].name, self.handle_reference,
            runtime.qos(self._values['reference_reliability'],
                        self._values['reference_depth']), raw=True)
        self.health.endpoints += [self._state, self._reference]
        self.create_service(Trigger, '~/reset', self._on_reset)
        self._model_pub = self.create_publisher(
            String, contract.MODEL_TOPIC.name, QoSProfile(
                history=HistoryPolicy.KEEP_LAST, depth=100,
                reliability=ReliabilityPolicy.RELIABLE,
                durability=DurabilityPolicy.TRANSIENT_LOCAL))
        self._announce()
        self._weights = {}
        self.get_logger().info(
            f'compensating {listing(self.channels)}: method {self._values["method"]}, '
            f'K = {self._values["gain"]:g}, mesh {self._values["mesh"]}, '
            f'{self._values["mode"]} {self._values["density"]} model'
            + ''.join(f', {k} = {v}' for k, v in self._values.items() if '.' in k))

    def _warm_up(self):
        """Compile or load both ways of a reference before the first (a rehearsal)."""
        warm_up(self.bank, self.channels)

    def _restored_stamp(self, doc):
        """Return the ``last_stamp_ns`` of a state file (None: no reference yet)."""
        last = doc.get('last_stamp_ns')
        if last is not None and (isinstance(last, bool) or not isinstance(last, int)):
            raise schema.ConfigError('compensator', 'state_file', f'refused '
                                     f'{self.state.path}: last_stamp_ns {last!r} is not '
                                     'integer nanoseconds')
        if last is not None:
            self.get_logger().info(
                f'the last reference before the restart was stamped {last * 1e-9:.9f} s: '
                'references not after it are refused (stamp_backwards)')
        return last

    # ------------------------------------------------------------------ references
    def _parse(self, msg):
        """Return ``{channel: r}`` of a reference, or the reason it is rejected."""
        names, positions = msg.name, msg.position
        if len(positions) < len(names):
            return 'short_array', f'{len(positions)} positions for {len(names)} names'
        if len(set(names)) != len(names):
            seen = set()
            twice = [n for n in names if n in seen or seen.add(n)]
            return 'duplicate_channel', \
                f'{listing(twice)} named more than once ({len(names)} names)'
        unknown = [n for n in names if n not in self._index]
        if unknown:
            return 'unknown_channel', f'{listing(unknown)} (channels are ' \
                f'{listing(self.channels)})'
        if len(names) < len(self.channels):
            present = set(names)
            return 'missing_channel', listing([n for n in self.channels if n not in present])
        refs = dict(zip(names, positions))
        if not all(math.isfinite(r) for r in refs.values()):
            return 'non_finite', non_finite(refs, refs.values())
        return None, refs

    def _references(self, data, health):
        """
        Return ``(stamp_ns, r)`` of a serialized reference (``r`` in channel order), or None.

        The common message (exactly the channels, in order) is read in place
        (:class:`~preisach_ff.io.cdr.JointStateCodec`); any other is deserialized
        and checked by :meth:`_parse`, and a rejected one is counted.
        """
        fast = self._codec.decode(data)
        if fast is not None:
            stamp, r = fast
            if not np.isfinite(r).all():
                health.reject('non_finite', non_finite(self.channels, r), stamp)
                return None
            return stamp, r
        try:
            msg = deserialize_message(data, JointState)
        except RuntimeError as err:   # rclpy's RMWError: bytes that are no JointState
            health.reject('malformed', str(err))
            return None
        stamp = cdr.stamp_ns(msg.header.stamp)
        reason, refs = self._parse(msg)
        if reason is not None:
            health.reject(reason, refs, stamp)
            return None
        return stamp, [refs[name] for name in self.channels]

    def handle_reference(self, data):
        """Answer one serialized reference: the subscription's callback, for direct calls too."""
        start = wall_seconds()
        received_ns = time.time_ns()
        health = self.health
        # after a rejected sample the next accepted one goes the general way: it
        # counts the rejected ones between (Health.stamped)
        status = kernels.MSG_GENERAL if health.rejected_stamps else \
            self.step(data, received_ns)
        if status > 0:   # the common reference, answered in one compiled call
            compute = wall_seconds() - start
            self._commands.publish(self.step.command())
            if status == kernels.MSG_COMMAND_AND_STATE:
                self._state.publish(self.step.state())
            health.record(compute, wall_seconds() - start)
        elif status == kernels.MSG_NON_FINITE_COMMAND:
            health.reject('non_finite_command', non_finite(self.channels, self.bank.commands),
                          self._codec.decode(data)[0])
        else:
            self._handle_general(data, start, received_ns)

    def _handle_general(self, data, start, received_ns):
        """Take any reference the general way: decode, check, count, answer."""
        health, step = self.health, self.step
        parsed = self._references(data, health)
        if parsed is None:
            return
        now_ns, r = parsed
        last_ns = step.last_ns
        if last_ns is not None and now_ns <= last_ns:
            health.reject('stamp_backwards',
                          f'stamp {now_ns * 1e-9:.9f} s not after {last_ns * 1e-9:.9f} s')
            return
        if step.first_ns is None:
            step.first_ns = now_ns
        held = ''
        if last_ns is not None and now_ns - last_ns > self._timeout_ns:
            self.bank.resync()     # logged with the step's event (Health.stamped)
            held = 'holding the command and re-synchronizing'
        t = (now_ns - step.first_ns) * 1e-9
        compute = wall_seconds()
        try:
            commands = self.bank.update_array(t, r)
        except ValueError as err:
            health.reject('invalid', str(err), now_ns)
            return
        compute = wall_seconds() - compute
        if not all(math.isfinite(u) for u in commands):
            health.reject('non_finite_command', non_finite(self.channels, commands), now_ns)
            return
        health.stamped(now_ns, received_ns, held)
        step.last_ns = now_ns
        self._commands.publish(cdr.encode_commands(now_ns, commands))
        bank = self.bank
        health.saturation += bank.saturated
        if step.state_due(now_ns):
            values = contract.state_values(bank.commands, bank.model_outputs, bank.errors)
            self._state.publish(self._state_codec.encode(now_ns, values))
        health.record(compute, wall_seconds() - start)

    # ------------------------------------------------------------------ services
    def _on_reset(self, request, response):
        self.bank.reset()
        self.step.last_ns = None
        self.health.resets += 1
        response.success = True
        response.message = (f'reset {len(self.channels)} channel(s) to initial_command '
                            f'{self._values["initial_command"]:g}')
        self.get_logger().info(response.message)
        return response

    # ------------------------------------------------------------------ parameters
    def _settings(self, values, name, model=None):
        """Return channel ``name``'s loop settings in ``values``, checked (ConfigError)."""
        own = schema.channel_values(values, name)
        settings = {'gain': own['gain'], 'method': own['method'], 'max_step': own['max_step'],
                    'limits': own['command_limits']}
        try:
            self.bank.channels[name].check(model=model, **settings)
        except InvalidSetting as err:
            raise self._error(values, name, err) from None
        return settings

    def _error(self, values, name, err):
        key = err.setting if err.setting in values else 'command_limits'
        key = f'{name}.{key}' if f'{name}.{key}' in values else key
        return schema.ConfigError('compensator', key, f'{err} (channel {name})')

    def _check_change(self, running, proposed, changed):
        """Check a live change (:class:`LiveParameters`); raise ValueError with the reason."""
        if proposed['channels'] != running['channels']:
            raise schema.ConfigError('compensator', 'channels', 'the channels cannot change '
                                     f'while the node runs (they are {running["channels"]})')
        models = build.swapped_models(running, proposed, 'compensator', self._weights)
        for name, comp in self.bank.channels.items():
            settings = self._settings(proposed, name, models.get(name))
            if name in models:
                try:
                    comp.check_swap(models[name], proposed['swap_time'], **settings)
                except InvalidSetting as err:
                    raise self._error(proposed, name, err) from None

    def _apply_change(self, running, proposed, changed):
        """Apply a request's live change: the model swap and the loop settings, at once."""
        models = build.swapped_models(running, proposed, 'compensator', self._weights)
        settings = {name: self._settings(proposed, name, models.get(name))
                    for name in self.channels}
        old = {name: c.model.digest for name, c in self.bank.channels.items()}
        try:
            self.bank.swap(models, settings, transfer_time=proposed['swap_time'])
        except ValueError as err:     # the command moved out of a new range meanwhile
            raise schema.ConfigError('compensator', 'input_range', str(err)) from None
        for name, comp in self.bank.channels.items():
            if name not in models:
                comp.configure(**settings[name])
        self._values = proposed
        # A swap rejoins the bank's arrays: the compiled way reads them anew and advances
        # the transfer offset as the general way does, so a swapped run is the same
        # either way.
        self.step.rebind(self.bank)
        self._timeout_ns = self.health.grid.timeout_ns = self.step.timeout_ns = \
            proposed['reference_timeout'] * 1e9
        self._update_extra()
        self._weights.clear()
        self.get_logger().info('parameters changed: ' + ', '.join(
            f'{k} = {proposed[k]}' for k in changed))
        if models:
            self._swapped(models, old)

    def _swapped(self, models, old):
        """Count, log, announce and save a model swap."""
        self.model_swaps += 1
        self.state.model = state_model(self._values, self.bank)
        self.state.write()
        self._update_extra()
        self._announce()
        for name, model in models.items():
            comp = self.bank.channels[name]
            self.get_logger().info(
                f'model swap {self.model_swaps} on {name}: {old[name][:12]} -> '
                f'{model.digest[:12]} (mesh {model.n} {model.mode}) after the reference '
                f'stamped {self.step.last_ns}; memory of {len(model.reversals)} reversal points '
                f'carried over, y* = {comp.model_output:.6g}, the loop moves over '
                f'{comp.transfer_offset:+.3g} in {self._values["swap_time"]:g} s')
        self.health.publish()

    def _announce(self):
        """Publish the running model on ``~/model`` (:func:`contract.model_event`)."""
        msg = String()
        msg.data = contract.model_event(self.model_swaps, self.step.last_ns, {
            name: dict(build.model_values(self._values, name), digest=c.model.digest)
            for name, c in self.bank.channels.items()})
        self._model_pub.publish(msg)

    def _update_extra(self):
        values = self._values
        self.health.extra = {'method': values['method'], 'gain': values['gain'],
                             'max_step': values['max_step'], 'model_swaps': self.model_swaps,
                             **model_digests(self.bank)}


def warm_up(bank, channels):
    """
    Compile or load both ways of a reference through ``bank`` (a rehearsal: it is restored).

    The kernels' first call compiles them (seconds, cold) or loads them from numba's
    cache; rehearsed before the first reference, that delays no message.
    """
    zero = dict.fromkeys(channels, 0.0)
    runtime.warm_up(bank, lambda bank: (bank.update(0.0, zero), bank.update(1e-3, zero)))
    grid, late = StampGrid(1, 1.0), Histogram()
    codec = cdr.JointStateCodec(channels)
    rehearsal = loop_step.CompensatorStep(
        bank, codec, cdr.JointStateCodec(contract.state_names(channels)), grid, late,
        np.zeros(len(channels), dtype=np.int64))
    rehearsal.first_ns, rehearsal.last_ns, grid.last_ns = 0, 0, 0
    data = codec.encode(1, [0.0] * len(channels))
    runtime.warm_up(bank, lambda bank: rehearsal(data, 1))


def main(args=None):
    """Run the compensator node; exit status 2 on a bad parameter."""
    return runtime.run_node(CompensatorNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
