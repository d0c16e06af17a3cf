"""
``preisach-ff simulate``: the closed loop offline, from a ROS 2 parameters file.

Runs reference -> compensator -> command -> plant in one process
(:func:`preisach_ff.experiment.simulation.simulate`) and writes into ``--out``
the ``metrics.json`` and figures of :mod:`preisach_ff.app.report` and
``run.mcap``, recorded as the nodes publish it
(:func:`preisach_ff.io.recording.write_run`), so ``preisach-ff analyze``
serves live and offline runs alike.  With ``reference_generator`` ``publish_as:
command`` the signal drives the plant open loop
(:func:`~preisach_ff.experiment.simulation.open_loop`) and only ``run.mcap``
(``/commands``, ``/output``) is written; ``--method``, ``--gain``,
``--max-step`` and ``--figures`` are refused there (exit 2).  Several
parameters files are applied in order and written merged to
``<out>/parameters.yaml``.
"""

import os
import sys

from ..experiment import params_file
from .plots import FIGURES, PER_CHANNEL_FIGURES
from .report import print_models, print_summary, write_results

__all__ = ['add_arguments', 'add_figures_argument', 'run']

#: Options of a closed-loop run only: an open-loop run (publish_as: command) has no
#: compensator and draws no figures.
_CLOSED_LOOP_OPTIONS = ('method', 'gain', 'max_step', 'figures')


def add_figures_argument(p):
    """Add ``--figures`` (:data:`~preisach_ff.app.plots.FIGURES`) to an argparse parser."""
    p.add_argument('--figures', choices=FIGURES,
                   help='all: the figures of every channel (and summary.png for several); '
                   'summary: summary.png only (the error distribution over the channels and '
                   'the worst channels); none: no figures (default: all up to '
                   f'{PER_CHANNEL_FIGURES} channels, summary above)')


def add_arguments(p):
    """Add the arguments of ``preisach-ff simulate`` to an argparse parser."""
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
    add_figures_argument(p)
    p.add_argument('--quiet', action='store_true', help='no progress bar')


def _progress(iterable, total):
    from tqdm import tqdm
    return tqdm(iterable, total=total, unit='sample', mininterval=0.5, disable=None)


def run(args):
    """Run ``preisach-ff simulate``; return the exit status (2 for options that cannot apply)."""
    from ..experiment import simulation
    from ..experiment.run import run_info
    from ..io import recording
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
    params = params_file.load_config(config)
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
    path = os.path.join(out_dir, 'run.mcap')
    if open_loop:
        channels, t, u, y = simulation.open_loop(params, progress=progress)
        recording.write_pairs(path, channels, t, u, y,
                              recording.experiment_metadata(config, run_info(params)))
        print(f'open-loop run (publish_as: command), {len(t)} samples; recording {path}')
        return 0
    if params.get('online_identifier') is not None:     # its files go with the results
        ident = params['online_identifier']
        ident['out_dir'] = os.path.join(out_dir, ident['out_dir'])
    run_ = simulation.simulate(params, progress=progress)
    results = write_results(out_dir, run_, config, figures=args.figures)
    print_summary(results)
    print_models(run_)
    print(f'wall time {run_.wall_time_s:.2f} s for {run_.t[-1]:g} s simulated; '
          f'results in {out_dir}')
    recording.write_run(path, run_, recording.experiment_metadata(config, run_.info))
    print(f'recording {path}')
    return 0
