"""
``preisach-ff identify``: a Preisach model of an actuator from any recording.

RECORDING is an ``.mcap`` file, a rosbag2 bag directory (``metadata.yaml`` and
split ``.mcap`` files) or a CSV file whose header names the columns ``u,y`` or
``t,u,y`` (rows in time order).  Commands are ``std_msgs/Float64MultiArray``
(one value per channel, in the ``channels`` order of the recording's
``preisach_ff`` metadata) or ``sensor_msgs/JointState``; outputs are
``JointState`` or ``Float64MultiArray``.  Without ``--delay`` a command pairs
with the output of its stamp (the plant simulator stamps its output with the
stamp the command carries, :mod:`preisach_ff.experiment.contract`), else the
k-th output answers the k-th command when their counts agree; with ``--delay``,
or when neither applies, each command at log time ``t`` takes the output
interpolated at ``t + delay``.  Rows with NaN/Inf are dropped and counted; more
than :data:`MAX_NONFINITE` of them refuse the recording.

The model is ``y = H[u] + R(u)``, a Preisach plane and a reversible part (see
:mod:`preisach_ff.core.identification`; mesh and penalties chosen on held-out
data).  Writes to ``--out``: ``density.npy`` (per channel), ``identified.yaml``
(a ROS 2 parameters file with ``compensator`` and ``plant_simulator`` sections
using the identified density with absolute paths, ``mesh: M``, the
identification mesh, and ``reversible``, the pieces of ``R``), ``metrics.json``
(with every candidate tried, ``search``, and the straight line's held-out
error, ``baseline_rms``) and the figures ``density.png`` (the plane and ``R``),
``validation.png`` and ``loops.png``.  Several channels get one identification each, in
``<out>/<channel>/``, and one ``identified.yaml`` with per-channel sections.
Bad input: one line on stderr and exit status 2.
"""

import json
import os
import sys

import numpy as np

from ..core import identification
from ..core.identification import IdentificationError
from ..experiment import params_file, schema

__all__ = ['add_arguments', 'run', 'read_pairs', 'open_loop', 'launch_plan', 'MAX_NONFINITE',
           'RECORDED']

#: Largest share of NaN/Inf rows that are dropped; more refuse the recording.
MAX_NONFINITE = 0.01

_COMMAND_TYPES = ('std_msgs/msg/Float64MultiArray', 'sensor_msgs/msg/JointState')

#: Topics an identification run records.
RECORDED = ['commands', 'output', '/diagnostics']


def add_arguments(p):
    """Add the options of ``preisach-ff identify`` to an argparse parser."""
    p.add_argument('recording', help='.mcap file, rosbag2 bag directory, or CSV with a header '
                   'u,y or t,u,y')
    p.add_argument('--out', required=True, help='output directory')
    p.add_argument('--command-topic', default='/commands',
                   help='command topic (Float64MultiArray or JointState; default /commands)')
    p.add_argument('--output-topic', default='/output',
                   help='output topic (JointState or Float64MultiArray; default /output)')
    p.add_argument('--channel', help='channel name (joint name, or the name in the recorded '
                   'channels for Float64MultiArray) or element index; default every channel '
                   '(for a CSV: the name of its channel, default actuator)')
    p.add_argument('--delay', type=float, help='sensor delay (s): a command at t pairs with '
                   'the output at t + delay (default: pair by message order)')
    p.add_argument('--mesh', type=int, help='identification mesh M (default: the best of '
                   f'{", ".join(map(str, identification.MESHES))} on held-out data)')
    p.add_argument('--mode', choices=('continuous', 'discrete'), default='continuous',
                   help='model to fit (default continuous: a discrete model on a coarse '
                   'mesh is a staircase with steps of 2/M of the input range)')
    p.add_argument('--holdout', type=float, default=0.2,
                   help='fraction at the end kept for validation (default 0.2)')
    p.add_argument('--validate', metavar='REC', help='a second recording to report the '
                   'prediction error on')
    p.add_argument('--input-range', type=float, nargs=2, metavar=('MIN', 'MAX'),
                   help='input range mapped onto the plane (default: the input extremes)')
    p.add_argument('--output-range', type=float, nargs=2, metavar=('MIN', 'MAX'),
                   help='output range at saturation (default: fitted)')
    p.add_argument('--keep-start', action='store_true',
                   help='keep the samples before the input first reaches both extremes '
                   '(default: left out, the initial memory is unknown there)')
    p.add_argument('--no-figures', action='store_true', help='write no figures')


# ---------------------------------------------------------------------------- excitation
def open_loop(config, path, progress=None):
    """
    Drive the simulated plants of a parameters file open loop; record it as a live run.

    The offline twin of ``launch/identify.launch.py``: the reference generator's
    signal (``publish_as: command``) is the command of every channel, sampled at
    its rate, each answered by one plant output.  Writes ``/commands``
    (``Float64MultiArray``, stamp in the layout label) and ``/output``
    (``JointState``) with the ``preisach_ff`` metadata record to the MCAP
    ``path`` and returns ``(path, samples)``.
    """
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension, MultiArrayLayout

    from ..experiment import build, contract
    from ..io.mcap_writer import McapRecorder
    from ..io.runfile import experiment_metadata
    params = params_file.load_file(config)
    ref = params['reference_generator']
    plants = build.build_plants(params['plant_simulator'])
    signal = build.build_signal(ref)
    names = list(params['plant_simulator']['channels'])
    count = build.sample_count(ref)
    values = np.asarray(signal(np.arange(count) / ref['rate']), dtype=float).tolist()
    commands, output = (contract.TOPICS[role].recorded for role in ('commands', 'output'))
    indices = range(count) if progress is None else progress(range(count), count)
    with McapRecorder(path) as recorder:
        recorder.add_channel(commands, contract.TOPICS['commands'].type_name)
        recorder.add_channel(output, contract.TOPICS['output'].type_name)
        recorder.add_metadata(contract.METADATA_NAME, experiment_metadata(config, {}))
        for k in indices:
            stamp = int(round(k * 1e9 / ref['rate']))
            u = [values[k]] * len(names)
            y = [plants[name].step(k / ref['rate'], u[0]) for name in names]
            cmd = Float64MultiArray(data=u, layout=MultiArrayLayout(dim=[MultiArrayDimension(
                label=contract.command_label(stamp), size=len(names), stride=len(names))]))
            out = JointState(name=names, position=y)
            contract.set_stamp(out.header.stamp, stamp)
            recorder.write(commands, serialize_message(cmd), stamp, stamp)
            recorder.write(output, serialize_message(out), stamp, stamp)
        return recorder.path, count


def launch_plan(config, plant='true', output='.'):
    """
    Check the arguments of ``launch/identify.launch.py``; return the nodes to start.

    Returns ``[(executable, parameters), ...]`` in start order: the plant
    simulator (unless ``plant`` is false: a real actuator driver answers), the
    recorder of :data:`RECORDED` and the reference generator, whose exit ends
    the launch.  The parameters file must pass the checks of
    :func:`preisach_ff.app.launch_support.check_config` and have
    ``publish_as: command``; raises ``LaunchError`` with the reason otherwise.
    Density and CSV paths relative to the parameters file are passed as absolute
    paths in a second parameters file (in the system's temporary directory).
    """
    from . import launch_support
    path = os.path.abspath(config) if config else config
    params = launch_support.check_config(path)
    if params['reference_generator']['publish_as'] != 'command':
        raise launch_support.LaunchError(
            f'config:={config}: reference_generator.publish_as must be command for an '
            'identification run (the signal drives the actuator open loop)')
    with_plant = launch_support.check_flag('plant', plant)
    recorder = {'output': launch_support.check_output(output), 'experiment': path,
                'topics': RECORDED}

    def files(node):
        # File paths as load_file resolved them (relative to the parameters file), in a
        # second parameters file of the node's own section (a -p override or a launch
        # dict is a /** entry, which the node's section of the first file beats).
        found = {k: v for k, v in params[node].items() if k.rpartition('.')[2] in
                 ('density', 'csv_path') and isinstance(v, str) and os.path.isabs(v)}
        if not found:
            return [path]
        import tempfile
        with tempfile.NamedTemporaryFile('w', prefix=f'identify_{node}_', suffix='.yaml',
                                         delete=False) as f:
            params_file.dump_file({node: {'ros__parameters': found}}, f)
        return [path, f.name]
    return ([('plant_simulator', files('plant_simulator'))] if with_plant else []) + [
        ('recorder', [recorder]), (launch_support.GENERATOR, files(launch_support.GENERATOR))]


# ---------------------------------------------------------------------------- reading
def _csv(path, delay, channel):
    with open(path) as f:
        header = [h.strip().lower() for h in f.readline().split(',')]
    if 'u' not in header or 'y' not in header:
        raise IdentificationError(f'{path}: the CSV header must name the columns u,y or '
                                  f't,u,y (got {",".join(header)})')
    data = np.genfromtxt(path, delimiter=',', skip_header=1, ndmin=2)
    if data.size == 0:
        raise IdentificationError(f'{path}: no data rows')
    if data.shape[1] != len(header):
        raise IdentificationError(f'{path}: {data.shape[1]} columns in the rows but '
                                  f'{len(header)} in the header')
    u, y = data[:, header.index('u')], data[:, header.index('y')]
    if 't' not in header:
        if delay:
            raise IdentificationError(f'{path}: --delay needs a time column t')
        return {channel or 'actuator': (None, u, y)}
    t = data[:, header.index('t')]
    if delay:
        u, y, t = _shift(t, u, t, y, delay)
    return {channel or 'actuator': (t, u, y)}


def _shift(t_u, u, t_y, y, delay):
    """Pair each command at ``t`` with the output interpolated at ``t + delay``."""
    ok = np.isfinite(t_y) & np.isfinite(y)
    t_y, y = t_y[ok], y[ok]
    when = t_u + (delay or 0.0)
    inside = (when >= t_y[0]) & (when <= t_y[-1])
    return u[inside], np.interp(when[inside], t_y, y), t_u[inside]


def _recorded_channels(metadata):
    """Return the channels of the run's parameters file in the metadata record, or None."""
    from ..experiment.contract import METADATA_NAME
    text = metadata.get(METADATA_NAME, {}).get('config_yaml')
    try:
        params = params_file.load_text(text) if text else None
        return list(params['reference_generator']['channels']) if params else None
    except schema.ConfigError:
        return None


def _columns(messages, names):
    """
    Return ``(log_times_ns, stamps_ns, {name: values})`` of JointState/Float64MultiArray.

    Stamps are the header stamps of JointState and the command stamps of the
    layout labels (:func:`~preisach_ff.experiment.contract.command_stamp_ns`),
    -1 where a message has none.
    """
    from ..experiment import contract
    times = np.array([t for t, _ in messages], dtype=np.int64)
    stamps, out = [], {}
    for _, m in messages:
        if hasattr(m, 'name'):
            values = dict(zip(m.name, m.position))
            stamps.append(contract.stamp_ns(m.header.stamp))
        else:
            values = dict(zip(names, m.data))
            stamp = contract.command_stamp_ns(m)
            stamps.append(-1 if stamp is None else stamp)
        for name in names:
            out.setdefault(name, []).append(values.get(name, np.nan))
    return times, np.array(stamps, dtype=np.int64), {
        k: np.asarray(v, dtype=float) for k, v in out.items()}


def _pair_by_stamp(s_u, s_y):
    """Return index arrays pairing commands and outputs of equal stamps, or None if none do."""
    if np.all(s_u < 0) or np.all(s_y < 0):
        return None
    first = {}
    for j, stamp in enumerate(s_y.tolist()):
        first.setdefault(stamp, j)
    rows = [(i, first[stamp]) for i, stamp in enumerate(s_u.tolist())
            if stamp >= 0 and stamp in first]
    if not rows:
        return None
    return tuple(np.array(v, dtype=np.int64) for v in zip(*rows))


def _recording(path, args):
    from ..io.reader import RecordingError, open_recording, read_messages
    try:
        recording = open_recording(path)
        topics = (args.command_topic, args.output_topic)
        for topic, kinds in zip(topics, (_COMMAND_TYPES, _COMMAND_TYPES[::-1])):
            if topic in recording.topics and recording.topics[topic] not in kinds:
                raise IdentificationError(
                    f'{path}: {topic} is {recording.topics[topic]}, not {" or ".join(kinds)}; '
                    f'it has {recording.describe()}')
        recording, messages = read_messages(path, topics)
    except RecordingError as err:
        raise IdentificationError(str(err)) from None
    for file, reason in recording.truncated:
        print(f'preisach-ff identify: TRUNCATED recording {file}: {reason}; fitting what '
              'it holds', file=sys.stderr)
    commands, outputs = (messages[t] for t in topics)
    if not commands or not outputs:
        raise IdentificationError(f'{path}: no messages on '
                                  f'{args.command_topic if not commands else args.output_topic}; '
                                  f'it has {recording.describe()}')
    first = commands[0][1]
    if hasattr(first, 'name'):
        every = list(first.name)
    else:   # element names: the recorded channels, else the output's joint names
        width = len(first.data)
        every = next((names for names in (_recorded_channels(recording.metadata),
                                          list(getattr(outputs[0][1], 'name', [])))
                      if names and len(names) == width), [str(k) for k in range(width)])
    names = every
    if args.channel is not None:
        if args.channel in every:
            names = [args.channel]
        elif args.channel.isdigit() and int(args.channel) < len(every):
            names = [every[int(args.channel)]]
        else:
            raise IdentificationError(f'{path}: no channel {args.channel!r}; the commands '
                                      f'have {", ".join(every)}')
    t_u, s_u, u = _columns(commands, every)
    t_y, s_y, y = _columns(outputs, every)
    missing = [n for n in names if np.all(np.isnan(y[n]))]
    if missing:
        raise IdentificationError(f'{path}: {args.output_topic} has no {", ".join(missing)}; '
                                  f'it has {recording.describe()}')
    by_stamp = _pair_by_stamp(s_u, s_y) if args.delay is None else None
    pairs = {}
    t0 = t_u[0]
    for name in names:
        tu, ty = (t_u - t0) * 1e-9, (t_y - t0) * 1e-9
        if by_stamp is not None:       # the plant stamps its output with the command's
            i, j = by_stamp
            pairs[name] = (tu[i], u[name][i], y[name][j])
        elif args.delay is None and len(commands) == len(outputs):
            pairs[name] = (tu, u[name], y[name])
        else:
            uu, yy, tt = _shift(tu, u[name], ty, y[name], args.delay)
            pairs[name] = (tt, uu, yy)
    return pairs


def read_pairs(path, args):
    """
    Return ``{channel: (t or None, u, y)}`` of a recording (see the module docstring).

    Raises :class:`IdentificationError` naming what is missing or mismatched.
    """
    path = os.fspath(path)
    if os.path.isfile(path) and path.lower().endswith('.csv'):
        return _csv(path, args.delay, args.channel)
    return _recording(path, args)


def _finite(name, t, u, y, notes):
    """Drop NaN/Inf rows (counted); refuse more than :data:`MAX_NONFINITE` of them."""
    ok = np.isfinite(u) & np.isfinite(y) & (np.isfinite(t) if t is not None else True)
    bad = int(len(u) - ok.sum())
    if bad > MAX_NONFINITE * len(u):
        raise IdentificationError(f'{name}: {bad} of {len(u)} rows hold NaN/Inf (more than '
                                  f'{MAX_NONFINITE:.0%}): refusing the recording')
    if bad:
        notes.append(f'dropped {bad} of {len(u)} rows with NaN/Inf')
    return (None if t is None else t[ok]), u[ok], y[ok]


# ---------------------------------------------------------------------------- writing
def _sections(results):
    """Return the ``compensator`` and ``plant_simulator`` parameter sections."""
    channels = list(results)

    def keys(fit, path, node):
        out = {'density': path, 'mesh': int(fit.mesh), 'mode': fit.mode,
               'reversible': [0.0] if fit.reversible is None else
               [float(v) for v in fit.reversible],
               'input_range': [float(v) for v in fit.input_range],
               'output_range': [float(v) for v in fit.output_range]}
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


def _figures(out_dir, name, t, u, y, fit):
    from . import plots
    import matplotlib.pyplot as plt
    from ..core import density
    edges = density.edges(fit.mesh)
    lo, hi = fit.input_range
    scale = 0.5 * (hi - lo)
    e = lo + (edges + 1.0) * scale
    w = np.ma.masked_where(np.triu(np.ones_like(fit.weights), 1) > 0, fit.weights)
    fig, (ax, side) = plt.subplots(1, 2, figsize=(11, 4.5), layout='constrained',
                                   gridspec_kw={'width_ratios': [1.25, 1.0]})
    mesh = ax.pcolormesh(e, e, w, shading='flat', cmap='viridis')
    fig.colorbar(mesh, ax=ax, label='weight')
    share = fit.metrics['reversible_share']
    ax.set(xlabel='beta (input units)', ylabel='alpha (input units)', aspect='equal',
           title=f'{name}: density, M = {fit.mesh}, {fit.mode}, {1 - share:.1%} of the range')
    grid = np.linspace(lo, hi, 401)
    side.plot(grid, _model(fit).reversible_output(grid), color='C1')
    side.set(xlabel='input u', ylabel='R(u) (output units, about mid-range)',
             title=f'reversible part R ({share:.1%} of the output range)')
    side.grid(True, alpha=0.3)
    plots.save(fig, os.path.join(out_dir, 'density.png'))

    k = np.arange(len(u)) if t is None else t
    kept = slice(fit.start, None)
    val = slice(fit.split, None)
    pred = fit.prediction
    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    vk = k[val]
    pv = pred[fit.split - fit.start:]
    axes[0].plot(vk, y[val], lw=0.8, label='measured y')
    axes[0].plot(vk, pv, lw=0.8, ls='--', label='predicted y')
    axes[1].plot(vk, y[val] - pv, lw=0.6, color='C3', label='measured - predicted')
    axes[1].set_xlabel('sample' if t is None else 'time (s)')
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    axes[0].set_title(f'{name}: validation part ({len(vk)} samples)')
    plots.save(fig, os.path.join(out_dir, 'validation.png'))

    fig, ax = plt.subplots(figsize=(6, 5))
    ax.plot(u[kept], y[kept], lw=0.6, label='measured')
    ax.plot(u[kept], pred, lw=0.6, ls='--', label='predicted')
    ax.set(xlabel='command u', ylabel='output y', title=f'{name}: (u, y) loops')
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
    plots.save(fig, os.path.join(out_dir, 'loops.png'))


def _model(fit):
    """Return the :class:`~preisach_ff.core.preisach.PreisachModel` of a fit."""
    from ..core.preisach import PreisachModel
    return PreisachModel(fit.weights, mode=fit.mode, u_range=fit.input_range,
                         y_range=fit.output_range, reversible=fit.reversible)


def _validate(path, args, name, fit):
    """Return the prediction error of ``fit`` on a second recording (its own memory start)."""
    pairs = read_pairs(path, args)
    key = name if name in pairs else (next(iter(pairs)) if len(pairs) == 1 else None)
    if key is None:
        raise IdentificationError(f'{path}: no channel {name!r} to validate on')
    t, u, y = _finite(path, *pairs[key], [])
    model = _model(fit)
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


def _run(args, out):
    pairs = read_pairs(args.recording, args)
    out_dir = os.path.abspath(args.out)
    os.makedirs(out_dir, exist_ok=True)
    results, metrics = {}, {}
    for name, (t, u, y) in pairs.items():
        notes = []
        label = name if len(pairs) > 1 else os.path.basename(os.path.normpath(args.recording))
        t, u, y = _finite(label, t, u, y, notes)
        try:
            fit = identification.identify(
                u, y, mesh=args.mesh, mode=args.mode, holdout=args.holdout,
                input_range=args.input_range, output_range=args.output_range,
                leave_out_start=not args.keep_start, progress=_progress)
        except IdentificationError as err:
            raise IdentificationError(f'{label}: {err}' if len(pairs) > 1 else str(err)) \
                from None
        target = out_dir if len(pairs) == 1 else os.path.join(out_dir, name)
        os.makedirs(target, exist_ok=True)
        path = os.path.join(target, 'density.npy')
        np.save(path, fit.weights)
        m = dict(fit.metrics, channel=name, recording=os.path.abspath(args.recording),
                 density=path, notes=notes + fit.notes)
        if args.validate:
            m.update(_validate(args.validate, args, name, fit))
        with open(os.path.join(target, 'metrics.json'), 'w') as f:
            json.dump(m, f, indent=2)
        if not args.no_figures:
            _figures(target, name, t, u, y, fit)
        results[name], metrics[name] = (fit, path), m
        for note in m['notes']:
            print(f'{name}: {note}', file=out)
        print(f'{name}: mesh {fit.mesh} {fit.mode}, reversible part {m["reversible"]} '
              f'({m["reversible_share"]:.1%} of the output range), {m["samples_fit"]} '
              f'samples fitted (rms {m["fit_rms"]:.3e}), {m["samples_validation"]} held out '
              f'(rms {_fmt(m["validation_rms"])}, max {_fmt(m["validation_max_abs"])}; a '
              f'straight line: rms {_fmt(m["baseline_rms"])}), input range '
              f'{_fmt_range(fit.input_range)}, output range {_fmt_range(fit.output_range)}, '
              f'{m["wall_time_s"]:.2f} s', file=out)
        if 'validate_rms' in m:
            print(f'{name}: on {args.validate}: rms {m["validate_rms"]:.3e}, max '
                  f'{m["validate_max_abs"]:.3e} over {m["validate_samples"]} samples', file=out)
    yaml_path = os.path.join(out_dir, 'identified.yaml')
    with open(yaml_path, 'w') as f:
        f.write(f'# preisach-ff identify {os.path.abspath(args.recording)}\n'
                '# The densities are on the identification mesh (mesh: M); a model with '
                'another mesh\n# resamples them, each region keeping its weight.\n')
        params_file.dump_file(_sections(results), f)
    if len(pairs) > 1:
        with open(os.path.join(out_dir, 'metrics.json'), 'w') as f:
            json.dump({'channels': metrics}, f, indent=2)
    print(f'wrote {yaml_path}', file=out)
    return 0


def _progress(iterable, total):
    """Wrap the candidate meshes in a progress bar (shown on a terminal only)."""
    from tqdm import tqdm
    return tqdm(iterable, total=total, unit='mesh', mininterval=0.5, disable=None,
                file=sys.stderr)


def _fmt(v):
    return '-' if v is None else f'{v:.3e}'


def _fmt_range(r):
    return f'[{r[0]:.6g}, {r[1]:.6g}]'
