#!/usr/bin/env python3
"""
Issue 21's targets: bumpless swaps, the drift scenario with and without the identifier, its CPU.

Offline (deterministic, ``preisach-ff simulate``'s loop): for each case (a truth:
the plant's density before and after the change; a reference a user runs) three
runs of the same parameters file -- the identifier on its defaults, no
identifier, and the compensator with the after-change model from the start --
and prints

- ``swap step``: the largest command step of the identifier's run over the
  largest of the runs whose compensator kept one model throughout (every model
  that ran, each from the start): the target is at most 1.1;
- ``after``: the worst ``|r - y|`` over the 40 s after ``change_at + 80`` s,
  identifier vs true model (target: at most max(1.5x, +2e-3)) and vs no
  identifier (target: at most half);
- ``before``: the worst ``|r - y|`` before the change, identifier minus none
  (target: at most +1e-3);
- ``refit cpu``: the refits' CPU time per second of reference (in cores).

``--live`` also runs ``config/drift.yaml`` (60 s of it) as ROS processes twice,
with and without the identifier (``preisach-ff demo``'s loop), and prints the
identifier's CPU as it reports it in its last recorded ``/diagnostics``
(``cpu_cores``: its callbacks' thread time and its worker process), the CPU of
both processes in each run, and the samples missing (``--no-offline``: only
that).  ``--figure DIR`` writes ``drift.png``: the error over time
with and without the identifier, the swaps marked.

Example::

    .venv/bin/python scripts/benchmark_live.py
    .venv/bin/python scripts/benchmark_live.py --live --figure docs/figures
"""

import argparse
import copy
import json
import os
import resource
import sys
import tempfile
import time

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)

from preisach_ff.experiment import params_file, simulation  # noqa: E402

DRIFT = os.path.join(REPO, 'config', 'drift.yaml')

#: The cases: name, changes to config/drift.yaml per section.
CASES = (
    ('drift.yaml: gaussian -> file, chirp 0.2-0.6 Hz', {}),
    ('drift.yaml truth, sine 0.4 Hz', {'reference_generator': {
        'signal': 'sine', 'frequency': 0.4, 'amplitude': 0.8}}),
    ('uniform + 20 % R -> gaussian + 10 % R, zigzag', {
        '/**': {'density': 'uniform', 'reversible': [0.1, 0.1]},
        'plant_simulator': {'density_after': 'gaussian', 'reversible_after': [0.1]},
        'reference_generator': {'signal': 'zigzag', 'periods': 60, 'amplitude_start': 0.9,
                                'amplitude_end': 0.5}}),
)


def _params(changes, out_dir):
    """Return the validated parameters of config/drift.yaml with ``changes``."""
    with open(DRIFT) as f:
        from preisach_ff.experiment import ros_yaml
        doc = ros_yaml.load(f)
    doc = copy.deepcopy(doc)
    for section, values in changes.items():
        doc.setdefault(section, {'ros__parameters': {}})['ros__parameters'].update(values)
    if '/**' in changes:       # a node's own entry beats /**: the plant's density too
        doc['plant_simulator']['ros__parameters'].setdefault('density',
                                                             changes['/**'].get('density'))
    doc['online_identifier']['ros__parameters']['out_dir'] = out_dir
    path = os.path.join(out_dir, 'parameters.yaml')
    os.makedirs(out_dir, exist_ok=True)
    with open(path, 'w') as f:
        params_file.dump_file(doc, f)
    with open(path) as f:
        return params_file.load_text(f.read(), os.path.dirname(DRIFT))


def _worst(run, a, b):
    sl = (run.t >= a) & (run.t < b)
    return float(np.max(np.abs(run.r[sl, 0] - run.y[sl, 0])))


def _max_step(run, settle=0.2):
    return float(np.max(np.abs(np.diff(run.u[run.t >= settle, 0]))))


def offline_case(name, changes, out_dir):
    """Run one case three ways; return the figures of merit and the runs."""
    params = _params(changes, out_dir)
    on = simulation.simulate(params)
    off_params = {k: v for k, v in params.items() if k != 'online_identifier'}
    off = simulation.simulate(off_params)
    plant = params['plant_simulator']
    change = plant['change_at']
    true = simulation.simulate(dict(off_params, compensator=dict(
        params['compensator'], density=plant['density_after'],
        reversible=plant['reversible_after'])))
    # every model that ran in the identifier's run, each from the start
    plain = []
    for text in on.models:
        keys = json.loads(text)['channels'][on.channels[0]]
        comp = dict(params['compensator'], **{k: v for k, v in keys.items() if k != 'digest'})
        plain.append(_max_step(simulation.simulate(dict(off_params, compensator=comp))))
    report = json.load(open(os.path.join(out_dir, 'report.json')))
    a, b = change + 80.0, change + 120.0
    return {'case': name, 'swaps': len(on.models) - 1,
            'swap_step_ratio': _max_step(on) / max(plain),
            'after_on': _worst(on, a, b), 'after_off': _worst(off, a, b),
            'after_true': _worst(true, a, b), 'before_on': _worst(on, 10.0, change),
            'before_off': _worst(off, 10.0, change),
            'refit_cpu': sum(r['cpu_s'] for r in report['refits']) / on.t[-1],
            'refits': len(report['refits'])}, (on, off, true, change)


def check(m):
    """Return the failed targets of one case's figures."""
    failed = []
    if m['swap_step_ratio'] > 1.1:
        failed.append('swap step')
    if m['after_on'] > max(1.5 * m['after_true'], m['after_true'] + 2e-3):
        failed.append('after vs true')
    if m['after_on'] > 0.5 * m['after_off']:
        failed.append('after vs none')
    if m['before_on'] > m['before_off'] + 1e-3:
        failed.append('before')
    return failed


def figure(path, runs, title):
    """Error over time with and without the identifier, the swaps marked."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    on, off, true, change = runs
    fig, ax = plt.subplots(figsize=(10, 4.5), layout='constrained')
    for run, label, color in ((off, 'no identifier', 'C3'), (on, 'online identifier', 'C0'),
                              (true, 'after-change model from the start', 'C2')):
        e = np.abs(run.r[:, 0] - run.y[:, 0])
        if run is true:                 # it is the truth after the change only
            e = np.where(run.t >= change, e, np.nan)
        # the envelope per 0.5 s keeps the figure small and the worst errors visible
        k = 500
        n = len(e) // k
        ax.semilogy(run.t[:n * k:k], e[:n * k].reshape(n, k).max(axis=1), lw=1.0,
                    color=color, label=label)
    for i, text in enumerate(on.models[1:]):
        since = json.loads(text)['since_ns'] * 1e-9
        ax.axvline(since, color='C0', ls=':', lw=0.8, label='swap' if i == 0 else None)
    ax.axvline(change, color='k', ls='--', lw=1.0, label='plant changes')
    ax.set(xlabel='reference time (s)', ylabel='max |r - y| per 0.5 s', title=title)
    ax.grid(True, which='both', alpha=0.3)
    ax.legend(fontsize=8, loc='lower right')
    fig.savefig(path, dpi=110)
    plt.close(fig)


def live(seconds=60.0):
    """Run config/drift.yaml for ``seconds`` as ROS processes, with and without the identifier."""
    from preisach_ff.app import demo, launch_support
    from preisach_ff.io import recording
    out = {}
    for with_identifier in (False, True):
        tmp = tempfile.mkdtemp(prefix='benchmark_live_')
        doc = params_file.merge_files([DRIFT])
        doc['reference_generator']['ros__parameters'].update(duration=float(seconds))
        doc['plant_simulator']['ros__parameters'].update(change_at=seconds / 3.0)
        if not with_identifier:
            doc.pop('online_identifier')
        config = os.path.join(tmp, 'drift.yaml')
        with open(config, 'w') as f:
            params_file.dump_file(doc, f)
        checked = launch_support.check_closed_loop(config, 'false')
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        loop = demo.ClosedLoop(checked.config, checked.params, tmp)
        with loop:
            loop.start()
            loop.run()
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
        replay = recording.read_run(loop.recording)
        p = replay.losses
        missing = loop.expected - p.references + p.missing_commands + p.missing_outputs
        own = next((v for k, v in recording.last_diagnostics(loop.recording).items()
                    if k.endswith('online_identifier')), {})
        out[with_identifier] = {'cpu_s': cpu, 'missing': missing,
                                'swaps': len(replay.models) - 1, 'dir': tmp,
                                'identifier_cores': float(own.get('cpu_cores', 'nan'))}
    added = (out[True]['cpu_s'] - out[False]['cpu_s']) / seconds
    return out, added


def main(argv=None):
    """Print the targets; exit status 1 if one is missed."""
    p = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    p.add_argument('--live', action='store_true', help='also the live CPU and loss runs')
    p.add_argument('--no-offline', action='store_true', help='no offline cases')
    p.add_argument('--live-seconds', type=float, default=60.0, help='live run length (s)')
    p.add_argument('--figure', metavar='DIR', help='write DIR/drift.png (the first case)')
    p.add_argument('--quick', action='store_true', help='the first case only')
    p.add_argument('--case', type=int, action='append', help='run only case K (0-based; '
                   'repeatable)')
    args = p.parse_args(argv)
    failed = []
    print(f'{"case":48s} {"swaps":>5s} {"step":>6s} {"after: on":>10s} {"true":>9s} '
          f'{"none":>9s} {"before: on":>10s} {"none":>9s} {"refit cpu":>9s}')
    for k, (name, changes) in enumerate(CASES):
        if (args.quick and k) or (args.case and k not in args.case) or args.no_offline:
            continue
        started = time.perf_counter()
        m, runs = offline_case(name, changes, tempfile.mkdtemp(prefix='benchmark_live_'))
        missed = check(m)
        failed += [f'{name}: {x}' for x in missed]
        print(f'{name:48s} {m["swaps"]:5d} {m["swap_step_ratio"]:6.3f} {m["after_on"]:10.3e} '
              f'{m["after_true"]:9.3e} {m["after_off"]:9.3e} {m["before_on"]:10.3e} '
              f'{m["before_off"]:9.3e} {m["refit_cpu"]:9.3f}'
              f'  ({time.perf_counter() - started:.0f} s'
              f'{"; MISSED " + ", ".join(missed) if missed else ""})')
        if args.figure and k == 0:
            os.makedirs(args.figure, exist_ok=True)
            figure(os.path.join(args.figure, 'drift.png'), runs,
                   f'drift scenario ({name}): error with and without the online identifier')
    if args.live:
        out, added = live(args.live_seconds)
        print(f'live {args.live_seconds:g} s of config/drift.yaml: the identifier reports '
              f'{out[True]["identifier_cores"]:.3f} of a core (its callbacks and worker '
              f'process); both processes used {out[False]["cpu_s"]:.1f} s of CPU without '
              f'it, {out[True]["cpu_s"]:.1f} s with it ({added:+.3f} of a core); samples '
              f'missing {out[False]["missing"]} without / {out[True]["missing"]} with; swaps '
              f'{out[True]["swaps"]}')
        if not out[True]['identifier_cores'] <= 0.2:
            failed.append('identifier cpu')
        if out[True]['missing']:
            failed.append('live samples missing')
    for item in failed:
        print(f'MISSED: {item}')
    return 1 if failed else 0


if __name__ == '__main__':
    raise SystemExit(main())
