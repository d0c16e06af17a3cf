"""
``preisach-ff identify --jobs``: the channels of one record fitted on several processes.

Oracles: ``--jobs 1`` (the files of several processes are byte for byte its
files; ``metrics.json`` also, once the fit's own ``wall_time_s`` is dropped),
and the true densities of the synthetic actuators the record was made of
(noise-free FORCs whose reversal corners lie on the fitted mesh: the fit is
exact).  That the work ran on several processes is counted, not timed: each
task of :func:`preisach_ff.app.parallel.map_channels` waits until as many
workers as jobs have announced themselves.
"""

import json
import os
import shutil
import time

import numpy as np
from preisach_ff.app import cli, parallel
from preisach_ff.core import density, signals
from preisach_ff.core.preisach import PreisachModel
from preisach_ff.io.recording import McapWriter
import pytest

NAMES = ('base', 'middle', 'tip')
MESH = 8


def _actuators():
    """Return ``{name: (weights, u, y)}``: three actuators of their own, FORC-driven."""
    out = {}
    forc = signals.Forc(levels=MESH, amplitude=1.0, ramp_rate=1.0 / (MESH * 12e-3))
    u = forc(np.arange(int(round(forc.duration / 1e-3)) + 1) * 1e-3)
    for k, name in enumerate(NAMES):
        w = density.validate(np.random.default_rng(k).random((MESH, MESH)) + 0.2)
        y = PreisachModel(w, mode='continuous', y_range=(-1.0 + k, 1.0 + 2 * k)).run(u)
        out[name] = (w, u, y)
    return out


def _write_record(path, actuators):
    """Write one multi-channel record: commands and outputs of every channel per sample."""
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray
    u = np.column_stack([actuators[n][1] for n in NAMES])
    y = np.column_stack([actuators[n][2] for n in NAMES])
    with McapWriter(str(path)) as rec:
        rec.add_channel('/commands', 'std_msgs/msg/Float64MultiArray')
        rec.add_channel('/output', 'sensor_msgs/msg/JointState')
        for k, (uk, yk) in enumerate(zip(u.tolist(), y.tolist())):
            rec.write('/commands', serialize_message(Float64MultiArray(data=uk)), k * 10**6)
            rec.write('/output', serialize_message(JointState(name=list(NAMES), position=yk)),
                      k * 10**6)
    return str(path)


def _metrics(path):
    with open(path) as f:
        doc = json.load(f)
    for m in ([doc] if 'channels' not in doc else doc['channels'].values()):
        m.pop('wall_time_s')
    return doc


def _files(root):
    return sorted(os.path.relpath(os.path.join(b, n), root)
                  for b, _, names in os.walk(root) for n in names)


@pytest.mark.slow
def test_several_jobs_write_the_files_of_one_and_fit_the_true_densities(tmp_path, capsys):
    actuators = _actuators()
    record = _write_record(tmp_path / 'run.mcap', actuators)
    out = tmp_path / 'out'
    kept = {}
    for jobs in (1, 2):    # into the same --out: the files name their own paths
        assert cli.main(['identify', record, '--out', str(out), '--mesh', str(MESH),
                         '--holdout', '0', '--jobs', str(jobs)]) == 0
        printed = capsys.readouterr().out
        kept[jobs] = tmp_path / f'jobs{jobs}'
        shutil.move(str(out), kept[jobs])
        # the channels' lines in channel order
        first = [printed.index(f'{name}: mesh {MESH}') for name in NAMES]
        assert first == sorted(first), printed
    one, two = kept[1], kept[2]
    names = _files(one)
    assert names == _files(two)
    assert {f'{n}/{f}' for n in NAMES for f in ('density.npy', 'metrics.json', 'density.png',
                                                'validation.png', 'loops.png')} < set(names)
    for name in names:
        if name.endswith('metrics.json'):
            assert _metrics(one / name) == _metrics(two / name), name
        else:
            assert (one / name).read_bytes() == (two / name).read_bytes(), name
    for name, (w, _, _) in actuators.items():
        fitted = np.load(two / name / 'density.npy')
        assert np.max(np.abs(fitted - w)) < 1e-5, name


def test_a_channel_that_fails_on_a_worker_is_named(tmp_path, capsys):
    actuators = _actuators()
    w, u, y = actuators['middle']
    actuators['middle'] = (w, np.linspace(-1.0, 1.0, len(u)), y)      # never reverses
    record = _write_record(tmp_path / 'run.mcap', actuators)
    assert cli.main(['identify', record, '--out', str(tmp_path / 'out'), '--mesh', str(MESH),
                     '--jobs', '2', '--no-figures']) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith('preisach-ff identify: middle: '), err
    assert 'never reverses' in err[-1] and not any('never reverses' in e for e in err[:-1])
    assert not (tmp_path / 'out' / 'identified.yaml').exists()


@pytest.mark.parametrize('value', ['0', '-2', '1.5', 'all', ''])
def test_bad_jobs_values_get_a_clear_error(tmp_path, capsys, value):
    with pytest.raises(SystemExit) as done:
        cli.main(['identify', str(tmp_path / 'run.mcap'), '--out', str(tmp_path / 'o'),
                  '--jobs', value])
    assert done.value.code == 2
    err = capsys.readouterr().err
    assert 'argument --jobs: needs a whole number of processes >= 1' in err, err
    assert repr(value) in err, err


def probe(name, values, nothing, index, folder, jobs):
    """Announce this worker, wait until ``jobs`` workers did, report what it saw (a task)."""
    import threadpoolctl
    assert nothing is None
    open(os.path.join(folder, str(os.getpid())), 'w').close()
    deadline = time.monotonic() + 120.0
    while len(os.listdir(folder)) < jobs and time.monotonic() < deadline:
        time.sleep(0.01)
    threads = {i['user_api']: i['num_threads'] for i in threadpoolctl.threadpool_info()}
    return (os.getpid(), name, float(values.sum()), values.dtype.str, values.flags.writeable,
            index, threads, os.environ.get('NUMBA_NUM_THREADS'),
            None if parallel._RECORD is None else int(parallel._RECORD.size))


def test_workers_share_one_copy_of_the_record_and_run_one_thread_each(tmp_path):
    rng = np.random.default_rng(0)
    arrays = {f'c{k}': (rng.random(1000 + k), None) for k in range(4)}
    arrays['c2'] = (np.arange(7, dtype=np.int64), None)
    folder = tmp_path / 'workers'
    folder.mkdir()
    got = list(parallel.map_channels(probe, arrays, {n: (k,) for k, n in enumerate(arrays)},
                                     (str(folder), 2), jobs=2))
    assert [name for name, _ in got] == list(arrays)          # in channel order
    pids = {r[0] for _, r in got}
    assert len(pids) == 2 and os.getpid() not in pids and len(os.listdir(folder)) == 2
    total = sum(a.nbytes + (-a.nbytes % 8) for a, _ in arrays.values())
    for k, (name, (pid, seen, value, dtype, writable, index, threads, numba, size)) in \
            enumerate(got):
        a = arrays[name][0]
        assert (seen, value, dtype, index) == (name, float(a.sum()), a.dtype.str, k)
        assert writable                     # a copy of its channel, not the shared map
        assert size == total                # one file of every channel, written once
        assert threads and set(threads.values()) == {1}, threads
        assert numba == '1'
    # one job: here, no file
    here = list(parallel.map_channels(probe, arrays, {n: (0,) for n in arrays},
                                      (str(tmp_path), 0), jobs=1))
    assert {r[0] for _, r in here} == {os.getpid()}
