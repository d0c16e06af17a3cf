"""
One place per concept: light imports, the kernels' named columns and options, the signal table.

Each test pins a structural claim of ``docs/architecture.md`` that a change could
silently break: the parameter side imports no numerical code, every kernel
array column is named exactly once, the kernels run without numba's NRT (a
private numba option, see :func:`preisach_ff.core.kernels.jit_options`), and the
one signal dispatcher knows every signal kind.
"""

import inspect
import os
import subprocess
import sys

from lint_paths import REPO_ROOT
import pytest

from preisach_ff.core import kernels, signals
from preisach_ff.experiment import build, schema

#: Modules that pull in compiled or plotting code, never needed to read parameters.
NUMERICAL = ('numba', 'scipy', 'matplotlib', 'preisach_ff.core.kernels')


def _imported(modules, env=None):
    """Return the modules of NUMERICAL that importing ``modules`` loads (fresh process)."""
    code = (f'import importlib, sys\nfor m in {list(modules)!r}:\n'
            '    importlib.import_module(m)\n'
            f'print(",".join(m for m in {NUMERICAL!r} if m in sys.modules))\n')
    proc = subprocess.run([sys.executable, '-c', code], cwd=REPO_ROOT, capture_output=True,
                          text=True, timeout=120, env=env)
    assert proc.returncode == 0, proc.stderr
    return [m for m in proc.stdout.strip().split(',') if m]


def test_parameter_side_imports_nothing_numerical():
    """
    The schema, the files, the nodes' shared helpers, the CLI load neither numba nor plots.

    The CLI's parser imports every command's module (``--help``, ``analyze``: no kernels).
    """
    light = ['preisach_ff.experiment.schema', 'preisach_ff.experiment.params_file',
             'preisach_ff.ros.runtime', 'preisach_ff.ros.health', 'preisach_ff.ros.params',
             'preisach_ff.app.cli', 'preisach_ff.app.simulate', 'preisach_ff.app.analyze',
             'preisach_ff.app.identify', 'preisach_ff.app.demo']
    assert _imported(light) == []
    # the probe itself sees a numerical import
    assert 'numba' in _imported(['preisach_ff.core.compensator'])


def _widths():
    """Return ``{group: columns}`` of the arrays the kernels allocate."""
    info, cur, stk, _ = kernels.channel_arrays(2, 10, 1)
    cfg, integ = kernels.compensator_arrays(2)
    pcfg, pstate = kernels.plant_arrays(2)
    return {'INFO': info.shape[1], 'CUR': cur.shape[1], 'STK': stk.shape[2],
            'CFG': cfg.shape[1], 'INTEG': integ.shape[1], 'PCFG': pcfg.shape[1],
            'PSTATE': pstate.shape[1]}


@pytest.mark.parametrize('group', list(_widths()))
def test_every_array_column_is_named_once(group):
    """The ``<GROUP>_*`` constants number the allocated array's columns 0, 1, ..., each once."""
    width = _widths()[group]
    names = [n for n in vars(kernels) if n.isupper() and n.split('_')[0] == group
             and n != f'{group}_COLUMNS']
    assert sorted(getattr(kernels, n) for n in names) == list(range(width)), names
    assert getattr(kernels, f'{group}_COLUMNS', width) == width


@pytest.mark.slow
def test_kernels_compile_without_nrt(tmp_path):
    """
    Compiled afresh with :func:`kernels.jit_options`, a kernel holds no NRT reference counts.

    Fails loudly if the pinned numba stops honouring its private ``_nrt`` option
    (ignores it: the counts appear; removes it: the kernels do not compile).
    """
    assert kernels.jit_options()['_nrt'] is False
    code = ('import numpy as np\n'
            'from preisach_ff.core import kernels\n'
            'info, cur, stk, rev = kernels.channel_arrays(1, 4, 0)\n'
            'info[0, kernels.INFO_MESH] = 4\n'
            'G = kernels.tables(np.eye(4) / 4)[None]\n'
            'kernels.run(G, info, cur, stk, 0, np.array([0.5]), np.empty(1))\n'
            'cres = next(iter(kernels.run.overloads.values()))\n'
            'ir = kernels.run.inspect_llvm(kernels.run.signatures[0])\n'
            'print(cres.target_context.enable_nrt, ir.count("NRT_incref"), '
            'ir.count("NRT_decref"), len(ir))\n')
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path))   # compile, do not load
    proc = subprocess.run([sys.executable, '-c', code], cwd=REPO_ROOT, capture_output=True,
                          text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stderr
    nrt, increfs, decrefs, size = proc.stdout.split()
    assert (nrt, increfs, decrefs) == ('False', '0', '0')
    assert int(size) > 1000      # the IR was there to inspect


def test_one_signal_dispatcher_covers_every_kind():
    """``build.build_signal`` maps parameters onto each kind's constructor, for every kind."""
    choices = {p.name: p for p in schema.SCHEMAS['reference_generator']}['signal'].choices
    assert set(build.SIGNAL_ARGUMENTS) == set(signals.KINDS) == set(choices)
    declared = {p.name for p in schema.SCHEMAS['reference_generator']}
    for kind, arguments in build.SIGNAL_ARGUMENTS.items():
        takes = inspect.signature(signals.KINDS[kind]).parameters
        assert set(arguments) <= set(takes), kind
        assert set(arguments.values()) <= declared, kind
        required = {n for n, p in takes.items() if p.default is inspect.Parameter.empty}
        assert required <= set(arguments), kind
