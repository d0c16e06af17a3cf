"""
``preisach-ff analyze``: the metrics and figures of a recorded closed-loop run.

RECORDING is any rosbag2 bag directory (mcap or sqlite3 storage, split, with
file or message compression) or an ``.mcap``/``.db3`` file: what the recorder
node, ``preisach-ff simulate``, ``preisach-ff demo`` or ``ros2 bag record``
wrote.  Only the reference, compensator state and plant output are decoded
(:func:`preisach_ff.io.recording.read_run`), paired by stamp
(:mod:`preisach_ff.experiment.pairing`), every missing sample counted; the
``metrics.json`` and figures are those of ``preisach-ff simulate``
(:mod:`preisach_ff.app.report`) with the loss counts.  Exit status 1 for a
recording that cannot be read, and with ``--strict`` when any sample is missing.
"""

import os
import sys

from ..experiment.contract import TOPICS
from .report import print_models, print_summary, write_results
from .simulate import add_figures_argument

__all__ = ['add_arguments', 'run']


def add_arguments(p):
    """Add the arguments of ``preisach-ff analyze`` to an argparse parser."""
    p.add_argument('recording', help='a rosbag2 bag directory (mcap or sqlite3 storage) or '
                   'an .mcap or .db3 file')
    p.add_argument('--out', help='output directory (default: the file path without its '
                   'extension, or <bag directory>/analysis)')
    for role in ('reference', 'state', 'output'):
        p.add_argument(f'--{role}', metavar='TOPIC',
                       help=f'recorded {role} topic (default {TOPICS[role].recorded}, also '
                       'found under a namespace)')
    p.add_argument('--strict', action='store_true',
                   help='exit 1 when any sample is missing (references, commands, outputs)')
    add_figures_argument(p)


def run(args):
    """Run ``preisach-ff analyze``; return the exit status."""
    from ..io.recording import read_run, RecordingError
    topics = {'reference': args.reference, 'state': args.state, 'output': args.output}
    try:
        run_ = read_run(args.recording, topics=topics)
    except RecordingError as err:
        print(f'preisach-ff analyze: {err}', file=sys.stderr)
        return 1
    path = os.path.normpath(args.recording)
    out_dir = args.out or (os.path.join(path, 'analysis') if os.path.isdir(path)
                           else os.path.splitext(path)[0])
    results = write_results(out_dir, run_, run_.info.get('config_path') or args.recording,
                            extra={'recording': os.path.abspath(args.recording),
                                   **({'model': run_.info['model_path']}
                                      if run_.info.get('model_path') else {}),
                                   **run_.accounting()}, figures=args.figures)
    print_summary(results)
    print_models(run_)
    for line in run_.describe():
        print(line)
    print(f'results in {out_dir}')
    if args.strict and not run_.complete:
        print(f'preisach-ff analyze: {run_.losses.missing} samples missing'
              f'{", recording truncated" if run_.source.truncated else ""} (--strict)',
              file=sys.stderr)
        return 1
    return 0
