"""
``preisach-ff``: the package's command for people.

Subcommands, one module each in :mod:`preisach_ff.app`: ``simulate`` (the
closed loop offline), ``figures`` (every figure of the paper and two beyond it),
``demo`` (the closed loop on ROS 2 processes), ``analyze`` (metrics and figures
of a recording), ``identify`` (a Preisach density from a recording) and
``load-model`` (a running node's model from a file, in one request); this
module only builds the parser and dispatches.
"""

import argparse
import sys

from .. import __version__
from ..experiment import schema

__all__ = ['main', 'build_parser']


def _figures(args):
    from . import figures
    for path in figures.generate(args.out, quick=args.quick):
        print(path)
    return 0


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
    from . import simulate
    simulate.add_arguments(p)
    p.set_defaults(func=simulate.run)

    p = sub.add_parser('figures', help="regenerate the paper's figures",
                       description='Regenerate Figs. 2 and 4-8 of the paper and the '
                       'discrete-vs-continuous figures beyond it.')
    p.add_argument('--out', default='figures', help='output directory (default figures)')
    p.add_argument('--quick', action='store_true',
                   help='shorter runs and a coarser mesh (for tests)')
    p.set_defaults(func=_figures)

    p = sub.add_parser('analyze', help='metrics and figures of a recording',
                       description='Pair reference, compensator state and plant output of a '
                       'recording (the recorder node, simulate, or ros2 bag record: any '
                       'rosbag2 bag, mcap or sqlite3 storage, split or compressed) by stamp, '
                       'count what is missing, and write the metrics.json and figures of '
                       'simulate.  Only these three topics are decoded.')
    from . import analyze
    analyze.add_arguments(p)
    p.set_defaults(func=analyze.run)

    p = sub.add_parser('identify', help='identify a Preisach density from a recording',
                       description='Fit the Preisach density of an actuator (non-negative '
                       'least squares over the switched cells) from a rosbag2 bag (mcap or '
                       'sqlite3), an .mcap or .db3 file or a CSV of u,y / t,u,y; write '
                       'density.npy, identified.yaml '
                       '(compensator and plant_simulator parameters), metrics.json and '
                       'figures.  Bad input: one line and exit status 2.')
    from . import identify
    identify.add_arguments(p)
    p.set_defaults(func=identify.run)

    p = sub.add_parser('demo', help='run the closed loop on ROS 2 processes',
                       description='Start plant, compensator, recorder and reference '
                       'generator as ROS 2 processes on a private localhost domain and '
                       'report the tracking error.')
    from . import demo
    demo.add_arguments(p)
    p.set_defaults(func=demo.run)

    p = sub.add_parser('load-model', help="set a running node's model from a file, atomically",
                       description="Send the model keys of a parameters file (e.g. identify's "
                       'identified.yaml) to a running compensator in one '
                       'SetParametersAtomically request: it takes all of them or none.  Print '
                       'what the node did (swapped, refused with its reason, set back); exit '
                       '0 when it runs the model, 1 when it refused it or did not answer, 2 '
                       'for a file that is unusable (not YAML, no model key, a bad value).')
    from . import load_model
    load_model.add_arguments(p)
    p.set_defaults(func=load_model.run)
    return parser


def main(argv=None):
    """Entry point of ``preisach-ff``; a bad parameter or a file it cannot write: status 2."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except schema.ConfigError as err:
        print(f'preisach-ff {args.command}: bad parameter {err}', file=sys.stderr)
        return 2
    except OSError as err:     # e.g. an --out that cannot be made: one line, no traceback
        where = f': {err.filename}' if err.filename else ''
        print(f'preisach-ff {args.command}: {err.strerror or err}{where}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == '__main__':
    sys.exit(main())
