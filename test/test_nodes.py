"""
Node tests: the compensator, plant simulator and reference generator as processes.

Real processes on real DDS in a private domain per test (``ros_env``); the test
process joins with an rclpy node (:mod:`helpers.ros_harness`).  Nothing asserts
timing: every wait polls with a generous timeout.
"""

import itertools
import json
import math
import os
import signal
import time

from diagnostic_msgs.msg import DiagnosticStatus
from helpers import independent
from helpers.compensator import NS, reference, send, stamp_of, start_compensator, T0_NS
from helpers.parameters import parameter, set_params, write_params
from helpers.ros_harness import node_argv
import numpy as np
from preisach_ff.core import density
from preisach_ff.experiment import build, params_file, schema
from preisach_ff.io import cdr
import pytest
from rcl_interfaces.srv import GetParameters, SetParametersAtomically
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger

MS = 1_000_000


def state_value(msg, key):
    return msg.position[list(msg.name).index(key)]


# ---------------------------------------------------------------------------------- closed loop
@pytest.mark.ros
def test_closed_loop_chirp_matches_offline(harness, ros_process, tmp_path):
    """
    Every reference is answered or counted lost; the live answers obey eq. (7) and eq. (3).

    Accounts, not the absence of loss (a loaded machine may lose samples): each node
    handled or counted lost every sample of the 1 kHz grid.  The oracle of the live
    run, whatever it lost, is the paper's equations evaluated here: the implicit step
    ``u_k = u_j + K (t_k - t_j) (r_k - y*_k)`` between consecutive answers, and
    ``y* = H[u]``, ``y = H[u]`` (plant: the same density, lag 0, noise 0) by relays
    summed in the test (:func:`helpers.independent.relay_sum`, each cell split into
    4 x 4 relays: within 0.01 of the continuous model); then the tracking of the live
    run.  The commands and outputs also equal the core bank's and plant's run offline
    on the samples answered (plumbing).
    """
    params = write_params(tmp_path / 'p.yaml', reference_generator={
        'duration': 1.5, 'start_delay': 0.5})
    values = params_file.load_config(params)
    total = round(1.5 * 1000.0) + 1
    refs = harness.collect(JointState, 'reference')
    commands = harness.collect(Float64MultiArray, 'commands')
    states = harness.collect(JointState, '/compensator/state')
    outputs = harness.collect(JointState, 'output')
    harness.watch_diagnostics()
    ros_process(node_argv('compensator_node', params), name='compensator')
    ros_process(node_argv('plant_simulator_node', params), name='plant')
    assert harness.wait_for_nodes({'/compensator', '/plant_simulator'}, 60) and \
        harness.wait_matched(['commands', '/compensator/state', 'output'], 60), \
        (tmp_path / 'compensator.log').read_text() + (tmp_path / 'plant.log').read_text()
    # The plant and this test receive the commands.
    assert harness.fresh_diagnostics(check=lambda d: d['subscribers./commands'] == '2',
                                     timeout=60), harness.diagnostics
    # Two subscribers of reference: the compensator and this test.
    gen = ros_process(node_argv('reference_generator_node', params, '-p', 'min_subscribers:=2'),
                      name='generator')
    harness.spin_until(lambda: gen.poll() is not None, 90)
    log = (tmp_path / 'generator.log').read_text()
    assert gen.returncode == 0, log
    assert f'reference complete: {total} samples' in log
    harness.spin_until(lambda: len(outputs) >= total and len(states) >= total, 30)
    harness.spin_until_quiet(lambda: (len(refs), len(commands), len(states), len(outputs)))
    diag = {node: harness.fresh_diagnostics(node) for node in ('/compensator', '/plant_simulator')}
    assert None not in diag.values(), harness.diagnostics
    for node, d in diag.items():
        assert d['gaps'] == '0' and d['period_ms'] == '1', (node, d)

    # Every message on the 1 kHz grid of the generator's stamps, in order; the command
    # carries, and the output repeats, the stamp of its reference.
    grid = min(stamp_of(m) for m in refs + states + outputs) + MS * np.arange(total)
    seen = {'refs': [stamp_of(m) for m in refs], 'states': [stamp_of(m) for m in states],
            'commands': [cdr.command_stamp_ns(m) for m in commands],
            'outputs': [stamp_of(m) for m in outputs]}
    for name, stamps in seen.items():
        assert set(stamps) <= set(grid.tolist()) and stamps == sorted(set(stamps)), name
    # The accounts: each node handled or counted lost every sample offered to it.
    answered = _answered(grid.tolist(), set(seen['states']) | set(seen['commands']),
                         diag['/compensator'], total)
    generator = values['reference_generator']
    assert generator['signal'] == 'chirp'
    r_of = dict(zip(seen['refs'], (m.position[0] for m in refs)))
    assert np.allclose([r_of[s] for s in seen['refs']], independent.chirp(
        generator, (np.array(seen['refs']) - grid[0]) * 1e-9), rtol=0, atol=1e-12)

    def r_at(k):
        return r_of[k] if k in r_of else float(independent.chirp(generator, (k - grid[0]) * 1e-9))

    u = dict(zip(seen['commands'], (m.data[0] for m in commands)))
    state = {stamp_of(m): (state_value(m, 'actuator/command'),
                           state_value(m, 'actuator/model_output')) for m in states}
    assert all(state[k][0] == u[k] for k in state if k in u)
    u.update((k, v[0]) for k, v in state.items())
    # The answered samples this test knows the command of, up to the first it does not.
    known = list(itertools.takewhile(lambda k: k in u, answered))
    assert len(known) >= 0.9 * total, (len(known), total)
    # eq. (7), implicit: every step from the last answer, with its own time step
    c = values['compensator']
    assert c['method'] == 'implicit' and c['initial_command'] == u[known[0]] == 0.0
    with_state = [k for k in known if k in state]
    assert len(with_state) >= 0.9 * total
    steps = [(j, k) for j, k in zip(known[:-1], known[1:]) if k in state]
    assert len(steps) >= 0.9 * total
    worst = max(abs(u[k] - u[j] - c['gain'] * (k - j) * 1e-9 * (r_at(k) - state[k][1]))
                for j, k in steps)
    assert worst < 1e-9
    # eq. (3): the model's output and the plant's, by relays summed here
    assert (c['mode'], c['density'], c['output_range'], c['reversible']) == (
        'continuous', 'gaussian', [-1.0, 1.0], [0.0])
    relays = independent.cell_relays(density.gaussian(c['mesh'], c['density_mean'],
                                                      np.reshape(c['density_cov'], (2, 2))), 4)
    y_star = dict(zip(known, independent.relay_sum(relays, [u[k] for k in known])))
    assert max(abs(state[k][1] - y_star[k]) for k in with_state) < 0.01
    y = {stamp_of(m): m.position[0] for m in outputs}
    measured = [k for k in known if k in y]
    assert len(measured) >= 0.9 * total
    assert max(abs(y[k] - y_star[k]) for k in measured) < 0.01
    # The loop tracks (K = 6000, a <= 3 Hz chirp), live: the model output and the plant's
    settled = [k for k in with_state if k - grid[0] >= 10 * MS]
    assert max(abs(r_at(k) - state[k][1]) for k in settled) < 0.02
    assert max(abs(r_at(k) - y[k]) for k in measured if k - grid[0] >= 10 * MS) < 0.05

    # Plumbing: the samples the compensator answered through the core bank, at the
    # node's times (stamp - first stamp) * 1e-9; the plant (lag 0, noise 0) on the
    # commands it answered, with the values the compensator sent: the same outputs.
    off = _offline_loop(values, answered, r_at)
    # bit for bit where this test has every reference the node had; else the closed
    # form's last bits may differ from the generator's
    tol = 0.0 if set(answered) <= set(r_of) else 1e-9
    checked = [k for k in state if k in off]
    assert len(checked) == len(with_state) and max(
        abs(state[k][0] - off[k][0]) + abs(state[k][1] - off[k][1]) for k in checked) <= tol
    # (the plant counts as lost every hole in its commands' stamps, the compensator's too)
    plant_answered = _answered(answered, set(seen['outputs']), diag['/plant_simulator'],
                               total)
    missed = [k for k in plant_answered if k not in u]     # a command this test missed
    plant_answered = [k for k in plant_answered if not missed or k < missed[0]]
    plant = build.build_plants(values['plant_simulator'])['actuator']
    y_off = {k: plant.step((k - answered[0]) * 1e-9, u[k]) for k in plant_answered}
    both = [k for k in plant_answered if k in y]
    assert len(both) >= 0.9 * total and [y[k] for k in both] == [y_off[k] for k in both]


def _offline_loop(values, stamps, r_at):
    """Run the core bank and plant on the samples at ``stamps``: ``{stamp: (u, y*, y)}``."""
    bank = build.build_bank(values['compensator'])
    plant = build.build_plants(values['plant_simulator'])['actuator']
    out = {}
    for k in stamps:
        t = (k - stamps[0]) * 1e-9
        u = bank.update(t, {'actuator': r_at(k)})[0]
        out[k] = (u, bank.channels['actuator'].model_output, plant.step(t, u))
    return out


def _answered(offered, seen, diag, count):
    """
    Return the stamps a node answered, in order, as far as this test can know them.

    ``offered``: the stamps that reached the node's upstream (a prefix of them, maybe),
    ``seen``: the stamps of its answers that the test received.  The node accounts
    for every sample of the ``count`` on the grid (handled + lost, holes upstream
    included); when it lost some and the
    test missed answers too, the answers are known only up to the first stamp whose
    fate is unknown.
    """
    handled, lost = int(diag['handled']), int(diag['lost'])
    assert handled + lost == count, diag
    if lost == 0:
        return list(offered)
    if len(seen) == handled:
        return sorted(seen)
    unknown = next(k for k in offered if k not in seen)
    return [k for k in offered if k < unknown]


# ---------------------------------------------------------------------------------- parameters
@pytest.mark.ros
def test_live_parameters(harness, ros_process, tmp_path):
    """Valid live changes apply; out-of-range, unstable and read-only ones are refused."""
    params = write_params(tmp_path / 'p.yaml')
    start_compensator(harness, ros_process, params, tmp_path)

    (ok,) = set_params(harness, ('gain', 3000.0))
    assert ok.successful, ok.reason
    got = harness.call(GetParameters, '/compensator/get_parameters',
                       GetParameters.Request(names=['gain', 'method']))
    assert got.values[0].double_value == 3000.0
    assert got.values[1].string_value == 'implicit'
    diag = harness.fresh_diagnostics(check=lambda d: d.get('gain') == '3000')
    assert diag is not None, harness.diagnostics

    (bad,) = set_params(harness, ('gain', -1.0))
    assert not bad.successful and 'gain' in bad.reason
    (bad,) = set_params(harness, ('method', 'bogus'))
    assert not bad.successful and 'method' in bad.reason
    (bad,) = set_params(harness, ('command_limits', [1.0, -1.0]))
    assert not bad.successful and 'command_limits' in bad.reason
    (bad,) = set_params(harness, ('reference_depth', 50))
    assert not bad.successful and 'read-only' in bad.reason
    (bad,) = set_params(harness, ('initial_command', 0.5))
    assert not bad.successful and 'read-only' in bad.reason

    # Explicit with a step beyond the stability limit K h A+ < 2: refused, says unstable.
    comp = build.build_bank(params_file.load_config(params)['compensator']).channels['actuator']
    h_max = 2.0 / (3000.0 * comp.model.max_slope())
    result = harness.call(SetParametersAtomically, '/compensator/set_parameters_atomically',
                          SetParametersAtomically.Request(parameters=[
                              parameter('method', 'explicit'),
                              parameter('max_step', 2.0 * h_max)]))
    assert not result.result.successful
    assert 'unstable' in result.result.reason, result.result.reason
    (ok,) = set_params(harness, ('max_step', 0.5 * h_max))
    assert ok.successful, ok.reason
    (ok,) = set_params(harness, ('method', 'explicit'))
    assert ok.successful, ok.reason
    got = harness.call(GetParameters, '/compensator/get_parameters',
                       GetParameters.Request(names=['method', 'gain', 'mesh']))
    assert [got.values[0].string_value, got.values[1].double_value,
            got.values[2].integer_value] == ['explicit', 3000.0, 100]


# ---------------------------------------------------------------------------------- reset
@pytest.mark.ros
def test_reset_returns_to_initial_command(harness, ros_process, tmp_path):
    params = write_params(tmp_path / 'p.yaml', compensator={'initial_command': 0.25})
    _, pub, commands, _ = start_compensator(harness, ros_process, params, tmp_path)
    ramp = [reference(['actuator'], [0.5 * k / 20], T0_NS + k * 1_000_000) for k in range(21)]
    send(harness, pub, ramp, commands, 21)
    assert commands[0].data[0] == 0.25  # the first sample only sets the time base
    assert abs(commands[-1].data[0] - 0.25) > 0.05
    before = harness.fresh_diagnostics()
    response = harness.call(Trigger, '/compensator/reset')
    assert response is not None and response.success, response
    send(harness, pub, [reference(['actuator'], [0.5], T0_NS + 30_000_000)], commands, 22)
    assert commands[-1].data[0] == 0.25
    after = harness.fresh_diagnostics(check=lambda d: d['resets'] == '1')
    assert after is not None and int(after['handled']) == int(before['handled']) + 1 == 22


# ---------------------------------------------------------------------------------- malformed
@pytest.mark.ros
def test_malformed_references_dropped_and_counted(harness, ros_process, tmp_path):
    params = write_params(tmp_path / 'p.yaml', shared={'channels': ['a', 'b']})
    _, pub, commands, states = start_compensator(harness, ros_process, params, tmp_path)
    ms = MS
    send(harness, pub, [reference(['a', 'b'], [0.1, 0.2], T0_NS)], commands, 1)
    cases = {
        'non_finite': [reference(['a', 'b'], [math.nan, 0.2], T0_NS + ms),
                       reference(['a', 'b'], [0.1, math.inf], T0_NS + 2 * ms)],
        'short_array': [reference(['a', 'b'], [0.1], T0_NS + 3 * ms)],
        'duplicate_channel': [reference(['a', 'a'], [0.1, 0.2], T0_NS + 4 * ms)],
        'unknown_channel': [reference(['a', 'b', 'c'], [0.1, 0.2, 0.3], T0_NS + 5 * ms)],
        'missing_channel': [reference(['b'], [0.2], T0_NS + 6 * ms),
                            reference([], [], T0_NS + 6 * ms)],
        'stamp_backwards': [reference(['a', 'b'], [0.1, 0.2], T0_NS),
                            reference(['a', 'b'], [0.1, 0.2], T0_NS - ms)],
    }
    for msgs in cases.values():
        for msg in msgs:
            pub.publish(msg)
            harness.spin_for(0.01)
    # Names in another order are fine; this one is answered, and no rejected one was.
    send(harness, pub, [reference(['b', 'a'], [0.2, 0.1], T0_NS + 10 * ms)], commands, 2)
    assert [cdr.command_stamp_ns(m) for m in commands] == [T0_NS, T0_NS + 10 * ms]
    assert harness.spin_until(lambda: len(states) == 2)
    assert all(math.isfinite(v) for m in commands for v in m.data)
    assert harness.fresh_diagnostics(check=lambda d: d['handled'] == '2'), harness.diagnostics
    # WARN in the report that first counts the rejects; OK in the next (none since).
    reports = harness.history['/compensator']
    first = harness.first_report('/compensator', lambda d: d['rejected'] == '9')
    assert first is not None, reports
    for reason, msgs in cases.items():
        assert int(first[f'rejected.{reason}']) == len(msgs), (reason, first)
    assert first['_level'] == DiagnosticStatus.WARN, first
    assert harness.spin_until(lambda: reports[-1] is not first)
    after = reports[reports.index(first) + 1]
    assert (after['_level'], after['rejected']) == (DiagnosticStatus.OK, '9'), after
    assert int(after['handled']) == 2 and after['lost'] == '0'
    log = (tmp_path / 'compensator.log').read_text()
    assert 'dropped message (unknown_channel)' in log


@pytest.mark.ros
def test_many_channels_non_finite_command_refused_and_log_lines_bounded(
        harness, ros_process, tmp_path):
    """
    300 channels: a command the explicit step makes NaN from finite references is not sent.

    From the lowest double to the highest with an output range of half-width 0.5,
    the explicit step's normalized reference is -inf + inf (NaN, see
    ``test_loop_step``); the compiled way refuses it as ``non_finite_command``.  Each
    rejected message's log line names a few channels and how many more: the counts
    are exact, the lines short.
    """
    names = [f'c{k:03d}' for k in range(300)]
    params = write_params(tmp_path / 'p.yaml', shared={'channels': names, 'mesh': 20},
                          compensator={'method': 'explicit', 'gain': 2000.0, 'max_step': 1e-4,
                                       'output_range': [-0.5, 0.5], 'reference_period': 0.001})
    _, pub, commands, states = start_compensator(harness, ros_process, params, tmp_path)
    low, high = -1.7e308, 1.7e308
    send(harness, pub, [reference(names, [0.1] * 300, T0_NS + k * MS) for k in range(2)]
         + [reference(names, [low] * 300, T0_NS + 2 * MS)], commands, 3)
    assert list(commands[-1].data) == [-1.0] * 300   # finite: at the lower limit
    rejected = [reference(names, [high] + [low] * 299, T0_NS + 3 * MS),
                reference(names, [math.nan] * 300, T0_NS + 4 * MS),
                reference(names + ['w'], [0.1] * 301, T0_NS + 5 * MS)]
    pub.publish(rejected[0])
    assert harness.spin_until(lambda: 'non_finite_command' in (
        tmp_path / 'compensator.log').read_text(), 20)
    assert harness.call(Trigger, '/compensator/reset').success
    for msg in rejected[1:]:
        pub.publish(msg)
        harness.spin_for(0.01)
    send(harness, pub, [reference(names, [0.1] * 300, T0_NS + 6 * MS)], commands, 4)
    assert [cdr.command_stamp_ns(m) for m in commands] == [T0_NS + k * MS for k in (0, 1, 2, 6)]
    assert harness.spin_until(lambda: len(states) == 4)
    assert all(math.isfinite(v) for m in commands for v in m.data)
    diag = harness.fresh_diagnostics(check=lambda d: d['handled'] == '4')
    assert diag is not None, harness.diagnostics
    assert (diag['rejected'], diag['rejected.non_finite_command'], diag['rejected.non_finite'],
            diag['rejected.unknown_channel'], diag['lost']) == ('3', '1', '1', '1', '0'), diag
    log = (tmp_path / 'compensator.log').read_text().splitlines()
    lines = {reason: [line for line in log if f'dropped message ({reason})' in line]
             for reason in ('non_finite_command', 'non_finite', 'unknown_channel')}
    assert all(len(found) == 1 for found in lines.values()), lines
    assert "{'c000': nan} (1 of 300 channels)" in lines['non_finite_command'][0]
    assert "'c004': nan, ... and 295 more} (300 of 300 channels)" in lines['non_finite'][0]
    assert "['w'] (channels are ['c000', 'c001', 'c002', 'c003', 'c004', ... and 295 more])" \
        in lines['unknown_channel'][0]
    assert max(len(line) for line in log) < 400, max(log, key=len)


# ---------------------------------------------------------------------------------- gap
@pytest.mark.ros
def test_gap_holds_command_and_resumes(harness, ros_process, tmp_path):
    params = write_params(tmp_path / 'p.yaml', compensator={'reference_timeout': 0.1})
    _, pub, commands, states = start_compensator(harness, ros_process, params, tmp_path)
    ms = MS

    def r(k):
        return 0.6 * math.sin(k / 40.0)
    before = [reference(['actuator'], [r(k)], T0_NS + k * ms) for k in range(40)]
    send(harness, pub, before, commands, 40)
    gap_k = 40 + 500  # 0.5 s without references
    after = [reference(['actuator'], [r(k)], T0_NS + k * ms) for k in range(gap_k, gap_k + 5)]
    send(harness, pub, after, commands, 45)
    u = [m.data[0] for m in commands]
    assert u[40] == u[39]  # held across the gap, no jump
    steps_before = np.abs(np.diff(u[30:40]))
    steps_after = np.abs(np.diff(u[40:45]))
    assert np.max(steps_after) < 5.0 * np.max(steps_before) + 1e-3
    assert stamp_of(states[40]) == T0_NS + gap_k * ms
    diag = harness.fresh_diagnostics(check=lambda d: d['gaps'] == '1')
    assert diag is not None and diag['handled'] == '45', harness.diagnostics
    assert (diag['lost'], diag['period_ms']) == ('0', '1'), diag  # a pause loses nothing


# ---------------------------------------------------------------------------------- lost
@pytest.mark.ros
def test_lost_references_counted_exactly(harness, ros_process, tmp_path):
    """References missing from the 1 ms stamp grid are counted, also after a stall."""
    params = write_params(tmp_path / 'p.yaml')
    _, pub, commands, _ = start_compensator(harness, ros_process, params, tmp_path)
    late_t0 = time.time_ns() - 60 * NS  # a minute old: every sample arrives late
    dropped = {10, 20, 21, 22, 40}
    ks = [k for k in range(60) if k not in dropped]
    send(harness, pub, [reference(['actuator'], [0.001 * k], late_t0 + k * MS) for k in ks],
         commands, len(ks))
    diag = harness.fresh_diagnostics(check=lambda d: d['handled'] == str(len(ks)))
    assert (diag['lost'], diag['lost.stamp_step'], diag['lost_longest_run'],
            diag['gaps'], diag['period_ms']) == ('5', '5', '3', '0', '1'), diag
    # WARN for 10 s after a loss: the report that first counts it (the node's own 1 Hz
    # timer, within a second of the loss however late this test reads it) is WARN.
    first = harness.first_report('/compensator', lambda d: d['lost'] != '0')
    assert first['_level'] == DiagnosticStatus.WARN, first
    assert float(diag['late_ms_p50']) >= 60e3, diag
    # 499 samples missing after a step beyond reference_timeout whose sample waited
    # in the queue: lost, not a pause (a keep-last queue overflowing in a stall).
    send(harness, pub, [reference(['actuator'], [0.0], late_t0 + 559 * MS)], commands,
         len(ks) + 1)
    diag = harness.fresh_diagnostics(check=lambda d: d['handled'] == str(len(ks) + 1))
    assert (diag['lost'], diag['lost_longest_run'], diag['gaps']) == ('504', '499', '0'), diag
    log = (tmp_path / 'compensator.log').read_text()
    assert 'lost' in log and 'stamp_step' in log, log


# ---------------------------------------------------------------------------------- bad params
@pytest.mark.ros
@pytest.mark.parametrize('module,section,values,key', [
    ('compensator_node', 'compensator', {'gain': -1.0}, 'compensator.gain'),
    ('compensator_node', 'compensator', {'method': 'bogus'}, 'compensator.method'),
    ('compensator_node', 'compensator', {'gain': 6000}, 'compensator.gain'),
    ('compensator_node', 'compensator', {'method': 'explicit', 'max_step': 0.01},
     'compensator.max_step'),
    ('compensator_node', 'compensator', {'gian': 1.0}, 'compensator.gian'),
    ('plant_simulator_node', 'plant_simulator', {'mesh': 0}, 'plant_simulator.mesh'),
    ('reference_generator_node', 'reference_generator', {'signal': 'square'},
     'reference_generator.signal'),
])
def test_bad_parameters_exit_2(ros_process, tmp_path, module, section, values, key):
    params = write_params(tmp_path / 'p.yaml', **{section: values})
    proc = ros_process(node_argv(module, params), name='node')
    assert proc.wait(timeout=60) == 2
    log = (tmp_path / 'node.log').read_text()
    errors = [line for line in log.splitlines() if 'ERROR' in line]
    assert len(errors) == 1, log
    assert f'bad parameter {key}:' in errors[0], log
    assert 'Traceback' not in log


# ---------------------------------------------------------------------------------- shutdown
@pytest.mark.ros
@pytest.mark.parametrize('signals', [('SIGINT', 'SIGINT'), ('SIGTERM',), ('SIGHUP',)])
def test_signals_stop_every_node_cleanly(harness, ros_process, tmp_path, signals):
    """
    SIGINT twice (a supervisor, ``timeout -s INT``), SIGTERM or SIGHUP mid-run: every node exits 0.

    No traceback; the recorder finalizes a file that reads back whole; the
    reference generator reports how far it got.  (SIGINT once ends every
    other test.)
    """
    from mcap.reader import make_reader
    params = write_params(tmp_path / 'p.yaml', reference_generator={
        'duration': 60.0, 'start_delay': 0.0})
    output = tmp_path / 'run.mcap'
    harness.watch_diagnostics()
    procs = {
        'compensator': ros_process(node_argv('compensator_node', params), name='compensator'),
        'plant_simulator': ros_process(node_argv('plant_simulator_node', params),
                                       name='plant_simulator'),
        'recorder': ros_process(node_argv('recorder_node', params, '-p',
                                          f'output:={output}'), name='recorder'),
    }
    assert harness.wait_for_nodes({'/compensator', '/plant_simulator', '/recorder'}, 60)
    procs['reference_generator'] = ros_process(
        node_argv('reference_generator_node', params, '-p', 'min_subscribers:=2'),
        name='reference_generator')
    mid_run = harness.fresh_diagnostics(
        '/plant_simulator', timeout=90, check=lambda d: int(d['handled']) > 200)
    assert mid_run is not None, (tmp_path / 'reference_generator.log').read_text()
    for name in signals:
        for proc in procs.values():
            os.killpg(proc.pid, getattr(signal, name))
    for name, proc in procs.items():
        assert proc.wait(timeout=60) == 0, (tmp_path / f'{name}.log').read_text()
        log = (tmp_path / f'{name}.log').read_text()
        assert 'Traceback' not in log and f'stopping on {signals[0]}' in log, log
    assert 'reference interrupted: ' in (tmp_path / 'reference_generator.log').read_text()
    with open(output, 'rb') as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        counts = summary.statistics.channel_message_counts
        read = sum(1 for _ in reader.iter_messages())
    recorded = {summary.channels[k].topic for k, n in counts.items() if n}
    defaults, = [p.default for p in schema.SCHEMAS['recorder'] if p.name == 'topics']
    assert read == sum(counts.values()) and recorded == {'/' + t for t in defaults}, counts


# ---------------------------------------------------------------------------------- state file
def _r_before(k):
    return 0.8 * math.sin(2 * math.pi * k / 400)   # reversals at +-0.8 in the memory


def _r_after(j):
    return 0.3 * math.sin(2 * math.pi * j / 200) + 0.2


def _offline_error(values, n_before, n_after, fresh):
    """Max |r - y| after settling, offline: uninterrupted, or a fresh compensator."""
    bank = build.build_bank(values['compensator'])
    plant = build.build_plants(values['plant_simulator'])
    for k in range(n_before):
        plant.step(k * 1e-3, bank.update(k * 1e-3, {'actuator': _r_before(k)}))
    if fresh:
        bank = build.build_bank(values['compensator'])
    bank.resync()  # the pause before the restart is a gap
    e = [abs(_r_after(j) - plant.step(1.0 + j * 1e-3, bank.update(
        1.0 + j * 1e-3, {'actuator': _r_after(j)}))[0]) for j in range(n_after)]
    return max(e[SETTLE:])


SETTLE = 50


@pytest.mark.ros
def test_state_file_survives_sigkill(harness, ros_process, tmp_path):
    """
    SIGKILL mid-run, restart: the restored memory tracks within 2x of an uninterrupted run.

    A fresh compensator (no state file) would be far off (checked offline), since
    the plant keeps the reversals of the first part in its memory.
    """
    state = tmp_path / 'state' / 'compensator.json'
    params = write_params(tmp_path / 'p.yaml', compensator={
        'state_file': str(state), 'state_period': 0.05})
    values = params_file.load_config(params)
    n_before, n_after = 600, 400
    base = _offline_error(values, n_before, n_after, fresh=False)
    assert _offline_error(values, n_before, n_after, fresh=True) > 2 * base + 0.01

    outputs = harness.collect(JointState, 'output')
    ros_process(node_argv('plant_simulator_node', params), name='plant')
    comp, _, commands, _ = start_compensator(harness, ros_process, params, tmp_path)
    assert harness.spin_until(
        lambda: 'no state file' in (tmp_path / 'compensator.log').read_text(), 30)
    pub = harness.node.create_publisher(JointState, 'reference', 1000)  # holds a whole part
    assert harness.spin_until(lambda: pub.get_subscription_count() > 0, 60)
    assert harness.wait_matched(['output'], 60)

    def publish(samples):
        for i, (stamp, r) in enumerate(samples):
            pub.publish(reference(['actuator'], [r], stamp))
            if i % 20 == 0:
                harness.spin_for(0.01)
        assert harness.spin_until(lambda: outputs and stamp_of(outputs[-1]) == stamp, 60), \
            (len(outputs), harness.diagnostics)

    publish([(T0_NS + k * MS, _r_before(k)) for k in range(n_before)])
    last = T0_NS + (n_before - 1) * MS

    def written():
        try:
            return json.loads(state.read_text()).get('last_stamp_ns') == last
        except (OSError, ValueError):
            return False
    assert harness.spin_until(written, 30)  # the periodic write after the last sample
    os.killpg(comp.pid, signal.SIGKILL)
    comp.wait(timeout=30)

    harness.watch_diagnostics()
    ros_process(node_argv('compensator_node', params), name='compensator2')
    # The new node is up and its commands reach the plant (and this harness).
    assert harness.fresh_diagnostics(timeout=60, check=lambda d: int(
        d.get('subscribers./commands', 0)) >= 2) is not None, harness.diagnostics
    assert harness.spin_until(lambda: 'restored' in (tmp_path / 'compensator2.log').read_text())
    log = (tmp_path / 'compensator2.log').read_text()
    assert 'restored the memory of 1 channel(s)' in log, log
    count = len(outputs)
    after = [(T0_NS + (n_before + 1000 + j) * MS, _r_after(j)) for j in range(n_after)]
    # Discovery may still list the killed node's subscription: repeat the first sample
    # (it only sets the time base after a restore; a repeat is refused as not after it)
    # until the plant answers it, so that no sample goes to a subscription that is gone.
    first_stamp, first_r = after[0]
    for _ in range(300):
        pub.publish(reference(['actuator'], [first_r], first_stamp))
        if harness.spin_until(lambda: len(outputs) > count
                              and stamp_of(outputs[-1]) == first_stamp, 0.2):
            break
    publish(after[1:])
    got = {stamp_of(m): m.position[0] for m in outputs[count:]}
    # No loss, by construction rather than by a quiet machine: each part (<= 600
    # samples) fits in every reliable queue of the loop (depth 1000), so a stall
    # delays samples but cannot drop one.
    assert sorted(got) == [stamp for stamp, _ in after]
    error = max(abs(r - got[stamp]) for stamp, r in after[SETTLE:])
    assert error <= 2 * base, (error, base)


@pytest.mark.ros
def test_state_file_of_another_model_refused(ros_process, tmp_path):
    """A state file written for another mesh is refused at start: one error line, exit 2."""
    state = tmp_path / 'plant.json'
    params = write_params(tmp_path / 'p.yaml', plant_simulator={'state_file': str(state)})
    proc = ros_process(node_argv('plant_simulator_node', params), name='first')
    first_log = tmp_path / 'first.log'
    for _ in range(600):  # until the node is up (it logs the missing file), at most 60 s
        if 'no state file' in first_log.read_text() or proc.poll() is not None:
            break
        time.sleep(0.1)
    assert 'no state file' in first_log.read_text(), first_log.read_text()
    os.killpg(proc.pid, signal.SIGTERM)
    assert proc.wait(timeout=60) == 0
    assert json.loads(state.read_text())['node'] == 'plant_simulator'  # written at shutdown
    other = write_params(tmp_path / 'q.yaml', shared={'mesh': 50},
                         plant_simulator={'state_file': str(state)})
    proc = ros_process(node_argv('plant_simulator_node', other), name='node')
    assert proc.wait(timeout=60) == 2
    errors = [line for line in (tmp_path / 'node.log').read_text().splitlines()
              if 'ERROR' in line]
    assert len(errors) == 1 and 'bad parameter plant_simulator.state_file: refused' in \
        errors[0] and 'mesh 100' in errors[0], errors
