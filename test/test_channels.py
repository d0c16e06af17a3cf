"""Tests of per-channel models, shared density tables, bank state and the compiled kernels."""

import ctypes
import json
import os
import shutil
import subprocess
import sys

from helpers.compensator import NS, reference, send, start_compensator, T0_NS
from helpers.independent import brute_force
from helpers.parameters import set_params, write_params
import numpy as np
from preisach_ff.core import density, kernels
from preisach_ff.core.compensator import Compensator, CompensatorBank
from preisach_ff.core.plant import Plant, PlantBank
from preisach_ff.core.preisach import gaussian, PreisachModel, uniform
from preisach_ff.experiment import build, params_file, schema
import pytest
from rcl_interfaces.srv import GetParameters
import yaml

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
GAUSS = dict(mean=(0.2, -0.2), cov=[[0.15, 0.05], [0.05, 0.15]])

LAYOUT = """
/**:
  ros__parameters:
    channels: [x, 'y', z]
    mesh: 20
    mode: continuous
    y:
      mesh: 30
compensator:
  ros__parameters:
    density: gaussian
    gain: 6000.0
    x:
      density: w.npy
      gain: 8000.0
    z.method: explicit
    z.max_step: 1.0e-5
plant_simulator:
  ros__parameters:
    x:
      lag_time_constant: 0.001
"""


def test_per_channel_sections_override_the_node_values(tmp_path):
    np.save(tmp_path / 'w.npy', np.random.default_rng(1).random((20, 20)))
    (tmp_path / 'p.yaml').write_text(LAYOUT)
    params = params_file.load_config(tmp_path / 'p.yaml')
    comp = params['compensator']
    assert comp['x.density'] == str(tmp_path / 'w.npy')      # relative to the file
    x, y, z = (schema.channel_values(comp, name) for name in ('x', 'y', 'z'))
    assert (x['gain'], y['gain'], z['gain']) == (8000.0, 6000.0, 6000.0)
    assert (x['mesh'], y['mesh'], z['mesh']) == (20, 30, 20)
    assert (x['method'], z['method']) == ('implicit', 'explicit')
    assert not any('.' in key for key in x)
    bank = build.build_bank(comp)
    models = {name: c.model for name, c in bank.channels.items()}
    assert [c.gain for c in bank.channels.values()] == [8000.0, 6000.0, 6000.0]
    assert [m.n for m in models.values()] == [20, 30, 20]
    assert np.allclose(models['x'].weights, density.validate(np.load(tmp_path / 'w.npy')))
    assert models['z'].digest == PreisachModel(gaussian(20, (0.2, -0.2), [
        [0.15, 0.05], [0.05, 0.15]])).digest
    plants = build.build_plants(params['plant_simulator'])
    assert [p.lag_time_constant for p in plants.values()] == [0.001, 0.0, 0.0]
    assert plants['y'].model.n == 30          # the /** channel section reaches the plant too


@pytest.mark.parametrize('values, key, message', [
    ({'x.gain': 1}, 'compensator.x.gain', 'expected a double'),
    ({'q.gain': 1.0}, 'compensator.q.gain', "no channel 'q'"),
    ({'x.seed': 1}, 'compensator.x.seed', 'unknown parameter'),
    ({'x.input_range': [1.0, 0.0]}, 'compensator.x.input_range', 'min < max'),
    ({'x.density': 'gaussian', 'x.density_cov': [1.0, 2.0, 2.0, 1.0]},
     'compensator.x.density_cov', 'positive definite'),
    ({'x.mesh': 1001}, 'compensator.x.mesh', '<= 1000'),
])
def test_bad_per_channel_values_name_the_dotted_key(values, key, message):
    with pytest.raises(schema.ConfigError, match=message) as err:
        schema.validate('compensator', {'channels': ['x', 'y'], **values})
    assert str(err.value).startswith(key + ':')


def test_per_channel_build_errors_name_the_channel_key(tmp_path):
    values = schema.validate('compensator', {'channels': ['x', 'y'], 'mesh': 20,
                                             'y.method': 'explicit', 'y.max_step': 0.01})
    with pytest.raises(schema.ConfigError, match='unstable') as err:
        build.build_bank(values)
    assert str(err.value).startswith('compensator.y.max_step:')
    values = schema.validate('compensator', {'channels': ['x', 'y'], 'mesh': 20,
                                             'x.density': str(tmp_path / 'none.npy')})
    with pytest.raises(schema.ConfigError, match='none.npy') as err:
        build.build_bank(values)
    assert str(err.value).startswith('compensator.x.density:')


def test_channels_share_one_density_table():
    values = schema.validate('compensator', {'channels': [f'c{k}' for k in range(6)],
                                             'mesh': 40, 'density': 'gaussian',
                                             'c5.density': 'uniform'})
    bank = build.build_bank(values)
    models = [c.model for c in bank.channels.values()]
    table = models[0]._G
    assert all(m._G is table for m in models)            # one stacked array for the bank
    assert table.shape == (2, 41, 41) and not table.flags.writeable
    assert all(m.weights is models[0].weights for m in models[:5])
    assert len({m.digest for m in models}) == 2
    assert [m._info[m._k, 0] for m in models] == [0, 0, 0, 0, 0, 1]


def drive(bank_or_comps, t, r):
    """Commands of a bank, or of standalone compensators, over the samples (t, r)."""
    if isinstance(bank_or_comps, CompensatorBank):
        return np.array([bank_or_comps.update_array(tk, rk) for tk, rk in zip(t, r)])
    return np.array([[c.update(tk, rk[k]) for k, c in enumerate(bank_or_comps)]
                     for tk, rk in zip(t, r)])


def mixed_channels():
    """Compensators with other densities, meshes, modes, methods, gains and limits."""
    return [
        Compensator(PreisachModel(uniform(30), mode='continuous'), 6000.0, 'implicit'),
        Compensator(PreisachModel(gaussian(50, **GAUSS)), 3000.0, 'explicit', max_step=2e-5),
        Compensator(PreisachModel(gaussian(40, **GAUSS), mode='continuous',
                                  u_range=(0.0, 10.0), y_range=(-2.0, 2.0)),
                    50000.0, 'implicit', limits=(1.0, 9.0)),
        Compensator(PreisachModel(uniform(30), mode='continuous', initial='demagnetized'),
                    1.0, 'inverse'),
    ]


def test_bank_runs_every_channel_as_alone():
    """One compiled call over all channels gives each channel's own trajectory, exactly."""
    t = np.arange(600) * 1e-3
    r = 0.8 * np.sin(2 * np.pi * 3.0 * t)[:, None] * np.array([1.0, 0.9, 1.5, 0.7])
    alone = drive(mixed_channels(), t, r)
    bank = CompensatorBank({f'c{k}': c for k, c in enumerate(mixed_channels())})
    together = drive(bank, t, r)
    assert np.array_equal(together, alone)
    assert np.ptp(together, axis=0).min() > 0.1          # every channel moved


def test_bank_snapshot_restore_round_trip_and_mismatch():
    t = np.arange(400) * 1e-3
    r = 0.7 * np.sin(2 * np.pi * 2.0 * t)[:, None] * np.ones(4)
    bank = CompensatorBank({f'c{k}': c for k, c in enumerate(mixed_channels())})
    drive(bank, t[:200], r[:200])
    state = json.loads(json.dumps(bank.snapshot()))
    tail = drive(bank, t[200:], r[200:])
    other = CompensatorBank({f'c{k}': c for k, c in enumerate(mixed_channels())})
    other.restore(state)
    assert np.array_equal(drive(other, t[200:], r[200:]), tail)

    before = json.dumps(other.snapshot())
    renamed = dict(state, channels=['a', 'b', 'c', 'd'])
    with pytest.raises(ValueError, match='do not match the channels'):
        other.restore(renamed)
    for index, key, value, message in ((0, 'n', 31, 'mesh 31'), (1, 'mode', 'continuous',
                                                                 'mode'),
                                       (3, 'density_sha1', 'f' * 40, 'density sha1')):
        bad = json.loads(json.dumps(state))
        bad['states'][f'c{index}']['model'][key] = value
        with pytest.raises(ValueError, match=f"channel 'c{index}'.*{message}"):
            other.restore(bad)
    with pytest.raises(ValueError, match='not a CompensatorBank snapshot'):
        other.restore({'channels': []})
    assert json.dumps(other.snapshot()) == before         # a refused restore changes nothing


def test_plant_bank_steps_and_restores_like_single_plants():
    def plants():
        return [Plant(PreisachModel(uniform(30), mode='continuous'), 0.002, 0.01, seed=3),
                Plant(PreisachModel(gaussian(20, **GAUSS)), 0.0, 0.0)]
    t = np.arange(300) * 1e-3
    u = 0.9 * np.sin(2 * np.pi * 4.0 * t)[:, None] * np.array([1.0, -1.0])
    single = plants()
    alone = np.array([[p.step(tk, uk[k]) for k, p in enumerate(single)]
                      for tk, uk in zip(t, u)])
    bank = PlantBank({'a': plants()[0], 'b': plants()[1]})
    together = np.array([bank.step(tk, uk) for tk, uk in zip(t[:150], u[:150])])
    state = json.loads(json.dumps(bank.snapshot()))
    rest = [bank.step(tk, uk) for tk, uk in zip(t[150:], u[150:])]
    assert np.array_equal(np.vstack([together, rest]), alone)
    again = PlantBank({'a': plants()[0], 'b': plants()[1]})
    again.restore(state)
    assert np.array_equal([again.step(tk, uk) for tk, uk in zip(t[150:], u[150:])], rest)
    state['states']['b']['model']['density_sha1'] = '0' * 40
    with pytest.raises(ValueError, match="channel 'b'.*density sha1"):
        again.restore(state)
    with pytest.raises(ValueError, match='2 channels'):
        again.step(1.0, [0.1])


@pytest.mark.parametrize('n', [3, 20])
def test_discrete_memory_is_bounded_by_the_mesh(n):
    """Decaying and random oscillations: at most n + 2 reversal points, still exact."""
    rng = np.random.default_rng(n)
    decay = np.cos(np.pi * np.arange(3000)) * np.linspace(0.95, 0.0, 3000)
    walk = np.clip(np.cumsum(rng.normal(0.0, 0.05, 3000)), -0.99, 0.99)
    for seq in (decay, walk, rng.choice(density.centers(n), 3000)):
        model = PreisachModel(density.validate(rng.random((n, n))))
        depth = []
        out = []
        for u in seq:
            out.append(model.step(u))
            depth.append(len(model.reversals))
        assert max(depth) <= n + 2
        assert np.max(np.abs(np.array(out) - brute_force(model.weights, seq))) <= 1e-12


def test_continuous_memory_is_capped_and_stays_continuous():
    model = PreisachModel(uniform(4), mode='continuous')
    seq = np.cos(np.pi * np.arange(400)) * np.linspace(0.9, 0.001, 400)   # 400 nested loops
    y = model.run(seq)
    assert len(model.reversals) == 4 + kernels.EXTRA_DEPTH
    steps = np.abs(np.diff(y)) <= model.max_slope() * np.abs(np.diff(seq)) * (1 + 1e-9) + 1e-15
    assert steps.all()


def _tree(root):
    """Return ``{path: (size, mtime_ns)}`` of everything under ``root``."""
    out = {}
    for path, dirs, files in os.walk(root):
        for name in dirs + files:
            st = os.lstat(os.path.join(path, name))
            out[os.path.join(path, name)] = (st.st_size, st.st_mtime_ns)
    return out


def _drop_dac_override():
    """
    Take CAP_DAC_OVERRIDE and CAP_DAC_READ_SEARCH out of the bounding set (a preexec_fn).

    Root keeps its uid but, after the exec, not the capabilities that let it
    write where the permissions say no (PR_CAPBSET_DROP = 24, capabilities 1 and 2).
    """
    libc = ctypes.CDLL(None, use_errno=True)
    for cap in (1, 2):
        if libc.prctl(24, cap, 0, 0, 0) != 0:
            raise OSError(ctypes.get_errno(), f'prctl(PR_CAPBSET_DROP, {cap}) failed')


def _read_only_runners(site):
    """
    Return ``{how: (argv prefix, preexec_fn)}``: the ways to run with ``site`` read-only here.

    The files' permissions say read-only; root ignores them, so as root: a child
    without the DAC override capabilities (always possible: dropping needs only
    CAP_SETPCAP) and, where the kernel allows a mount namespace (``unshare -m``), a
    read-only bind mount as well.
    """
    for path, dirs, files in os.walk(site):
        for name in dirs + files:
            os.chmod(os.path.join(path, name), 0o555 if name in dirs else 0o444)
    os.chmod(site, 0o555)
    if os.getuid() != 0:
        return {'permissions': ([], None)}
    runners = {'root without DAC override': ([], _drop_dac_override)}
    unshare = shutil.which('unshare')
    mount = f'mount --bind -o ro {site} {site}'
    if unshare and subprocess.run([unshare, '-m', 'sh', '-c', f'{mount} && ! touch {site}/p'],
                                  capture_output=True).returncode == 0:
        runners['read-only bind mount'] = ([unshare, '-m', 'sh', '-c',
                                            f'{mount} && exec "$0" "$@"'], None)
    return runners


@pytest.mark.slow
def test_read_only_install_compiles_into_ros_home(tmp_path):
    """
    A read-only package directory (colcon install space): the cache goes to ROS_HOME.

    Run every way this machine can make the package read-only (as root, CI's case,
    at least one always works); the package's tree is the same afterwards.
    """
    site = tmp_path / 'site'
    shutil.copytree(os.path.join(REPO, 'preisach_ff'), site / 'preisach_ff',
                    ignore=shutil.ignore_patterns('__pycache__'))
    runners = _read_only_runners(site)
    before = _tree(site)
    script = ('import os\n'
              'from preisach_ff.core import kernels\n'
              'from preisach_ff.core.preisach import PreisachModel, uniform\n'
              'assert not os.access(os.path.dirname(kernels.__file__), os.W_OK)\n'
              'print(kernels.CACHE_DIR)\n'
              'print(PreisachModel(uniform(10)).run([0.5, -0.2]).tolist())\n'
              "assert 'NUMBA_CACHE_DIR' not in os.environ  # the environment is left alone\n")
    want = brute_force(uniform(10), [0.5, -0.2]).tolist()
    ros_home = tmp_path / 'ros_home'
    env = dict(os.environ, PYTHONPATH=str(site), ROS_HOME=str(ros_home))
    env.pop('NUMBA_CACHE_DIR', None)
    # the first run compiles into ROS_HOME, every later one loads from there
    runs = [next(iter(runners.items()))] + list(runners.items())
    try:
        for how, (argv, preexec) in runs:
            proc = subprocess.run(argv + [sys.executable, '-c', script], env=env,
                                  cwd=tmp_path, capture_output=True, text=True,
                                  timeout=300, preexec_fn=preexec)
            assert proc.returncode == 0, (how, proc.stderr)
            cache_dir, outputs = proc.stdout.splitlines()[-2:]
            assert cache_dir == str(ros_home / 'numba_cache'), how
            assert json.loads(outputs) == pytest.approx(want, abs=1e-12), how
            cached = [f for _, _, files in os.walk(cache_dir) for f in files
                      if f.endswith('.nbi')]
            assert cached, f'no kernel was cached ({how})'
        assert _tree(site) == before      # nothing was written into the package
    finally:
        for path, dirs, _ in os.walk(site):   # let pytest remove it
            os.chmod(path, 0o755)


@pytest.mark.ros
def test_node_per_channel_parameters_and_live_change(harness, ros_process, tmp_path):  # noqa: F811
    """
    Per-channel models from the file; ``x.gain`` is a parameter, set live, checked.

    A plumbing test: the node's commands are those of the core bank built from the
    same file (whose numbers the core tests check), bit for bit.
    """
    params = write_params(tmp_path / 'p.yaml', shared={'channels': ['x', 'z']},
                          compensator={'x': {'gain': 8000.0}, 'z': {'density': 'uniform'}})
    with open(params) as f:
        assert yaml.safe_load(f)['compensator']['ros__parameters']['x'] == {'gain': 8000.0}
    _, pub, commands, _ = start_compensator(harness, ros_process, params, tmp_path)
    got = harness.call(GetParameters, '/compensator/get_parameters',
                       GetParameters.Request(names=['x.gain', 'gain', 'z.density']))
    assert [v.double_value for v in got.values[:2]] == [8000.0, 6000.0]
    assert got.values[2].string_value == 'uniform'
    bank = build.build_bank(params_file.load_config(params)['compensator'])
    r = [(0.3 * k, -0.2 * k) for k in range(6)]
    msgs = [reference(['x', 'z'], rk, T0_NS + k * NS // 1000) for k, rk in enumerate(r)]
    send(harness, pub, msgs, commands, len(msgs))

    def t(k):                  # the node's time: (stamp_ns - first stamp_ns) * 1e-9
        return (k * NS // 1000) * 1e-9
    want = [bank.update(t(k), {'x': rk[0], 'z': rk[1]}) for k, rk in enumerate(r)]
    assert np.array_equal([list(c.data) for c in commands], want)

    (bad,) = set_params(harness, ('x.gain', -1.0))
    assert not bad.successful and 'x.gain' in bad.reason
    (ok,) = set_params(harness, ('x.gain', 2000.0))
    assert ok.successful, ok.reason
    bank.channels['x'].configure(gain=2000.0)
    more = [reference(['x', 'z'], (0.5, 0.4), T0_NS + (6 + k) * NS // 1000) for k in range(3)]
    send(harness, pub, more, commands, len(msgs) + len(more))
    want = [bank.update(t(6 + k), {'x': 0.5, 'z': 0.4}) for k in range(3)]
    assert np.array_equal([list(c.data) for c in commands[-3:]], want)
