"""
``preisach-ff identify``: a Preisach model of an actuator from any recording.

RECORDING is any rosbag2 bag directory (mcap or sqlite3 storage, split, with
file or message compression), an ``.mcap`` or ``.db3`` file, or a CSV file
whose header names the columns ``u,y`` or ``t,u,y``, read and paired by
:func:`preisach_ff.io.recording.read_pairs`: without ``--delay`` a command
pairs with the output of its stamp, and when no output carries a command's
stamp, the k-th output with the k-th command
(:func:`preisach_ff.experiment.pairing.match`, the policy of ``analyze``);
with ``--delay`` the output interpolated at log time ``t + delay``.  Rows with
NaN/Inf are dropped and counted; more than :data:`MAX_NONFINITE` of them refuse
the recording.

Several recordings are one record of runs, in order (each file a run, a CSV
file's ``run``/``segment`` column splitting it further); ``--between-runs
carried`` (the default) carries the memory from each run to the next, one
history; ``--between-runs wiped`` takes each run for an experiment of its own,
starting from saturation.  The runs are the folds of the validation (see
:mod:`preisach_ff.core.identification.selection`).

The model is ``y = H[u] + R(u)``, a Preisach plane and a reversible part (see
:mod:`preisach_ff.core.identification`: mesh and penalties chosen by fits scored
on samples they did not see, the held-out end or k-fold blocks).  Writes to
``--out``: ``density.npy`` (per channel), ``identified.yaml`` (a ROS 2
parameters file with ``compensator`` and ``plant_simulator`` sections using the
identified density with absolute paths, ``mesh: M``, the identification mesh,
and ``reversible``, the pieces of ``R``), ``metrics.json`` (with every candidate
tried, ``search``, and the straight line's held-out error, ``baseline_rms``) and
the figures ``density.png`` (the plane and ``R``), ``validation.png`` and
``loops.png``.  Several channels get one identification each, in
``<out>/<channel>/``, and one ``identified.yaml`` with per-channel sections,
fitted on ``--jobs`` processes (:mod:`preisach_ff.app.parallel`).
It ends by saying which file to hand where (:func:`next_steps`).  Bad input: one
line on stderr and exit status 2.
"""

import dataclasses
import json
import os
import sys

import numpy as np

from ..core import identification
from ..core.identification import IdentificationError
from ..experiment import params_file
from ..experiment.contract import TOPICS
from ..io import recording
from . import parallel

__all__ = ['add_arguments', 'run', 'read_pairs', 'read_priors', 'drop_nonfinite',
           'MAX_NONFINITE',
           'next_steps']

#: Largest share of NaN/Inf rows that are dropped; more refuse the recording.
MAX_NONFINITE = 0.01


def add_arguments(p):
    """Add the options of ``preisach-ff identify`` to an argparse parser."""
    p.add_argument('recording', nargs='+', help='rosbag2 bag directory (mcap or sqlite3), '
                   '.mcap or .db3 file, or CSV with a header u,y or t,u,y (and optionally a '
                   'run or segment column); several: one record of runs, in order '
                   '(--between-runs)')
    p.add_argument('--out', required=True, help='output directory')
    commands, output = (TOPICS[role].recorded for role in ('commands', 'output'))
    p.add_argument('--command-topic', default=commands,
                   help=f'command topic (Float64MultiArray or JointState; default {commands})')
    p.add_argument('--output-topic', default=output,
                   help=f'output topic (JointState or Float64MultiArray; default {output})')
    p.add_argument('--channel', help='channel name (joint name, or the name in the recorded '
                   'channels for Float64MultiArray) or element index; default every channel '
                   '(for a CSV: the name of its channel, default actuator)')
    p.add_argument('--delay', type=float, help='sensor delay (s): a command at log time t '
                   'pairs with the output interpolated at t + delay (default: with the output '
                   "of the command's stamp; when no output carries one, the k-th output with "
                   'the k-th command)')
    p.add_argument('--mesh', type=int, help='identification mesh M (default: the best of '
                   f'{", ".join(map(str, identification.MESHES))} on held-out data)')
    p.add_argument('--mode', choices=('continuous', 'discrete'),
                   help='model to fit (default continuous, or the prior\'s: a discrete model '
                   'on a coarse mesh is a staircase with steps of 2/M of the input range)')
    p.add_argument('--holdout', type=float, default=0.2,
                   help='fraction at the end kept for validation (default 0.2)')
    p.add_argument('--validate', metavar='REC', help='a second recording to report the '
                   'prediction error on')
    p.add_argument('--input-range', type=float, nargs=2, metavar=('MIN', 'MAX'),
                   help='input range mapped onto the plane (default: the input extremes)')
    p.add_argument('--output-range', type=float, nargs=2, metavar=('MIN', 'MAX'),
                   help='output range at saturation (default: fitted)')
    p.add_argument('--between-runs', choices=identification.BETWEEN_RUNS, default='carried',
                   help='between runs (files, or the run column of a CSV): carried (default: '
                   'one history in order; exact also when each run starts at saturation) '
                   'or wiped (each run an experiment of its own that starts from saturation, '
                   'the one nearer its first input; nothing is left out at the start)')
    p.add_argument('--keep-start', action='store_true',
                   help='keep the samples before the input first reaches both extremes '
                   '(default: left out, the initial memory is unknown there)')
    p.add_argument('--prior', metavar='YAML', help='a parameters file that identify wrote '
                   'earlier (identified.yaml): fit only the part of the plane the recording '
                   'informs (e.g. of an ordinary compensated run) and keep the rest from its '
                   'compensator model; its mesh, mode and input range are kept, and its model '
                   'is written back if the fit predicts the held-out part no better')
    p.add_argument('--no-figures', action='store_true', help='write no figures')
    p.add_argument('--jobs', type=parallel.jobs_argument, metavar='N',
                   help='processes fitting the channels of a multi-channel record at once, '
                   'each on one thread (default: the cores here, '
                   f'{parallel.default_jobs()}); the files are those of --jobs 1')


def read_priors(path, channels):
    """
    Return ``{channel: Prior}`` of the compensator model in a parameters file.

    The file's ``compensator`` section (density paths relative to the file's
    directory), per channel; a file of one channel serves a recording of one.
    """
    from ..experiment import build, schema
    try:
        values = params_file.load_config(path)['compensator']
    except schema.ConfigError as err:
        raise IdentificationError(f'--prior {path}: {err}') from None
    own = list(values['channels'])
    priors = {}
    for name in channels:
        key = name if name in own else (own[0] if len(own) == len(channels) == 1 else None)
        if key is None:
            raise IdentificationError(f'--prior {path}: no channel {name!r} (its channels are '
                                      f'{", ".join(own)})')
        keys = schema.channel_values(values, key)
        try:
            weights = build.build_weights(keys)
        except schema.ConfigError as err:
            raise IdentificationError(f'--prior {path}: {err}') from None
        priors[name] = identification.Prior.from_model(dict(keys, density=weights))
    return priors


def read_pairs(path, args, notes=None):
    """
    Return ``{channel: Pairs}`` of ``path`` with the options ``args``.

    :func:`preisach_ff.io.recording.read_pairs` (a CSV file's run labels
    included); its notes (pairs made by order, commands without an output, a
    truncated file) are appended to ``notes`` if given.  Raises
    :class:`IdentificationError` for a recording it cannot read.
    """
    try:
        found, said = recording.read_pairs(path, args.command_topic, args.output_topic,
                                           args.channel, args.delay)
    except recording.RecordingError as err:
        raise IdentificationError(str(err)) from None
    if notes is not None:
        notes += said
    return found


def drop_nonfinite(name, pairs, notes):
    """Drop NaN/Inf pairs (counted in ``notes``); refuse more than :data:`MAX_NONFINITE`."""
    ok = np.isfinite(pairs.u) & np.isfinite(pairs.y)
    if pairs.t is not None:
        ok &= np.isfinite(pairs.t)
    bad = int(len(pairs) - ok.sum())
    if bad > MAX_NONFINITE * len(pairs):
        raise IdentificationError(f'{name}: {bad} of {len(pairs)} rows hold NaN/Inf (more '
                                  f'than {MAX_NONFINITE:.0%}): refusing the recording')
    if bad:
        notes.append(f'dropped {bad} of {len(pairs)} rows with NaN/Inf')
    return pairs.select(ok)


# ---------------------------------------------------------------------------- writing
def _sections(results):
    """Return the ``compensator`` and ``plant_simulator`` parameter sections."""
    channels = list(results)

    def keys(fit, path, node):
        out = fit.model_keys(path)
        if node == 'compensator':
            out['command_limits'] = list(out['input_range'])
        return out

    doc = {}
    for node in ('compensator', 'plant_simulator'):
        params = {'channels': list(channels)}     # no YAML aliases: rcl reads the file
        if len(channels) == 1:
            (fit, path), = results.values()
            params.update(keys(fit, path, node))
        else:
            for name, (fit, path) in results.items():
                params[name] = keys(fit, path, node)
        doc[node] = {'ros__parameters': params}
    return doc


def _validate(path, args, name, fit):
    """Return the prediction error of ``fit`` on a second recording (its own memory start)."""
    found = read_pairs(path, args)
    key = name if name in found else (next(iter(found)) if len(found) == 1 else None)
    if key is None:
        raise IdentificationError(f'{path}: no channel {name!r} to validate on')
    pairs = drop_nonfinite(path, found[key], [])
    u, y = pairs.u, pairs.y
    model = fit.preisach_model()
    start = identification.memory_start(u)
    e = y[start:] - model.run(u)[start:]
    if len(e) == 0:
        raise IdentificationError(f'{path}: no samples after the input reaches its extremes')
    return {'validate_recording': os.path.abspath(path), 'validate_samples': int(len(e)),
            'validate_rms': float(np.sqrt(np.mean(e * e))),
            'validate_max_abs': float(np.max(np.abs(e)))}


def run(args, out=None):
    """Run ``preisach-ff identify``; return the exit status (2 on bad input)."""
    try:
        return _run(args, out or sys.stdout)
    except IdentificationError as err:
        print(f'preisach-ff identify: {err}', file=sys.stderr)
        return 2


def _read_record(paths, args, read_notes):
    """
    Return ``{channel: (t, u, y, runs, notes)}`` of the recordings, one record in order.

    Each file's NaN/Inf rows are dropped (:func:`drop_nonfinite`); ``runs``
    numbers the runs (a file each, a CSV file's run labels split it), None for
    one file without labels; ``t`` is None for several files; the reader's
    notes go to ``read_notes``.
    """
    parts: dict[str, list] = {}
    notes: dict[str, list[str]] = {}
    labelled = False
    for path in paths:
        found = read_pairs(path, args, read_notes)
        if parts and set(found) != set(parts):
            raise IdentificationError(f'{path}: channels {", ".join(found)}, but {paths[0]} '
                                      f'has {", ".join(parts)}')
        for name, pairs in found.items():
            label = name if len(found) > 1 else os.path.basename(os.path.normpath(path))
            labelled = pairs.labels is not None
            parts.setdefault(name, []).append(
                drop_nonfinite(label, pairs, notes.setdefault(name, [])))
    out = {}
    for name, items in parts.items():
        runs, total = [], 0
        for pairs in items:
            labels = np.zeros(len(pairs)) if pairs.labels is None else pairs.labels
            change = np.r_[0, np.cumsum(labels[1:] != labels[:-1])]
            runs.append(total + change)
            total += int(change[-1]) + 1
        out[name] = (items[0].t if len(items) == 1 else None,
                     np.concatenate([p.u for p in items]),
                     np.concatenate([p.y for p in items]),
                     np.concatenate(runs) if len(items) > 1 or labelled else None, notes[name])
    return out


def _run(args, out):
    paths = list(args.recording)
    read_notes: list[str] = []
    found = _read_record(paths, args, read_notes)
    for note in read_notes:
        print(f'preisach-ff identify: {note}', file=sys.stderr)
    priors = read_priors(args.prior, list(found)) if args.prior else {}
    out_dir = os.path.abspath(args.out)
    os.makedirs(out_dir, exist_ok=True)
    results, metrics = {}, {}
    source = os.path.abspath(paths[0]) if len(paths) == 1 else \
        [os.path.abspath(p) for p in paths]
    arrays = {name: (t, u, y, runs) for name, (t, u, y, runs, _) in found.items()}
    extra = {name: (notes, priors.get(name)) for name, (*_, notes) in found.items()}
    for name, (fit, m, lines) in parallel.map_channels(
            _channel, arrays, extra, (args, out_dir, source, read_notes, len(found) > 1),
            getattr(args, 'jobs', None)):
        results[name], metrics[name] = (fit, m['density']), m
        for line in lines:
            print(line, file=out)
    yaml_path = os.path.join(out_dir, 'identified.yaml')
    with open(yaml_path, 'w') as f:
        f.write(f'# preisach-ff identify {" ".join(os.path.abspath(p) for p in paths)}\n'
                '# The densities are on the identification mesh (mesh: M); a model with '
                'another mesh\n# resamples them, each region keeping its weight.\n')
        params_file.dump_file(_sections(results), f)
    if len(found) > 1:
        with open(os.path.join(out_dir, 'metrics.json'), 'w') as f:
            json.dump({'channels': metrics}, f, indent=2)
    print(f'wrote {yaml_path}', file=out)
    for line in next_steps(yaml_path):
        print(line, file=out)
    return 0


def _channel(name, t, u, y, runs, notes, prior, args, out_dir, source, read_notes, several):
    """
    Identify one channel and write its files; return ``(fit, metrics, lines)``.

    Runs in a worker of :func:`preisach_ff.app.parallel.map_channels` with
    ``--jobs`` > 1; ``lines`` are what ``identify`` prints of the channel, and
    ``fit`` comes back without its ``prediction`` (the files are written here).
    """
    try:
        fit = identification.identify(
            u, y, mesh=args.mesh, mode=args.mode, holdout=args.holdout,
            input_range=args.input_range, output_range=args.output_range,
            leave_out_start=not args.keep_start, progress=None if several else _progress,
            prior=prior, runs=runs, between_runs=args.between_runs)
    except IdentificationError as err:
        raise IdentificationError(f'{name}: {err}' if several else str(err)) from None
    target = os.path.join(out_dir, name) if several else out_dir
    os.makedirs(target, exist_ok=True)
    path = os.path.join(target, 'density.npy')
    np.save(path, fit.weights)
    m = dict(fit.metrics, channel=name, recording=source, density=path,
             notes=read_notes + notes + fit.notes,
             prior_file=os.path.abspath(args.prior) if args.prior else None)
    if args.validate:
        m.update(_validate(args.validate, args, name, fit))
    with open(os.path.join(target, 'metrics.json'), 'w') as f:
        json.dump(m, f, indent=2)
    if not args.no_figures:
        from . import plots
        plots.plot_identification(target, name, t, u, y, fit, fit.preisach_model())
    lines = [f'{name}: {note}' for note in notes + fit.notes]
    lines.append(
        f'{name}: mesh {fit.mesh} {fit.mode}, reversible part {m["reversible"]} '
        f'({m["reversible_share"]:.1%} of the output range), {m["samples_fit"]} '
        f'samples fitted (rms {m["fit_rms"]:.3e}), {m["samples_validation"]} held out '
        f'(rms {_fmt(m["validation_rms"])}, max {_fmt(m["validation_max_abs"])}; a '
        f'straight line: rms {_fmt(m["baseline_rms"])}), input range '
        f'{_fmt_range(fit.input_range)}, output range {_fmt_range(fit.output_range)}, '
        f'informed share {m["informed_share"]:.2f}, {m["wall_time_s"]:.2f} s')
    if m['prior']:
        verdict = 'kept the prior' if m['kept_prior'] else 'fitted toward the prior'
        lines.append(f'{name}: {verdict}: held-out rms {_fmt(m["candidate_validation_rms"])} '
                     f'(fit) vs {_fmt(m["prior_validation_rms"])} (prior)')
    if 'validate_rms' in m:
        lines.append(f'{name}: on {args.validate}: rms {m["validate_rms"]:.3e}, max '
                     f'{m["validate_max_abs"]:.3e} over {m["validate_samples"]} samples')
    return dataclasses.replace(fit, prediction=fit.prediction[:0]), m, lines


def _command(argv0):
    """Return how the user runs ``preisach-ff`` here (``ros2 run`` in a colcon workspace)."""
    if os.sep + os.path.join('lib', 'preisach_ff') + os.sep in os.path.abspath(argv0):
        return 'ros2 run preisach_ff preisach-ff'   # ament_python: not on PATH
    return argv0 if os.path.basename(argv0) == 'preisach-ff' else 'preisach-ff'


def next_steps(yaml_path, argv0=None):
    """
    Return the lines that say which file to hand where after ``identify``.

    The compensator's model is in ``identified.yaml``: offline with ``simulate``
    (the identified file first, then the experiment's file with the actuator as
    plant and the reference), live with ``closed_loop.launch.py model:=``
    (the compensator's model keys from it, the rest from ``config:=``), or the
    compensator alone on the actuator with ``--params-file``.  ``argv0``
    (default ``sys.argv[0]``) says how ``preisach-ff`` was run, and so how to run it again.
    """
    command = _command(sys.argv[0] if argv0 is None else argv0)
    return [
        'next, the compensator with this model (the plant and reference from your experiment '
        'file):',
        f'  check offline: {command} simulate {yaml_path} <experiment.yaml>',
        '  run live:      ros2 launch preisach_ff closed_loop.launch.py '
        f'model:={yaml_path} config:=<experiment.yaml>',
        '  on hardware:   ros2 run preisach_ff compensator --ros-args --params-file '
        f'{yaml_path}']


def _progress(iterable, total):
    """Wrap the candidate meshes in a progress bar (shown on a terminal only)."""
    from tqdm import tqdm
    return tqdm(iterable, total=total, unit='mesh', mininterval=0.5, disable=None,
                file=sys.stderr)


def _fmt(v):
    return '-' if v is None else f'{v:.3e}'


def _fmt_range(r):
    return f'[{r[0]:.6g}, {r[1]:.6g}]'
