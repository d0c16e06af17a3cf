#!/usr/bin/env python3
"""
Issue 32's drift targets: the online identifier on scenarios of its own, offline and live.

Offline (deterministic, ``preisach-ff simulate``'s loop): each scenario (truths
of several actuators before and after a change at ``change_at``, a reference a
user runs) is run three ways from one parameters document -- the identifier on its
defaults, no identifier, and the compensator given the after-change model (the
plant's after-change density cell-averaged onto the compensator's mesh) from the
start -- and the script prints, per drifting channel (worst over the channels):

- ``after/true``: the worst ``|r - y|`` over every 40 s from ``change_at + 80`` s
  on (sliding by 1 s), the identifier's over the larger of 1.3x and +1e-3 of
  the after-change model's (target: at most 1);
- ``after/none``: the same over a third of the run without the identifier (at
  most 1);
- ``before``: the worst ``|r - y|`` before the change, identifier minus none
  (at most +5e-4);
- ``step``: the largest command step of the whole run over that of the
  after-change model's run (at most 1.1);

and per channel that does not drift: ``swaps`` (at most one per 10 minutes of
run, at least one allowed) and ``grows``: its worst error from ``change_at + 80``
s on, identifier minus none (at most +5e-4).  ``refit cpu`` is the refits' CPU
per second of reference (of a core).

``--live`` runs ``config/drift.yaml`` (``--live-seconds``, default 60) as ROS
processes with and without the identifier (``preisach-ff demo``'s loop);
``--live-mirror`` runs ``config/deformable_mirror.yaml`` with the identifier on
every channel the same way.  Each prints the samples missing, the identifier's
CPU as it reports it (``cpu_cores`` of its last ``/diagnostics``: its callbacks'
thread time and its workers) and, measured independently from ``/proc``, the
CPU of its worker processes, the refits' own CPU (the sum of their ``cpu_s`` in
``refits/<channel>.jsonl``), and the CPU of the loop's processes without it (the
floor) and with it.  ``--figure DIR`` writes ``drift.png`` (the first
scenario's error over time).  ``--mesh-cost`` prints what one channel's refit
(its fold of 5 s of 1 kHz samples and its candidates' solves) costs per estimate
mesh, in CPU seconds of this process (one BLAS thread), which
``online_identifier.ESTIMATE_MESH`` bounds.

Example::

    .venv/bin/python scripts/benchmark_live.py
    .venv/bin/python scripts/benchmark_live.py --no-offline --live --live-mirror
    .venv/bin/python scripts/benchmark_live.py --no-offline --mesh-cost
"""

import argparse
import copy
import glob
import json
import os
import sys
import tempfile
import time

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)

from benchmarks import losses  # noqa: E402
from preisach_ff.core import density  # noqa: E402
from preisach_ff.experiment import params_file, ros_yaml, simulation  # noqa: E402

DRIFT = os.path.join(REPO, 'config', 'drift.yaml')
MIRROR = os.path.join(REPO, 'config', 'deformable_mirror.yaml')
AFTER_S, WINDOW_S, SETTLE_S = 80.0, 40.0, 0.2


def _gauss(path, mean, cov, n=100):
    """Write a gaussian density file (n x n); return its path."""
    np.save(path, density.gaussian(n, mean, cov))
    return path


def _two_tone(path, duration):
    t = np.arange(0.0, duration + 1.0, 0.01)
    r = 0.65 * np.sin(2 * np.pi * 0.05 * t) + 0.25 * np.sin(2 * np.pi * 0.37 * t + 0.4)
    np.savetxt(path, np.c_[t, r], delimiter=',')
    return path


def _random_walk(path, duration, seed=7):
    """Write a bounded random walk (a joystick, a slow disturbance), low-passed at about 1 Hz."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration + 1.0, 0.01)
    v, x, out = 0.0, 0.0, np.empty(len(t))
    for k in range(len(t)):
        v = 0.97 * v + 0.004 * rng.standard_normal() - 0.002 * x
        x = float(np.clip(x + v, -0.9, 0.9))
        v = 0.0 if abs(x) >= 0.9 else v
        out[k] = x
    np.savetxt(path, np.c_[t, out], delimiter=',')
    return path


def _steps(path, duration, seed=3):
    """Write set points every 3 s, each reached by a 0.25 s ramp (a positioning sequence)."""
    rng = np.random.default_rng(seed)
    rows, level, t = [(0.0, 0.0)], 0.0, 1.0
    while t < duration + 1.0:
        rows.append((t, level))
        level = float(rng.uniform(-0.85, 0.85))
        rows.append((t + 0.25, level))
        t += 3.0
    np.savetxt(path, np.array(rows), delimiter=',')
    return path


def scenarios(tmp):
    """Return the scenarios: name, the parameters document, the drifting channels."""
    with open(DRIFT) as f:
        base = ros_yaml.load(f)
    for node in ('online_identifier',):
        base[node]['ros__parameters'] = {'out_dir': 'identifier'}
    out = []

    def doc(changes, ref, duration=240.0):
        d = copy.deepcopy(base)
        for section, values in changes.items():
            d.setdefault(section, {'ros__parameters': {}})['ros__parameters'].update(values)
        d['reference_generator']['ros__parameters'] = dict(
            {'rate': 1000.0, 'start_delay': 1.0, 'duration': duration}, **ref)
        return d

    out.append(('drift.yaml: gaussian -> file, chirp 0.2-0.6 Hz', doc({}, {
        'signal': 'chirp', 'amplitude': 0.9, 'f0': 0.2, 'f1': 0.6}), ['actuator']))
    warm = _gauss(os.path.join(tmp, 'warm.npy'), [0.3, -0.05], [[0.08, 0.02], [0.02, 0.1]])
    out.append(('piezo warm-up (R 0.1 -> 0.2), slow two-tone', doc({
        'plant_simulator': {'density_after': warm, 'reversible_after': [0.2]}},
        {'signal': 'csv', 'csv_path': _two_tone(os.path.join(tmp, 'two_tone.csv'), 240.0)}),
        ['actuator']))
    aged = _gauss(os.path.join(tmp, 'aged.npy'), [0.1, -0.3], [[0.25, 0.1], [0.1, 0.25]])
    out.append(('magnet: uniform -> wide gaussian, noisy, random walk', doc({
        '/**': {'density': 'uniform', 'reversible': [0.05]},
        'plant_simulator': {'density': 'uniform', 'density_after': aged,
                            'reversible_after': [0.1, 0.02], 'noise_std': 5e-4}},
        {'signal': 'csv', 'csv_path': _random_walk(os.path.join(tmp, 'walk.csv'), 240.0)}),
        ['actuator']))
    tight = _gauss(os.path.join(tmp, 'tight.npy'), [0.25, -0.25],
                   [[0.05, 0.01], [0.01, 0.05]])
    out.append(('loop narrows (R 0.1 -> 0.05), step sequence', doc({
        'plant_simulator': {'density_after': tight, 'reversible_after': [0.05]}},
        {'signal': 'csv', 'csv_path': _steps(os.path.join(tmp, 'steps.csv'), 240.0)}),
        ['actuator']))
    names = ['a0', 'a1', 'a2', 'a3']
    shifted = _gauss(os.path.join(tmp, 'shifted.npy'), [0.35, -0.1],
                     [[0.1, 0.03], [0.03, 0.12]])
    out.append(('4 channels, a1 and a3 drift, two-tone', doc({
        '/**': {'channels': names},
        'plant_simulator': {'density_after': '', 'a1.density_after': shifted,
                            'a1.reversible_after': [0.15], 'a3.density_after': tight,
                            'a3.reversible_after': [0.05, 0.1]}},
        {'signal': 'csv', 'csv_path': os.path.join(tmp, 'two_tone.csv')}), ['a1', 'a3']))
    return out


def _load(doc, out_dir):
    doc = copy.deepcopy(doc)
    doc['online_identifier']['ros__parameters']['out_dir'] = os.path.join(out_dir, 'identifier')
    path = os.path.join(out_dir, 'parameters.yaml')
    os.makedirs(out_dir, exist_ok=True)
    with open(path, 'w') as f:
        params_file.dump_file(doc, f)
    with open(path) as f:
        return params_file.load_text(f.read(), os.path.dirname(DRIFT))


def _err(run, k):
    return np.abs(run.r[:, k] - run.y[:, k])


def _worst(run, k, a, b):
    sl = (run.t >= a) & (run.t < b)
    return float(np.max(_err(run, k)[sl])) if np.any(sl) else float('nan')


def _windows(run, k, start):
    """Return the worst error of every 40 s window from ``start`` on (sliding by 1 s)."""
    ends = np.arange(start, run.t[-1] - WINDOW_S + 1e-9, 1.0)
    return np.array([_worst(run, k, a, a + WINDOW_S) for a in ends])


def _max_step(run, k):
    return float(np.max(np.abs(np.diff(run.u[run.t >= SETTLE_S, k]))))


def _true_params(params):
    """Return the parameters with the compensator given each channel's after-change model."""
    plant = params['plant_simulator']
    comp = dict(params['compensator'])
    for name in comp['channels']:
        after = plant.get(f'{name}.density_after', plant['density_after'])
        if not after:
            continue
        rev = plant.get(f'{name}.reversible_after', plant['reversible_after'])
        prefix = '' if len(comp['channels']) == 1 else f'{name}.'
        comp[prefix + 'density'] = after
        comp[prefix + 'reversible'] = rev
    return dict({k: v for k, v in params.items() if k != 'online_identifier'},
                compensator=comp)


def offline(name, doc, drifting, out_dir):
    """Run one scenario three ways; return its figures and the runs."""
    params = _load(doc, out_dir)
    on = simulation.simulate(params)
    off = simulation.simulate({k: v for k, v in params.items() if k != 'online_identifier'})
    true = simulation.simulate(_true_params(params))
    change = params['plant_simulator']['change_at']
    report = json.load(open(os.path.join(params['online_identifier']['out_dir'],
                                         'report.json')))
    m = {'scenario': name, 'swaps': report['swaps'], 'refit_cpu': report['cpu_s'] / on.t[-1],
         'after_true': 0.0, 'after_none': 0.0, 'before': -np.inf, 'step': 0.0,
         'still_swaps': 0, 'still_grows': -np.inf, 'still_allowed': max(1, int(
             on.t[-1] // 600.0))}
    for k, ch in enumerate(on.channels):
        before = _worst(on, k, 10.0, change) - _worst(off, k, 10.0, change)
        m['before'] = max(m['before'], before)
        if ch in drifting:
            w_on, w_true = _windows(on, k, change + AFTER_S), _windows(true, k, change + AFTER_S)
            w_off = _windows(off, k, change + AFTER_S)
            m['after_true'] = max(m['after_true'], float(np.max(
                w_on / np.maximum(1.3 * w_true, w_true + 1e-3))))
            m['after_none'] = max(m['after_none'], float(np.max(w_on / (w_off / 3.0))))
            m['step'] = max(m['step'], _max_step(on, k) / _max_step(true, k))
        else:
            m['still_swaps'] = max(m['still_swaps'], report['channels'][ch]['swaps'])
            m['still_grows'] = max(m['still_grows'], _worst(on, k, change + AFTER_S, on.t[-1])
                                   - _worst(off, k, change + AFTER_S, on.t[-1]))
            m['step'] = max(m['step'], _max_step(on, k) / _max_step(off, k))
    return m, (on, off, true, change, on.channels.index(drifting[0]))


def check(m):
    """Return the missed targets of one scenario's figures."""
    missed = []
    if m['after_true'] > 1.0:
        missed.append('after vs the after-change model')
    if m['after_none'] > 1.0:
        missed.append('after vs no identifier')
    if m['before'] > 5e-4:
        missed.append('before')
    if m['step'] > 1.1:
        missed.append('command step')
    if m['still_swaps'] > m['still_allowed']:
        missed.append('swaps of a channel that does not drift')
    if m['still_grows'] > 5e-4:
        missed.append('error of a channel that does not drift')
    return missed


def figure(path, runs, title):
    """Error over time with and without the identifier, the swaps marked."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    on, off, true, change, k = runs
    fig, ax = plt.subplots(figsize=(10, 4.5), layout='constrained')
    for run, label, color in ((off, 'no identifier', 'C3'), (on, 'online identifier', 'C0'),
                              (true, 'after-change model from the start', 'C2')):
        e = _err(run, k)
        if run is true:                 # it is the truth after the change only
            e = np.where(run.t >= change, e, np.nan)
        step = 500                      # the envelope per 0.5 s: small, the worst visible
        n = len(e) // step
        ax.semilogy(run.t[:n * step:step], e[:n * step].reshape(n, step).max(axis=1),
                    lw=1.0, color=color, label=label)
    for i, text in enumerate(on.models[1:]):
        since = json.loads(text)['since_ns'] * 1e-9
        ax.axvline(since, color='C0', ls=':', lw=0.8, label='swap' if i == 0 else None)
    ax.axvline(change, color='k', ls='--', lw=1.0, label='plant changes')
    ax.set(xlabel='reference time (s)', ylabel='max |r - y| per 0.5 s', title=title)
    ax.grid(True, which='both', alpha=0.3)
    ax.legend(fontsize=8, loc='lower right')
    fig.savefig(path, dpi=110)
    plt.close(fig)


class _ProcCpu:
    """CPU seconds of a process tree's members, sampled from /proc (independent of the node)."""

    def __init__(self):
        self.seen = {}
        self.tick = os.sysconf('SC_CLK_TCK')

    def sample(self, root):
        children = {}
        for pid in os.listdir('/proc'):
            if not pid.isdigit():
                continue
            try:
                with open(f'/proc/{pid}/stat') as f:
                    fields = f.read().rsplit(')', 1)[1].split()
                with open(f'/proc/{pid}/cmdline', 'rb') as f:
                    cmd = f.read().replace(b'\0', b' ').decode(errors='replace')
            except OSError:
                continue
            children[int(pid)] = (int(fields[1]), (int(fields[11]) + int(fields[12]))
                                  / self.tick, cmd)
        tree, grew = {root}, True
        while grew:
            grew = False
            for pid, (ppid, _, _) in children.items():
                if ppid in tree and pid not in tree:
                    tree.add(pid)
                    grew = True
        for pid in tree:
            if pid in children:
                self.seen[pid] = children[pid][1:]

    def total(self, match=''):
        return sum(cpu for cpu, cmd in self.seen.values() if match in cmd)


def live(config, seconds, identifier_on=(False, True), change=True):
    """Run a config as ROS processes with and without the identifier; return the figures."""
    from preisach_ff.app import demo, launch_support
    from preisach_ff.io import recording
    out = {}
    for with_identifier in identifier_on:
        tmp = tempfile.mkdtemp(prefix='benchmark_live_')
        doc = params_file.merge_files([config])
        doc['reference_generator']['ros__parameters'].update(duration=float(seconds))
        if change:
            doc['plant_simulator']['ros__parameters'].update(change_at=seconds / 3.0)
        if with_identifier:
            doc.setdefault('online_identifier', {'ros__parameters': {}})
            doc['online_identifier']['ros__parameters'].setdefault('out_dir', 'identifier')
        else:
            doc.pop('online_identifier', None)
        path = os.path.join(tmp, os.path.basename(config))
        with open(path, 'w') as f:
            params_file.dump_file(doc, f)
        checked = launch_support.check_closed_loop(path, 'false')
        loop = demo.ClosedLoop(checked.config, checked.params, tmp)
        cpu = _ProcCpu()
        started = time.monotonic()
        with loop:
            loop.start()

            def poll():
                for proc in loop.procs.values():
                    cpu.sample(proc[0].pid)
            loop.run(poll=poll)
        wall = time.monotonic() - started
        replay = recording.read_run(loop.recording)
        p = replay.losses
        decimation = int(doc['compensator']['ros__parameters'].get('state_decimation', 1))
        if decimation == 1:
            missing = loop.expected - p.references + p.missing_commands + p.missing_outputs
        else:    # a state with every decimation-th reference only: count each topic
            missing = sum(losses.missing(loop.expected, decimation,
                                         replay.source.counts).values())
        own = next((v for k, v in recording.last_diagnostics(loop.recording).items()
                    if k.endswith('online_identifier')), {})
        refits = [json.loads(line) for name in sorted(glob.glob(os.path.join(
            tmp, 'identifier', 'refits', '*.jsonl'))) for line in open(name)]
        out[with_identifier] = {
            'cpu_s': cpu.total(), 'workers_s': cpu.total('multiprocessing'),
            'refits': len(refits), 'refits_s': sum(r['cpu_s'] for r in refits),
            'missing': missing, 'swaps': len(replay.models) - 1, 'dir': tmp,
            'wall_s': wall, 'identifier_cores': float(own.get('cpu_cores', 'nan'))}
    return out


def _print_live(what, out, seconds, budget):
    on = out[True]
    cores = on['identifier_cores']
    line = (f'live {seconds:g} s of {what}: the identifier reports {cores:.3f} of a core; its '
            f'workers (/proc) {on["workers_s"] / seconds:.3f}; the loop\'s processes '
            f'{on["cpu_s"] / seconds:.3f} of a core with it')
    if False in out:
        off = out[False]
        line += (f', {off["cpu_s"] / seconds:.3f} without (floor; ratio '
                 f'{on["cpu_s"] / max(off["cpu_s"], 1e-9):.2f}); samples missing '
                 f'{off["missing"]} without /')
    else:
        line += '; samples missing'
    print(line + f' {on["missing"]} with; swaps {on["swaps"]}; {on["refits"]} refits of '
          f'{on["refits_s"] / seconds:.3f} of a core (their own cpu_s)')
    missed = []
    if not cores <= budget + 0.05 or not on['workers_s'] / seconds <= budget + 0.05:
        missed.append(f'{what}: identifier cpu above cpu_budget + 0.05')
    if on['missing']:
        missed.append(f'{what}: live samples missing')
    return missed


def mesh_cost(meshes=(20, 30, 40, 60, 80)):
    """Print one refit's CPU (fold of 5 s at 1 kHz, then the candidates) per estimate mesh."""
    from threadpoolctl import threadpool_limits
    from preisach_ff.core import identification
    from preisach_ff.core.identification import recursive
    rng = np.random.default_rng(0)
    t = np.arange(5000) * 1e-3
    u = 0.9 * np.sin(2 * np.pi * 0.5 * t) * np.cos(2 * np.pi * 0.13 * t)
    print(f'{"estimate mesh":>13s} {"fold (s)":>9s} {"candidates (s)":>14s} '
          f'{"normal equations (MB)":>21s}')
    with threadpool_limits(limits=1, user_api='blas'):
        for n in meshes:
            prior = identification.Prior.of(identification.Model(
                density.uniform(n), None, n, 'continuous', (-1.0, 1.0), (0.0, 1.0)))
            est = recursive.RecursiveEstimate(prior, 60.0, n)
            y = recursive.predict(prior, est.memory, u) + 1e-3 * rng.standard_normal(len(t))
            est.fold(t, u, y)
            c0 = time.process_time()
            est.fold(t + 5.0, u, y)
            c1 = time.process_time()
            est.candidates()
            c2 = time.process_time()
            print(f'{n:13d} {c1 - c0:9.3f} {c2 - c1:14.3f} '
                  f'{8 * (n * (n + 1) // 2 + n) ** 2 / 2 ** 20:21.1f}')


def main(argv=None):
    """Print the targets; exit status 1 if one is missed."""
    p = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    p.add_argument('--live', action='store_true', help='also config/drift.yaml live')
    p.add_argument('--live-mirror', action='store_true',
                   help='also config/deformable_mirror.yaml live with the identifier')
    p.add_argument('--no-offline', action='store_true', help='no offline scenarios')
    p.add_argument('--live-seconds', type=float, default=60.0, help='live run length (s)')
    p.add_argument('--figure', metavar='DIR', help='write DIR/drift.png (the first scenario)')
    p.add_argument('--mesh-cost', action='store_true',
                   help="print a refit's CPU per estimate mesh")
    p.add_argument('--scenario', type=int, action='append', help='run only scenario K '
                   '(0-based; repeatable)')
    args = p.parse_args(argv)
    failed = []
    tmp = tempfile.mkdtemp(prefix='benchmark_live_')
    if not args.no_offline:
        print(f'{"scenario":52s} {"swaps":>5s} {"after/true":>10s} {"after/none":>10s} '
              f'{"before":>9s} {"step":>6s} {"still: swaps":>12s} {"grows":>9s} '
              f'{"refit cpu":>9s}')
        from tqdm import tqdm
        chosen = [(k, s) for k, s in enumerate(scenarios(tmp))
                  if not args.scenario or k in args.scenario]
        for k, (name, doc, drifting) in tqdm(chosen, desc='scenarios', leave=False):
            started = time.perf_counter()
            m, runs = offline(name, doc, drifting, os.path.join(tmp, f'scenario{k}'))
            missed = check(m)
            failed += [f'{name}: {x}' for x in missed]
            still = (f'{m["still_swaps"]:d}/{m["still_allowed"]:d}'
                     if m['still_grows'] > -np.inf else '-')
            grows = f'{m["still_grows"]:+9.1e}' if m['still_grows'] > -np.inf else '-'
            tqdm.write(f'{name:52s} {m["swaps"]:5d} {m["after_true"]:10.3f} '
                       f'{m["after_none"]:10.3f} {m["before"]:+9.1e} {m["step"]:6.3f} '
                       f'{still:>12s} {grows:>9s} {m["refit_cpu"]:9.3f}  '
                       f'({time.perf_counter() - started:.0f} s'
                       f'{"; MISSED " + ", ".join(missed) if missed else ""})')
            if args.figure and k == 0:
                os.makedirs(args.figure, exist_ok=True)
                figure(os.path.join(args.figure, 'drift.png'), runs,
                       f'{name}: error with and without the online identifier')
    if args.mesh_cost:
        mesh_cost()
    if args.live:
        out = live(DRIFT, args.live_seconds)
        failed += _print_live('config/drift.yaml', out, args.live_seconds, 0.2)
    if args.live_mirror:
        out = live(MIRROR, args.live_seconds, change=False)
        failed += _print_live('config/deformable_mirror.yaml', out, args.live_seconds, 0.2)
    for item in failed:
        print(f'MISSED: {item}')
    return 1 if failed else 0


if __name__ == '__main__':
    raise SystemExit(main())
