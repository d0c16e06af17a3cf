"""
``preisach-ff``: the package's command for people.

Subcommands: ``simulate`` (the closed loop offline), ``figures`` (every figure
of the paper and two beyond it), ``demo`` (the closed loop on ROS 2 processes),
``analyze`` (metrics and figures of an MCAP recording) and ``identify`` (a
Preisach density from a recording).
"""

import argparse
import os
import sys

from .. import __version__
from ..experiment import params_file, schema
from ..experiment.contract import TOPICS
from .report import FIGURES, PER_CHANNEL_FIGURES, print_models, print_summary, write_results

__all__ = ['main', 'build_parser']


def _progress(iterable, total):
    from tqdm import tqdm
    return tqdm(iterable, total=total, unit='sample', mininterval=0.5, disable=None)


#: Options of a closed-loop run only: an open-loop run (publish_as: command) has no
#: compensator and draws no figures.
_CLOSED_LOOP_OPTIONS = ('method', 'gain', 'max_step', 'figures')


def _simulate(args):
    from ..experiment import simulation
    from ..experiment.run import run_info
    from ..io import runfile
    out_dir = args.out or os.path.join('runs', os.path.splitext(
        os.path.basename(args.config[-1]))[0])
    config = args.config[0]
    if len(args.config) > 1:   # applied in order into one file, the run's parameters
        doc = params_file.merge_files(args.config)
        os.makedirs(out_dir, exist_ok=True)
        config = os.path.join(out_dir, 'parameters.yaml')
        with open(config, 'w') as f:
            f.write('# ' + ' + '.join(args.config) + ', as preisach-ff simulate applied them\n')
            params_file.dump_file(doc, f)
    params = params_file.load_file(config)
    open_loop = params['reference_generator']['publish_as'] == 'command'
    given = [name for name in _CLOSED_LOOP_OPTIONS if getattr(args, name) is not None]
    if open_loop and given:
        print(f'preisach-ff simulate: {", ".join("--" + n.replace("_", "-") for n in given)} '
              'cannot apply: publish_as: command drives the plant open loop (no compensator, '
              'no figures); --mode and --mesh apply to the plant', file=sys.stderr)
        return 2
    params = simulation.apply_overrides(params, args.mode, args.method, args.gain,
                                        args.mesh, args.max_step)
    progress = None if args.quiet else _progress
    recording = os.path.join(out_dir, 'run.mcap')
    if open_loop:
        channels, t, u, y = simulation.open_loop(params, progress=progress)
        path = runfile.write_open_loop(recording, channels, t, u, y,
                                       runfile.experiment_metadata(config, run_info(params)))
        print(f'open-loop run (publish_as: command), {len(t)} samples; recording {path}')
        return 0
    if params.get('online_identifier') is not None:     # its files go with the results
        ident = params['online_identifier']
        ident['out_dir'] = os.path.join(out_dir, ident['out_dir'])
    run = simulation.simulate(params, progress=progress)
    results = write_results(out_dir, run, config, figures=args.figures)
    print_summary(results)
    print_models(run)
    print(f'wall time {run.wall_time_s:.2f} s for {run.t[-1]:g} s simulated; '
          f'results in {out_dir}')
    path = runfile.write_run(recording, run, runfile.experiment_metadata(config, run.info))
    print(f'recording {path}')
    return 0


def _identify(args):
    from . import identify
    return identify.run(args)


def _analyze(args):
    from ..io import run_reader
    topics = {'reference': args.reference, 'state': args.state, 'output': args.output}
    try:
        replay = run_reader.replay(args.recording, topics=topics)
    except run_reader.RecordingError as err:
        print(f'preisach-ff analyze: {err}', file=sys.stderr)
        return 1
    run = replay.run
    recording = os.path.normpath(args.recording)
    out_dir = args.out or (os.path.join(recording, 'analysis') if os.path.isdir(recording)
                           else os.path.splitext(recording)[0])
    results = write_results(out_dir, run, run.info.get('config_path') or args.recording,
                            extra={'recording': os.path.abspath(args.recording),
                                   **replay.report()}, figures=args.figures)
    print_summary(results)
    print_models(run)
    for line in replay.describe():
        print(line)
    print(f'results in {out_dir}')
    if args.strict and not replay.complete:
        print(f'preisach-ff analyze: {replay.pairing.missing} samples missing'
              f'{", recording truncated" if replay.recording.truncated else ""} (--strict)',
              file=sys.stderr)
        return 1
    return 0


def _figures(args):
    from . import figures
    for path in figures.generate(args.out, quick=args.quick):
        print(path)
    return 0


def _demo(args):
    from . import demo
    return demo.run(args)


def _figures_argument(p):
    p.add_argument('--figures', choices=FIGURES,
                   help='all: the figures of every channel (and summary.png for several); '
                   'summary: summary.png only (the error distribution over the channels and '
                   'the worst channels); none: no figures (default: all up to '
                   f'{PER_CHANNEL_FIGURES} channels, summary above)')


def build_parser():
    """Return the argument parser of ``preisach-ff``."""
    parser = argparse.ArgumentParser(
        prog='preisach-ff', description='Inversion-free feedforward hysteresis compensation '
        'with a Preisach model (Ruderman, ECC 2023).')
    parser.add_argument('--version', action='version', version=f'preisach_ff {__version__}')
    sub = parser.add_subparsers(dest='command', required=True)

    p = sub.add_parser('simulate', help='run the closed loop offline from a parameters file',
                       description='Run reference -> compensator -> command -> plant offline '
                       'from a ROS 2 parameters file; write metrics.json, figures and the '
                       'run.mcap a live run records (ROS-free).  With reference_generator '
                       'publish_as: command the signal drives the plant open loop and only '
                       'run.mcap (/commands, /output) is written; --method, --gain, '
                       '--max-step and --figures are refused there (exit 2).')
    p.add_argument('config', nargs='+', help='ROS 2 parameters file(s) (e.g. '
                   'config/paper_uniform_chirp.yaml); several are applied in order, as '
                   'several --params-file are (a later entry wins), and written merged to '
                   '<out>/parameters.yaml')
    p.add_argument('--out', help='output directory (default runs/<last config name>)')
    p.add_argument('--mode', choices=('discrete', 'continuous'),
                   help='model and plant evaluation mode')
    p.add_argument('--method', choices=('explicit', 'implicit', 'inverse'),
                   help='compensator integration method')
    p.add_argument('--gain', type=float, help='integral gain K (1/s)')
    p.add_argument('--mesh', type=int, help='mesh size n of model and plant')
    p.add_argument('--max-step', type=float, help='largest explicit step h (s)')
    _figures_argument(p)
    p.add_argument('--quiet', action='store_true', help='no progress bar')
    p.set_defaults(func=_simulate)

    p = sub.add_parser('figures', help="regenerate the paper's figures",
                       description='Regenerate Figs. 2 and 4-8 of the paper and the '
                       'discrete-vs-continuous figures beyond it.')
    p.add_argument('--out', default='figures', help='output directory (default figures)')
    p.add_argument('--quick', action='store_true',
                   help='shorter runs and a coarser mesh (for tests)')
    p.set_defaults(func=_figures)

    p = sub.add_parser('analyze', help='metrics and figures of an MCAP recording',
                       description='Pair reference, compensator state and plant output of an '
                       'MCAP recording (the recorder node, simulate, or ros2 bag record -s '
                       'mcap) by stamp, count what is missing, and write the metrics.json '
                       'and figures of simulate.  Only these three topics are decoded.')
    p.add_argument('recording', help='an .mcap file or a bag directory (metadata.yaml and '
                   'split .mcap files)')
    p.add_argument('--out', help='output directory (default: the file path without .mcap, '
                   'or <bag directory>/analysis)')
    for role in ('reference', 'state', 'output'):
        p.add_argument(f'--{role}', metavar='TOPIC',
                       help=f'recorded {role} topic (default {TOPICS[role].recorded}, also '
                       'found under a namespace)')
    p.add_argument('--strict', action='store_true',
                   help='exit 1 when any sample is missing (references, commands, outputs)')
    _figures_argument(p)
    p.set_defaults(func=_analyze)

    p = sub.add_parser('identify', help='identify a Preisach density from a recording',
                       description='Fit the Preisach density of an actuator (non-negative '
                       'least squares over the switched cells) from an .mcap file, a bag '
                       'directory or a CSV of u,y / t,u,y; write density.npy, identified.yaml '
                       '(compensator and plant_simulator parameters), metrics.json and '
                       'figures.  Bad input: one line and exit status 2.')
    from . import identify
    identify.add_arguments(p)
    p.set_defaults(func=_identify)

    p = sub.add_parser('demo', help='run the closed loop on ROS 2 processes',
                       description='Start plant, compensator, recorder and reference '
                       'generator as ROS 2 processes on a private localhost domain and '
                       'report the tracking error.')
    from . import demo
    demo.add_arguments(p)
    p.set_defaults(func=_demo)
    return parser


def main(argv=None):
    """Entry point of ``preisach-ff``."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except schema.ConfigError as err:
        print(f'preisach-ff {args.command}: bad parameter {err}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == '__main__':
    sys.exit(main())
