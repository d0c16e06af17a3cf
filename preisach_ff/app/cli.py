"""
``preisach-ff``: the package's command for people.

Subcommands: ``simulate`` (the closed loop offline), ``figures`` (every figure
of the paper and two beyond it), ``demo`` (the closed loop on ROS 2 processes)
and ``analyze`` (metrics and figures of an MCAP recording).
"""

import argparse
import os
import sys

from .. import __version__
from ..experiment import schema
from .report import print_summary, write_results

__all__ = ['main', 'build_parser']


def _progress(iterable, total):
    from tqdm import tqdm
    return tqdm(iterable, total=total, unit='sample', mininterval=0.5, disable=None)


def _simulate(args):
    from ..experiment import simulation
    params = schema.load_file(args.config)
    params = simulation.apply_overrides(params, args.mode, args.method, args.gain,
                                        args.mesh, args.max_step)
    run = simulation.simulate(params, progress=None if args.quiet else _progress)
    out_dir = args.out or os.path.join('runs', os.path.splitext(
        os.path.basename(args.config))[0])
    results = write_results(out_dir, run, args.config)
    print_summary(results)
    print(f'wall time {run.wall_time_s:.2f} s for {run.t[-1]:g} s simulated; '
          f'results in {out_dir}')
    try:
        from ..io import runfile
        path = runfile.write_run(os.path.join(out_dir, 'run.mcap'), run,
                                 runfile.experiment_metadata(args.config, run.info))
        print(f'recording {path}')
    except ImportError as err:   # rclpy serializes the messages
        print(f'no MCAP recording written: {err}', file=sys.stderr)
    return 0


def _analyze(args):
    from ..io import run_reader
    try:
        run = run_reader.load(args.recording)
    except run_reader.RecordingError as err:
        print(f'preisach-ff analyze: {err}', file=sys.stderr)
        return 1
    out_dir = args.out or os.path.splitext(args.recording)[0]
    results = write_results(out_dir, run, run.info.get('config_path') or args.recording,
                            extra={'recording': os.path.abspath(args.recording)})
    print_summary(results)
    print(f'results in {out_dir}')
    return 0


def _figures(args):
    from . import figures
    for path in figures.generate(args.out, quick=args.quick):
        print(path)
    return 0


def _demo(args):
    from . import demo
    return demo.run(args)


def build_parser():
    """Return the argument parser of ``preisach-ff``."""
    parser = argparse.ArgumentParser(
        prog='preisach-ff', description='Inversion-free feedforward hysteresis compensation '
        'with a Preisach model (Ruderman, ECC 2023).')
    parser.add_argument('--version', action='version', version=f'preisach_ff {__version__}')
    sub = parser.add_subparsers(dest='command', required=True)

    p = sub.add_parser('simulate', help='run the closed loop offline from a parameters file',
                       description='Run reference -> compensator -> command -> plant offline '
                       'from a ROS 2 parameters file; write metrics.json and figures.')
    p.add_argument('config', help='ROS 2 parameters file (e.g. config/paper_uniform_chirp.yaml)')
    p.add_argument('--out', help='output directory (default runs/<config name>)')
    p.add_argument('--mode', choices=('discrete', 'continuous'),
                   help='model and plant evaluation mode')
    p.add_argument('--method', choices=('explicit', 'implicit', 'inverse'),
                   help='compensator integration method')
    p.add_argument('--gain', type=float, help='integral gain K (1/s)')
    p.add_argument('--mesh', type=int, help='mesh size n of model and plant')
    p.add_argument('--max-step', type=float, help='largest explicit step h (s)')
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
                       'mcap) and write the metrics.json and figures of simulate.')
    p.add_argument('recording', help='the .mcap file')
    p.add_argument('--out', help='output directory (default: the recording path without .mcap)')
    p.set_defaults(func=_analyze)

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
