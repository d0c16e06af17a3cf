"""
The online identifier's recursive estimate and its channels (issue 32), offline.

Oracles: the models as the nodes run them (``PreisachModel``, the compiled kernels,
not the identification's design rows) on the same commands; the prior's own cell
weights; the files read back with ``yaml`` and ``os.stat``.  The multi-channel run
is ``preisach-ff simulate``'s loop (deterministic): a channel that drifts and two that
do not, one sharing the reference.
"""

import json
import os
import signal
import stat
import subprocess
import sys
import time

import numpy as np
from preisach_ff.core import density
from preisach_ff.core.identification import Prior, recursive
from preisach_ff.core.preisach import PreisachModel
from preisach_ff.experiment import online_identifier, params_file, schema, simulation
import pytest
import yaml

MESH = 12
TRUTH = density.gaussian(60, (0.3, -0.1), ((0.06, 0.02), (0.02, 0.08)))
PRIOR = density.gaussian(MESH, (0.1, -0.3), ((0.2, 0.05), (0.05, 0.2)))
CONFIG = os.path.join(os.path.dirname(__file__), '..', 'config')


def _path(t, lo=-0.95, hi=0.95):
    """Return a modulated two-tone between ``lo`` and ``hi``: many nested reversals."""
    s = 0.6 * np.sin(2 * np.pi * 0.5 * t) + 0.4 * np.sin(2 * np.pi * 1.7 * t + 0.3)
    return lo + (hi - lo) * (0.5 + 0.5 * s * (0.6 + 0.4 * np.cos(0.37 * t)))


def _truth_output(u, weights=TRUTH, reversible=(0.1,)):
    model = PreisachModel(weights, mode='continuous', reversible=list(reversible))
    model.reset('negative')
    return model.run(u)


def _prior(weights=PRIOR, reversible=(0.1,)):
    return Prior(weights, np.array(reversible), MESH, 'continuous', (-1.0, 1.0), (-1.0, 1.0))


def _fold(est, t, u, y, block=2.0):
    for a in np.arange(t[0], t[-1], block):
        m = (t >= a) & (t < a + block)
        est.fold(t[m], u[m], y[m])


def test_walk_prefix_puts_a_model_into_the_memory_of_the_path():
    """A model driven by the prefix, then the rest, answers as driven by the whole path."""
    t = np.arange(0.0, 6.0, 1e-3)
    x = _path(t)
    k = 3217
    prefix = recursive.walk(recursive.initial_memory('negative'), x[:k])
    whole = _truth_output(x)[k:]
    model = PreisachModel(TRUTH, mode='continuous', reversible=[0.1])
    model.reset('negative')
    resumed = model.run(np.r_[prefix, x[k:]])[len(prefix):]
    np.testing.assert_allclose(resumed, whole, atol=1e-12)


def test_recursive_estimate_learns_the_truth_from_blocks():
    """Folded block by block, the estimate predicts new commands as the truth does."""
    t = np.arange(0.0, 40.0, 2e-3)
    u = _path(t)
    y = _truth_output(u)
    est = recursive.RecursiveEstimate(_prior(), forgetting_time=100.0)
    _fold(est, t, u, y)
    assert est.samples == len(t)
    t2 = np.arange(40.0, 50.0, 2e-3)
    u2 = _path(t2 + 3.3)
    y2 = _truth_output(np.r_[u, u2])[len(u):]
    prior_err = np.max(np.abs(recursive.predict(_prior(), est.memory, u2) - y2))
    errs = [np.max(np.abs(recursive.predict(model, est.memory, u2) - y2))
            for _, model in est.candidates()]
    # the best a twentieth of the prior's; the smoothest (made for cells few memory states
    # inform) gives up some accuracy where every cell is informed
    assert min(errs) < 0.05 * prior_err, (errs, prior_err)
    assert max(errs) < 0.15 * prior_err, (errs, prior_err)


def test_cells_never_informed_keep_the_prior():
    """Commands below 0 never switch a relay with alpha > 0: those cells stay the prior's."""
    t = np.arange(0.0, 30.0, 2e-3)
    u = _path(t, -1.0, -0.05)
    y = _truth_output(u)
    est = recursive.RecursiveEstimate(_prior(), forgetting_time=100.0)
    _fold(est, t, u, y)
    _, model = est.candidates()[-1]
    c = density.centers(MESH)
    up = np.tril(np.ones((MESH, MESH), bool)) & (c[:, None] > 0.1)

    def cells(m):                   # weights in output units (the hysteresis part)
        share = 1.0 - (0.0 if m.reversible is None else float(np.sum(m.reversible)))
        return m.weights * share * (m.output_range[1] - m.output_range[0])
    np.testing.assert_allclose(cells(model)[up], cells(_prior())[up], rtol=0.05, atol=2e-4)
    assert np.max(np.abs(cells(model) - cells(_prior()))[~up]) > 1e-3   # the rest learned


def test_cells_informed_long_ago_go_to_the_running_model_not_to_zero():
    """After long data elsewhere, cells only old data informed are the anchor's, not zero."""
    t = np.arange(0.0, 20.0, 2e-3)
    u_high = _path(t, -0.2, 0.95)
    y_high = _truth_output(u_high)
    est = recursive.RecursiveEstimate(_prior(), forgetting_time=2.0)
    _fold(est, t, u_high, y_high)
    _, learned = est.candidates()[-1]
    est.anchor(learned)                 # swapped in: the running model now
    t2 = np.arange(20.0, 80.0, 2e-3)
    u_low = _path(t2, -0.95, -0.3)
    y_low = _truth_output(np.r_[u_high, u_low])[len(u_high):]
    _fold(est, t2, u_low, y_low)
    _, model = est.candidates()[-1]
    c = density.centers(MESH)
    old = np.tril(np.ones((MESH, MESH), bool)) & (c[None, :] > -0.1)  # beta above the low run
    assert np.all(model.weights[old] > 0.5 * learned.weights[old] - 1e-4)
    np.testing.assert_allclose(model.weights[old], learned.weights[old], rtol=0.2, atol=1e-3)


def test_a_change_discounts_the_samples_before():
    """Two blocks in a row of another actuator: the fold says so, the samples before weigh less."""
    t = np.arange(0.0, 24.0, 2e-3)
    u = _path(t)
    y = _truth_output(u)
    est = recursive.RecursiveEstimate(_prior(), forgetting_time=1000.0)
    assert not est.fold(t[:5000], u[:5000], y[:5000], 1e-3)
    assert est.normal.count == 5000
    # one block missed: perhaps new ground, folded as usual
    assert not est.fold(t[5000:8000], u[5000:8000], y[5000:8000], 0.5)
    assert est.changes == 0
    decay = np.exp(-(t[7999] - t[4999]) / 1000.0)
    assert est.normal.count == pytest.approx(5000 * decay + 3000, rel=1e-9)
    seen = est.normal.count
    # the next one missed too: a change from the first missed block on
    assert est.fold(t[8000:], u[8000:], y[8000:], 0.4)
    assert est.changes == 1 and est.change_t == t[5000]
    assert est.normal.count == pytest.approx(seen * (1e-3 / 0.4) ** 8 * np.exp(
        -(t[-1] - t[7999]) / 1000.0) + (len(t) - 8000), rel=1e-9)


def test_one_missed_block_is_not_a_change():
    """A block missed and the next one fitted: new ground, not a change; nothing discounted."""
    t = np.arange(0.0, 12.0, 2e-3)
    u = _path(t)
    y = _truth_output(u)
    est = recursive.RecursiveEstimate(_prior(), forgetting_time=1e9)
    for k, residual in enumerate((1e-3, 0.5, 1e-3)):
        assert not est.fold(t[2000 * k:2000 * (k + 1)], u[2000 * k:2000 * (k + 1)],
                            y[2000 * k:2000 * (k + 1)], residual)
    assert est.changes == 0 and est.normal.count == pytest.approx(6000, rel=1e-6)


def test_rougher_flags_a_model_without_slope_after_reversals():
    """A candidate without reversible part or diagonal cells is rougher than one with."""
    t = np.arange(0.0, 10.0, 1e-3)
    u = _path(t)
    running = _truth_output(u)
    hollow = density.gaussian(MESH, (0.6, -0.6), ((0.02, 0.0), (0.0, 0.02)))
    flat = _truth_output(u, hollow, (0.0,))
    rough, ratio = recursive.rougher(u, running, flat, running, 0.2)
    assert rough and ratio < recursive.ROUGH_RATIO
    same, ratio = recursive.rougher(u, running, running, running, 0.2)
    assert not same and ratio == pytest.approx(1.0)


def _three_channels(tmp_path, duration=70.0):
    """Return the parameters of a 3-channel drift run: b drifts at 15 s, a and c do not."""
    after = tmp_path / 'after.npy'
    np.save(after, density.gaussian(60, (0.35, -0.05), ((0.08, 0.02), (0.02, 0.1))))
    text = f"""
/**:
  ros__parameters:
    channels: [a, b, c]
    density: gaussian
    density_mean: [0.2, -0.2]
    density_cov: [0.15, 0.05, 0.05, 0.15]
    reversible: [0.1]
compensator:
  ros__parameters: {{mesh: 16, mode: continuous, gain: 6000.0, method: implicit,
                    command_limits: [-1.0, 1.0]}}
plant_simulator:
  ros__parameters: {{mesh: 200, mode: discrete, change_at: 15.0,
                    b.density_after: {after}, b.reversible_after: [0.2]}}
reference_generator:
  ros__parameters: {{signal: chirp, rate: 1000.0, duration: {duration}, amplitude: 0.9,
                    f0: 0.3, f1: 0.6, start_delay: 1.0}}
online_identifier:
  ros__parameters: {{out_dir: {tmp_path / 'identifier'}, period: 4.0, window: 12.0}}
"""
    return params_file.load_text(text, str(tmp_path))


@pytest.fixture(scope='module')
def three(tmp_path_factory):
    tmp = tmp_path_factory.mktemp('three')
    params = _three_channels(tmp)
    return simulation.simulate(params), params, tmp


def test_every_channel_followed_each_swap_one_channel(three):
    """Only the drifting channel is swapped; each announcement changes one channel only."""
    run, params, tmp = three
    report = json.loads((tmp / 'identifier' / 'report.json').read_text())
    assert set(report['channels']) == {'a', 'b', 'c'}
    assert all(report['channels'][c]['refits'] >= 10 for c in 'abc')
    assert report['channels']['b']['swaps'] >= 1
    # a and c do not drift: at most one swap per 10 minutes (the prior's mesh-16 fit of
    # the plant's mesh-200 relays may be improved on once)
    assert report['channels']['a']['swaps'] <= 1 and report['channels']['c']['swaps'] <= 1
    # ... and only once the estimate's record out of sample covers the forgetting time
    forgetting = params['online_identifier']['forgetting_time']
    assert all(r['t'] >= 0.95 * forgetting for r in report['refits']
               if r['swap'] and r['channel'] in 'ac')
    digests = [{c: v['digest'] for c, v in json.loads(m)['channels'].items()}
               for m in run.models]
    for old, new in zip(digests, digests[1:]):
        assert sum(old[c] != new[c] for c in 'abc') == 1
    assert len(run.models) - 1 == report['swaps']
    # every refit is a line of its channel's file
    for c in 'abc':
        lines = (tmp / 'identifier' / 'refits' / f'{c}.jsonl').read_text().splitlines()
        assert len(lines) == report['channels'][c]['refits']
        assert {json.loads(x)['channel'] for x in lines} == {c}


def test_drifting_channel_recovers_others_do_not_get_worse(three):
    """The error of b after the change comes down to the truth's order; a's and c's stay."""
    run, params, tmp = three
    off = simulation.simulate({k: v for k, v in params.items() if k != 'online_identifier'})
    late = run.t >= 45.0
    for k, c in enumerate(run.channels):
        on_err = np.max(np.abs(run.r[late, k] - run.y[late, k]))
        off_err = np.max(np.abs(off.r[late, k] - off.y[late, k]))
        if c == 'b':
            assert on_err < off_err / 3.0
        else:
            assert on_err <= off_err + 5e-4


def test_a_model_stale_from_the_start_is_replaced_not_refined(tmp_path):
    """
    A change before the estimate knows its usual residual: swapped within the run.

    The running model misses by more than ``warn_error`` of the output range, so its
    swaps are no refinements (a refinement waits for a record over the forgetting time).
    """
    params = _three_channels(tmp_path, duration=30.0)
    params['plant_simulator'] = schema.validate('plant_simulator', dict(
        params['plant_simulator'], change_at=2.0))
    params['online_identifier'] = dict(params['online_identifier'], channels=['b'])
    simulation.simulate(params)
    report = json.loads((tmp_path / 'identifier' / 'report.json').read_text())
    assert params['online_identifier']['forgetting_time'] > 30.0
    assert report['channels']['b']['swaps'] >= 1, report['channels']['b']


def test_candidate_files_mode_and_loadable_alone(three):
    """Candidates are 0644 like identify's files and load as parameters files of their own."""
    run, params, tmp = three
    report = json.loads((tmp / 'identifier' / 'report.json').read_text())
    swapped = [r for r in report['refits'] if r['swap']]
    assert swapped
    mask = os.umask(0)
    os.umask(mask)
    for r in swapped:
        for path in (r['files']['yaml'], r['files']['density']):
            assert stat.S_IMODE(os.stat(path).st_mode) == 0o666 & ~mask
        with open(r['files']['yaml']) as f:
            doc = yaml.safe_load(f)['compensator']['ros__parameters']
        assert doc['channels'] == ['a', 'b', 'c']
        assert f'{r["channel"]}.density' in doc
        loaded = params_file.load_config(r['files']['yaml'])['compensator']
        assert schema.channel_values(loaded, r['channel'])['density'] == \
            r['files']['density']
    assert stat.S_IMODE(os.stat(tmp / 'identifier' / 'report.json').st_mode) == \
        0o666 & ~mask


def test_channels_list_and_unknown_channel(tmp_path):
    """``channels`` names those followed; an unknown one is refused naming it."""
    params = _three_channels(tmp_path)
    values = dict(params['online_identifier'], channels=['c', 'a'])
    ident = online_identifier.OnlineIdentifier(values, params['compensator'], 1000.0)
    assert ident.channels == ['c', 'a'] and ident.columns == [2, 0]
    with pytest.raises(schema.ConfigError, match="'z'"):
        online_identifier.OnlineIdentifier(dict(values, channels=['z']),
                                           params['compensator'], 1000.0)


def test_priority_never_refitted_then_grown_most(tmp_path):
    """Due channels: never refitted first, then grown beyond the margin, then as they fell due."""
    params = _three_channels(tmp_path)
    ident = online_identifier.OnlineIdentifier(params['online_identifier'],
                                               params['compensator'], 1000.0)
    t = np.arange(0.0, 5.0, 1e-3)
    due = ident.add(t, np.zeros((len(t), 3)), np.zeros((len(t), 3)))
    assert due == ['a', 'b', 'c']
    for name, (refits, running, base) in {'a': (3, 0.02, 0.01), 'c': (2, 0.09, 0.01)}.items():
        s = ident.states[name]
        s.refits, s.running_error, s.baseline = refits, running, base
    assert ident.priority() == ['b', 'c', 'a']
    # grown within the margin (0.25: 1/0.75): noise, the order in which they fell due
    for name, (refits, running, due_at) in {'a': (3, 0.012, 7.0), 'b': (1, 0.01, 5.0),
                                            'c': (2, 0.011, 6.0)}.items():
        s = ident.states[name]
        s.refits, s.running_error, s.baseline = refits, running, 0.01
        ident._next[name] = due_at
    t = np.arange(5.0, 8.0, 1e-3)
    ident.add(t, np.zeros((len(t), 3)), np.zeros((len(t), 3)))
    assert ident.priority() == ['b', 'c', 'a']
    ident.states['a'].running_error = 0.014         # grown by more than the margin: first
    assert ident.priority() == ['a', 'b', 'c']


def test_decimated_samples_keep_the_memory_of_the_path():
    """
    Every 25th sample kept of a 3 Hz sine: the running model still predicts its outputs.

    The outputs are the running model's own (its ``PreisachModel`` run on every
    sample of the path), so its error on the kept samples is zero when the memory
    walked is the path's (walked on the kept samples alone, the sine's reversals
    missed, it was 2.0e-2).  A refit's first fold is judged in ``running_error``.
    """
    from preisach_ff.experiment import build
    comp = schema.validate('compensator', {'channels': ['a'], 'mesh': 20, 'mode': 'continuous',
                                           'density_mean': [0.2, -0.2], 'reversible': [0.1]})
    values = schema.validate('online_identifier', {'sample_rate': 40.0, 'period': 5.0})
    ident = online_identifier.OnlineIdentifier(values, comp, 1000.0)
    assert ident.decimation == 25
    t = np.arange(0.0, 10.0, 1e-3)
    u = 0.9 * np.sin(2 * np.pi * 3.0 * t + 0.3)
    y = build.build_model(schema.channel_values(comp, 'a'), None).run(u)
    for k in range(0, len(t), 173):       # batches that split the decimation's intervals
        ident.add(t[k:k + 173], u[k:k + 173, None], y[k:k + 173, None])
    state, refit = online_identifier.refit_channel(*ident.prepare('a'))
    assert refit.samples == len(t[::25])
    assert refit.running_error < 1e-9, refit.note
    # the estimate's memory is the path's too: after the fold, the model's output from it
    # continues the path's
    more = 0.9 * np.sin(2 * np.pi * 3.0 * np.arange(10.0, 10.5, 1e-3) + 0.3)
    running = online_identifier._running(comp, 'a')[0]
    whole = build.build_model(schema.channel_values(comp, 'a'), None).run(np.r_[u, more])
    assert np.allclose(recursive.predict(running, state.estimate.memory, more),
                       whole[len(u):], atol=1e-9)


def test_mirror_sized_identifier_bounds_mesh_and_rate():
    """468 channels: the estimates' mesh and the samples kept stay within the bounds."""
    params = params_file.load_config(os.path.join(CONFIG, 'deformable_mirror.yaml'))
    values = schema.validate('online_identifier', {})
    ident = online_identifier.OnlineIdentifier(values, params['compensator'], 1000.0)
    assert len(ident.channels) == 468
    m = ident.values['_mesh']
    assert 468 * 8 * (m * (m + 1) // 2 + m) ** 2 <= online_identifier.MEMORY_BYTES
    assert 468 * 1000.0 / ident.decimation <= online_identifier.SAMPLES_PER_S * 1.05


@pytest.mark.ros
@pytest.mark.parametrize('config, mesh', [('multi_axis.yaml', 40),
                                          ('deformable_mirror.yaml', 21)])
def test_shared_mesh_is_not_the_estimates(ros_env, tmp_path, config, mesh):
    """
    A ``/**`` section's ``mesh`` (the compensator's and the plant's) is not the estimates'.

    The node reads the shipped file through rcl, which gives ``/**`` to every node
    (400 at multi_axis, 100 at the mirror): it starts, and its estimates are on the
    bounded mesh (the running model's but at most 40; the mirror's 468 channels within
    the memory bound: 21), whatever the shared ``mesh``.
    """
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    from std_msgs.msg import String
    from preisach_ff.experiment import build, contract
    from preisach_ff.ros.online_identifier_node import OnlineIdentifierNode
    path = os.path.join(CONFIG, config)
    shared = yaml.safe_load(open(path))['/**']['ros__parameters']
    assert shared['mesh'] > online_identifier.ESTIMATE_MESH    # what the test is about
    own = tmp_path / 'identifier.yaml'
    own.write_text(f'online_identifier:\n  ros__parameters:\n    out_dir: {tmp_path}/id\n')
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=int(ros_env['ROS_DOMAIN_ID']),
               signal_handler_options=SignalHandlerOptions.NO,
               args=['--ros-args', '--params-file', path, '--params-file', str(own)])
    try:
        node = OnlineIdentifierNode(context=context)
        try:
            comp = params_file.load_config(path)['compensator']
            names = comp['channels']
            node._on_model(String(data=contract.model_event(0, None, {
                name: dict(build.model_values(comp, name), digest='x') for name in names})))
            assert node.identifier.channels == names
            assert node.identifier.values['_mesh'] == mesh
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


def test_a_given_estimate_mesh_beyond_the_memory_bound_is_refused():
    """``estimate_mesh`` given: taken within the memory bound, refused beyond it with its size."""
    comp = schema.validate('compensator', {'channels': [f'c{k}' for k in range(10)],
                                           'mesh': 60})
    values = schema.validate('online_identifier', {'estimate_mesh': 30})
    assert online_identifier.OnlineIdentifier(values, comp, 1000.0).values['_mesh'] == 30
    assert online_identifier.OnlineIdentifier(
        schema.validate('online_identifier', {}), comp, 1000.0).values['_mesh'] == 40
    values = schema.validate('online_identifier', {'estimate_mesh': 60})  # 10 x 27 MB
    with pytest.raises(schema.ConfigError, match='estimate_mesh.*273 MB'):
        online_identifier.OnlineIdentifier(values, comp, 1000.0)


@pytest.mark.ros
def test_node_status_warns_above_warn_error(context, tmp_path):
    """The node's status: OK at a small running error, WARN above ``warn_error``."""
    from rclpy.parameter import Parameter
    from std_msgs.msg import String
    from preisach_ff.experiment import build, contract
    from preisach_ff.ros.online_identifier_node import OnlineIdentifierNode
    comp = schema.validate('compensator', {'channels': ['a', 'b'], 'mesh': 10})
    announcement = contract.model_event(0, None, {
        name: dict(build.model_values(comp, name), digest='x') for name in ('a', 'b')})
    node = OnlineIdentifierNode(context=context, parameter_overrides=[
        Parameter('out_dir', value=str(tmp_path / 'identifier')),
        Parameter('warn_error', value=0.1)])
    try:
        node._on_model(String(data=announcement))
        assert node.identifier.channels == ['a', 'b']
        state = node.identifier.states['b']
        state.running_error = 0.15       # output range [-1, 1]: 0.075 of it
        _, values, warn = node._report()
        assert not warn and values['worst_channel'] == 'b'
        assert values['b.running_error'] == pytest.approx(0.15)
        state.running_error = 0.46
        message, values, warn = node._report()
        assert warn and 'warn_error' in message and values['running_error'] == 0.46
    finally:
        node.destroy_node()


# A node's process with the identifier's worker pool: prints the worker's pid, then waits.
_POOL_OWNER = '''
import os, time
from preisach_ff.ros.online_identifier_node import worker_pool
pool = worker_pool(1, 19)
print(pool.submit(os.getpid).result(), flush=True)
time.sleep(120)
'''


def _alive(pid):
    try:
        with open(f'/proc/{pid}/stat') as f:
            return f.read().rsplit(')', 1)[-1].split()[0] != 'Z'
    except OSError:
        return False


@pytest.mark.ros
def test_refit_worker_ends_when_its_node_is_killed():
    """SIGKILL to the node's process: its refit worker gets the parent-death signal and ends."""
    owner = subprocess.Popen([sys.executable, '-c', _POOL_OWNER], stdout=subprocess.PIPE,
                             text=True, start_new_session=True)
    try:
        worker = int(owner.stdout.readline())
        assert _alive(worker) and worker != owner.pid
        os.kill(owner.pid, signal.SIGKILL)
        owner.wait(timeout=30)
        deadline = time.monotonic() + 30.0
        while _alive(worker) and time.monotonic() < deadline:
            time.sleep(0.01)
        assert not _alive(worker), 'the refit worker outlived its node'
    finally:
        if owner.poll() is None:
            owner.kill()
