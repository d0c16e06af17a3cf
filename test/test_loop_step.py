"""
The compiled message path (``io.loop_step``) against the nodes' general path as oracle.

Two nodes of the same parameters in this process take the same random stream of
message bytes: one as it runs (the common message in one compiled call), one with
the compiled call refused for every message (so each goes the general way: ``io.cdr``
decoding, the node's Python checks, ``cdr.encode_commands`` and the state codec).
Every published message must be byte-for-byte the same, and so must the counters,
the stamp grid and the channels' state after every message.  The stream mixes the
common message with malformed bytes, non-finite values, stamps going backwards or
repeated, missing samples, pauses, other layouts, saturating references and resets,
rejected samples between accepted ones (not lost, no lateness), and live model swaps
mid-stream (``ros2 param set`` in-process: the bank's arrays rejoined, the transfer
offset ramping while both ways take the following samples).
What is published is taken from the node's publisher call (the bytes handed to
rclpy), in place of DDS traffic.
"""

import math
import random

import numpy as np
from preisach_ff.core import kernels
from preisach_ff.io import cdr
from preisach_ff.ros.health import Histogram
import pytest

MS = 1_000_000
T0 = 1_800_000_000 * 1_000_000_000


class _Published(list):
    """The bytes a node hands to a publisher, in order."""

    def publish(self, data):
        self.append(bytes(data))

    def get_subscription_count(self):
        return 0


class _GeneralOnly:
    """A node's compiled step that refuses every message: the general way takes them all."""

    def __init__(self, step):
        self.__dict__['_step'] = step

    def __call__(self, data, now_ns):
        return kernels.MSG_GENERAL

    def __getattr__(self, name):
        return getattr(self._step, name)

    def __setattr__(self, name, value):
        setattr(self._step, name, value)


class _Counting:
    """A node's compiled step, counting its statuses."""

    def __init__(self, step):
        self.__dict__['_step'] = step
        self.__dict__['statuses'] = []

    def __call__(self, data, now_ns):
        status = self._step(data, now_ns)
        self.statuses.append(status)
        return status

    def __getattr__(self, name):
        return getattr(self._step, name)

    def __setattr__(self, name, value):
        setattr(self._step, name, value)


def _pair(node_class, context, outputs, **values):
    """Return (compiled, general) nodes of ``values``, their publishers replaced."""
    from rclpy.parameter import Parameter
    nodes = []
    for wrap in (_Counting, _GeneralOnly):
        node = node_class(context=context, parameter_overrides=[
            Parameter(k, value=v) for k, v in values.items()])
        for name in outputs:
            setattr(node, name, _Published())
        node.step = wrap(node.step)
        if hasattr(node, '_fast') and node._fast is not None:
            node._fast = node.step
        nodes.append(node)
    return nodes


def _counters(node):
    """Everything a node counts, without the times it measured."""
    values = dict(node.health.values())
    for key in list(values):
        if key.startswith(('compute_ms', 'handle_ms', 'late_ms')):
            del values[key]
    values['late_count'] = node.health.late.count
    values['pending_rejected'] = list(node.health.rejected_stamps)
    return values, node.health.grid.state.tolist()


def _swap(nodes, **keys):
    """Set model keys live on every node as ``ros2 param set`` does, and end the request."""
    from rclpy.parameter import Parameter
    for node in nodes:
        results = node.set_parameters([Parameter(k, value=v) for k, v in keys.items()])
        assert all(r.successful for r in results), [r.reason for r in results]
        node.live._end_of_request()   # the one-shot timer an executor would serve


def _same_arrays(fast, general, bank):
    for a, b in zip(bank(fast).kernel_arrays(), bank(general).kernel_arrays()):
        np.testing.assert_array_equal(a, b)


def _joint_state(names, positions, stamp, frame_id=''):
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState
    msg = JointState(name=list(names), position=[float(p) for p in positions])
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
    msg.header.frame_id = frame_id
    return serialize_message(msg)


def _command(values, label):
    from rclpy.serialization import serialize_message
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension
    msg = Float64MultiArray(data=[float(v) for v in values])
    if label is not None:
        msg.layout.dim = [MultiArrayDimension(label=label, size=len(values),
                                              stride=len(values))]
    return serialize_message(msg)


def _stamps(rng, count):
    """Yield (kind, stamp): mostly the next 1 ms sample, sometimes anything else."""
    stamp = T0
    for _ in range(count):
        kind = rng.choices(['next', 'skip', 'pause', 'back', 'repeat', 'far_back'],
                           [80, 5, 2, 4, 3, 1])[0]
        stamp += {'next': MS, 'skip': rng.randint(2, 6) * MS, 'pause': 300 * MS,
                  'back': -MS, 'repeat': 0, 'far_back': -50 * MS}[kind]
        yield kind, stamp


def _references(rng, channels, count):
    codec = cdr.JointStateCodec(channels)
    n = len(channels)
    for kind, stamp in _stamps(rng, count):
        r = [rng.uniform(-1.2, 1.2) for _ in range(n)]
        case = rng.choices(['common', 'nan', 'inf', 'saturate', 'malformed', 'short',
                            'order', 'unknown', 'frame', 'reset'],
                           [80, 3, 2, 4, 3, 2, 2, 1, 2, 1])[0]
        if case == 'nan':
            r[rng.randrange(n)] = math.nan
        elif case == 'inf':
            r[rng.randrange(n)] = -math.inf
        elif case == 'saturate':
            r = [rng.choice([-5.0, 5.0]) for _ in range(n)]
        if case == 'malformed':
            data = codec.encode(stamp, r)
            yield kind, case, (data[:rng.randrange(len(data))] if rng.random() < 0.7 else
                               bytes(rng.randrange(256) for _ in range(rng.randrange(40))))
        elif case == 'short':
            yield kind, case, codec.encode(stamp, r)[:-8 - 8 * rng.randint(1, n)]
        elif case == 'order':
            yield kind, case, _joint_state(list(reversed(channels)), r, stamp)
        elif case == 'unknown':
            yield kind, case, _joint_state(channels[:-1] + ['w'], r, stamp)
        elif case == 'frame':
            yield kind, case, _joint_state(channels, r, stamp, frame_id='base')
        elif case == 'reset':
            yield 'reset', case, None
        else:
            yield kind, case, codec.encode(stamp, r)


@pytest.mark.ros
@pytest.mark.parametrize('method, decimation, seed', [
    ('implicit', 1, 1), ('explicit', 3, 2), ('inverse', 1, 3)])
def test_compensator_compiled_path_is_the_general_path(context, method, decimation, seed):
    from preisach_ff.ros.compensator_node import CompensatorNode
    from std_srvs.srv import Trigger
    channels = ['x', 'y', 'z']
    values = dict(channels=channels, mesh=40, method=method, gain=2000.0,
                  max_step=1e-4, reference_timeout=0.1, state_decimation=decimation,
                  command_limits=[-0.9, 0.9])
    fast, general = _pair(CompensatorNode, context, ('_commands', '_state'), **values)
    rng = random.Random(seed)
    swaps = {1000: {'density': 'gaussian'}, 2000: {'mesh': 30, 'y.density': 'uniform'}}
    swapped = []   # the fast step's calls before each swap
    history = []   # (kind, case, accepted, lost, late count) of every message to the fast node
    between, diverged, compiled = 0, False, False
    for i, (kind, case, data) in enumerate(_references(rng, channels, 3000)):
        if i in swaps:
            _swap((fast, general), **swaps[i])
            assert fast.model_swaps == general.model_swaps == sum(k <= i for k in swaps)
            swapped.append(len(fast.step.statuses))
        # a diverged loop from a common reference after 2500 that the compiled way takes,
        # until three commands were refused; then a reset
        saved = getattr(fast, 'saved_cfg', None)
        start = (saved is None and not diverged and i >= 2500 and kind == 'next'
                 and case == 'common' and compiled and not fast.health.rejected_stamps)
        if start or (saved is not None and fast.health.rejected['non_finite_command'] >= 3):
            diverged = True
            for node in (fast, general):
                cfg = node.bank.kernel_arrays()[5]
                if start:
                    node.saved_cfg = cfg.copy()
                    cfg[:, [kernels.CFG_U_LO, kernels.CFG_U_HI, kernels.CFG_U_HALF]] = math.nan
                else:
                    cfg[:] = node.__dict__.pop('saved_cfg')
                    node._on_reset(Trigger.Request(), Trigger.Response())
        calls = len(fast.step.statuses)
        handled = fast.health.handled
        for node in (fast, general):
            if kind == 'reset':
                node._on_reset(Trigger.Request(), Trigger.Response())
            else:
                node.handle_reference(data)
        compiled = len(fast.step.statuses) > calls and fast.step.statuses[-1] > 0
        counted, _ = _counters(fast)
        history.append((kind, case, fast.health.handled > handled, counted['lost'],
                        counted['late_count']))
        assert fast._commands == general._commands
        assert fast._state == general._state
        assert _counters(fast) == _counters(general)
        _same_arrays(fast, general, lambda node: node.bank)
        assert (fast.step.first_ns, fast.step.last_ns) == \
            (general.step.first_ns, general.step.last_ns)
        # one accepted, one rejected (its stamp read) at the next stamp, one accepted at
        # the next: none lost, one late
        if len(history) >= 3:
            (_, _, ok0, lost0, late0), (k1, c1, ok1, _, _), (k2, _, ok2, lost2, late2) = \
                history[-3:]
            if ok0 and not ok1 and c1 in ('nan', 'inf', 'unknown') and k1 == k2 == 'next' \
                    and ok2:
                between += 1
                assert (lost2, late2) == (lost0, late0 + 1)
    assert between > 5
    assert fast.health.rejected['non_finite_command'] == 3
    assert not hasattr(fast, 'saved_cfg')
    assert kernels.MSG_NON_FINITE_COMMAND in fast.step.statuses
    assert fast.model_swaps == 2
    # the compiled way took the common reference after each swap too (rebound arrays)
    for at in swapped:
        assert {kernels.MSG_COMMAND_AND_STATE, kernels.MSG_COMMAND} \
            & set(fast.step.statuses[at:at + 100])
    statuses = fast.step.statuses
    # the stream exercised both ways, and every case the counters have
    assert statuses.count(kernels.MSG_GENERAL) > 100
    assert statuses.count(kernels.MSG_COMMAND_AND_STATE) \
        + statuses.count(kernels.MSG_COMMAND) > 1000
    assert (decimation > 1) == (kernels.MSG_COMMAND in statuses)
    counted, _ = _counters(fast)
    for key in ('rejected.non_finite', 'rejected.malformed', 'rejected.stamp_backwards',
                'rejected.unknown_channel', 'lost', 'gaps', 'resets'):
        assert counted[key] > 0, key
    assert sum(v for k, v in counted.items() if k.startswith('saturated.')) > 0
    assert len(fast._state) < len(fast._commands) or decimation == 1
    assert counted['late_count'] == counted['handled']   # lateness of accepted samples only
    for node in (fast, general):
        node.destroy_node()


#: References of a finite size whose explicit step is not finite: from the lowest double
#: to the highest, with an output range of half-width 0.5 the normalized reference
#: ``(r_prev - y_mid) / y_half`` overflows to -inf and its increment to +inf, and
#: ``-inf + inf`` is NaN, which no command limit clamps.
_OVERFLOW = (-1.7e308, 1.7e308)


@pytest.mark.ros
def test_the_compiled_step_rejects_a_non_finite_command(context):
    """Finite references the explicit step turns into NaN: refused, counted, not published."""
    from preisach_ff.ros.compensator_node import CompensatorNode
    from std_srvs.srv import Trigger
    channels = [f'c{k}' for k in range(8)]
    fast, general = _pair(CompensatorNode, context, ('_commands', '_state'), channels=channels,
                          mesh=40, method='explicit', gain=2000.0, max_step=1e-4,
                          output_range=[-0.5, 0.5], reference_period=0.001)
    codec = cdr.JointStateCodec(channels)
    r = [0.1] * len(channels)
    stream = [codec.encode(T0, r), codec.encode(T0 + MS, r),
              codec.encode(T0 + 2 * MS, [_OVERFLOW[0]] * len(channels)),
              codec.encode(T0 + 3 * MS, [_OVERFLOW[1]] + [_OVERFLOW[0]] * (len(r) - 1)),
              None,   # ~/reset
              codec.encode(T0 + 4 * MS, r), codec.encode(T0 + 5 * MS, r)]
    for i, data in enumerate(stream):
        if i == 4:   # what was refused: c0's command alone (the others kept their -1e308)
            commands = fast.bank.commands
            assert math.isnan(commands[0]) and np.isfinite(commands[1:]).all(), commands
        for node in (fast, general):
            if data is None:
                node._on_reset(Trigger.Request(), Trigger.Response())
            else:
                node.handle_reference(data)
        assert fast._commands == general._commands and fast._state == general._state
        assert _counters(fast) == _counters(general)
    # the first sets the time base (the general way); the compiled way answered the
    # next two and refused the overflowing one
    assert fast.step.statuses[:4] == [kernels.MSG_GENERAL] + [
        kernels.MSG_COMMAND_AND_STATE] * 2 + [kernels.MSG_NON_FINITE_COMMAND]
    answered = [cdr.command_stamp_ns(data) for data in fast._commands]
    assert answered == [T0, T0 + MS, T0 + 2 * MS, T0 + 4 * MS, T0 + 5 * MS]
    assert [cdr.header_stamp_ns(data) for data in fast._state] == answered
    assert all(np.isfinite(cdr.decode_commands(data)[1]).all() for data in fast._commands)
    assert cdr.decode_commands(fast._commands[2])[1].tolist() == [-1.0] * len(channels)
    counted, _ = _counters(fast)
    assert (counted['rejected'], counted['rejected.non_finite_command']) == (1, 1)
    assert (counted['handled'], counted['lost'], counted['late_count']) == (5, 0, 5)
    for node in (fast, general):
        node.destroy_node()


def _commands(rng, n, count):
    prefix = 'stamp_ns='
    for kind, stamp in _stamps(rng, count):
        u = [rng.uniform(-1.0, 1.0) for _ in range(n)]
        case = rng.choices(['common', 'nan', 'malformed', 'length', 'unlabelled', 'zeros',
                            'plus', 'other'], [85, 3, 3, 2, 2, 2, 1, 2])[0]
        if case == 'nan':
            u[rng.randrange(n)] = math.nan
        if case == 'malformed':
            data = cdr.encode_commands(stamp, u)
            yield data[:rng.randrange(len(data))]
        elif case == 'length':
            yield cdr.encode_commands(stamp, u[:-1])
        elif case == 'unlabelled':
            yield _command(u, None)
        elif case == 'zeros':
            yield _command(u, f'{prefix}000{stamp}')
        elif case == 'plus':
            yield _command(u, f'{prefix}+{stamp}')
        elif case == 'other':
            yield _command(u, f'width{stamp}')
        else:
            yield cdr.encode_commands(stamp, u)


@pytest.mark.ros
@pytest.mark.parametrize('lag, seed', [(0.0, 4), (0.002, 5)])
def test_plant_compiled_path_is_the_general_path(context, lag, seed):
    from preisach_ff.ros.plant_simulator_node import PlantSimulatorNode
    channels = ['x', 'y']
    fast, general = _pair(PlantSimulatorNode, context, ('_output',), channels=channels,
                          mesh=40, lag_time_constant=lag, command_timeout=0.1)
    clock = iter(range(T0, T0 + 10 ** 15, MS))   # both nodes see the same receive times
    now = {}
    for node in (fast, general):
        node.get_clock = lambda node=node: _Clock(now[node])
    rng = random.Random(seed)
    swaps = {1000: {'density': 'gaussian'}, 2000: {'mesh': 30, 'x.density': 'uniform'}}
    swapped = []
    for i, data in enumerate(_commands(rng, len(channels), 3000)):
        if i in swaps:
            _swap((fast, general), **swaps[i])
            swapped.append(len(fast.step.statuses))
        t = next(clock)
        for node in (fast, general):
            now[node] = t
            node.handle_commands(data)
        assert fast._output == general._output
        assert _counters(fast) == _counters(general)
        _same_arrays(fast, general, lambda node: node.plants)
    assert fast.plants.channels['x'].model.n == 30
    for at in swapped:   # the compiled way took the common command after each swap too
        assert kernels.MSG_COMMAND in fast.step.statuses[at:at + 100]
    statuses = fast.step.statuses
    assert statuses.count(kernels.MSG_GENERAL) > 100
    assert statuses.count(kernels.MSG_COMMAND) > 1000
    counted, _ = _counters(fast)
    for key in ('rejected.non_finite', 'rejected.malformed', 'rejected.wrong_length', 'lost',
                'gaps'):
        assert counted[key] > 0, key
    for node in (fast, general):
        node.destroy_node()


class _Clock:
    """A clock reading ``ns``: the receive time both nodes of a pair are given."""

    def __init__(self, ns):
        self.ns = ns

    def now(self):
        return self

    @property
    def nanoseconds(self):
        return self.ns

    def to_msg(self):       # the final /diagnostics a destroyed node publishes is stamped
        from builtin_interfaces.msg import Time
        return Time(sec=self.ns // 10 ** 9, nanosec=self.ns % 10 ** 9)


def test_the_compiled_histogram_adds_as_the_python_one():
    rng = np.random.default_rng(6)
    python, compiled = Histogram(), Histogram()
    for seconds in np.concatenate([10.0 ** rng.uniform(-9, 3, 2000), [-1.0, 0.0, 1e-7]]):
        python.add(float(seconds))
        kernels.histogram_add(compiled.bins, compiled.sums, float(seconds), compiled.LOW_S,
                              float(compiled.BINS_PER_DECADE))
    np.testing.assert_array_equal(python.bins, compiled.bins)
    assert python.sums.tolist() == pytest.approx(compiled.sums.tolist(), rel=1e-12)
    assert (python.count, python.max) == (compiled.count, compiled.max)


def test_histogram_add_all_bins_as_add_one_at_a_time():
    """``Health.record``'s binning at the report: the same bins, count, max and sum."""
    rng = np.random.default_rng(7)
    seconds = np.concatenate([10.0 ** rng.uniform(-9, 3, 5000), [-1.0, 0.0, 1e-7, 1e-5]])
    one, all_at_once = Histogram(), Histogram()
    for value in seconds:
        one.add(float(value))
    for part in np.array_split(seconds, 7):
        all_at_once.add_all(part)
    np.testing.assert_array_equal(one.bins, all_at_once.bins)
    assert (one.count, one.max) == (all_at_once.count, all_at_once.max)
    assert one.total == pytest.approx(all_at_once.total, rel=1e-12)
    assert one.percentile(99.0) == all_at_once.percentile(99.0)
