"""Every command answers ``--help``: the scripts, the CLI's subcommands, the executables."""

import ast
import json
import os
import subprocess
import sys

from helpers import commands
import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCRIPTS = sorted(name for name in os.listdir(os.path.join(REPO, 'scripts'))
                 if name.endswith('.py'))


def _entry_points():
    """Return ``(name, module)`` of every console script that setup.py declares."""
    with open(os.path.join(REPO, 'setup.py')) as f:
        tree = ast.parse(f.read())
    found = [ast.literal_eval(node) for node in ast.walk(tree) if isinstance(node, ast.Dict)
             and any(isinstance(k, ast.Constant) and k.value == 'console_scripts'
                     for k in node.keys)]
    entries = found[0]['console_scripts']
    return [(name.strip(), target.split(':')[0].strip())
            for name, _, target in (entry.partition('=') for entry in entries)]


#: Each (kind, target) of argv[2] (a JSON list) run as ``__main__`` with ``--help``, one
#: after another in this one child ("path": a script, its folder first on sys.path as
#: ``python script`` has it; "module": ``python -m module``; argv[1]: the test directory);
#: prints a JSON object {target: [exit status or None if it did not exit, stdout, stderr]}.
HELPS = '''
import json, os, runpy, sys
sys.path.insert(0, sys.argv[1])
from helpers.commands import captured
def run(kind, target):
    if kind == "path":
        runpy.run_path(target, run_name="__main__")
    else:
        runpy.run_module(target, run_name="__main__", alter_sys=True)
done = {}
for kind, target in json.loads(sys.argv[2]):
    argv, path = sys.argv[:], sys.path[:]
    sys.argv = [target, "--help"]
    if kind == "path":
        sys.path.insert(0, os.path.dirname(os.path.abspath(target)))
    done[target] = captured(run, kind, target)
    sys.argv, sys.path[:] = argv, path
json.dump(done, sys.stdout)
'''

#: One xdist worker takes the whole module (make test: --dist loadgroup): one child answers
#: every ``--help`` (one interpreter start, not one per command).
pytestmark = pytest.mark.xdist_group('help')


@pytest.fixture(scope='module')
def helps():
    """Return ``{target: (status, stdout, stderr)}`` of every script and executable."""
    targets = [('path', os.path.join('scripts', script)) for script in SCRIPTS] + [
        ('module', module) for _, module in _entry_points()]
    proc = subprocess.run([sys.executable, '-c', HELPS, commands.TESTS, json.dumps(targets)],
                          capture_output=True, text=True, timeout=300, cwd=REPO)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


def _help(helps, target):
    status, out, err = helps[target]
    assert status == 0, (status, err)
    return out


@pytest.mark.parametrize('script', SCRIPTS)
def test_every_script_has_help(helps, script):
    out = _help(helps, os.path.join('scripts', script))
    assert out.startswith('usage: ') and script in out.split('\n', 1)[0], out


def _cli_help(*args):
    """Return ``preisach-ff <args> --help`` of ``cli.main`` here (a process: the executables)."""
    proc = commands.in_process(*args, '--help')
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


@pytest.mark.parametrize('command', ['simulate', 'figures', 'analyze', 'identify', 'demo',
                                     'load-model'])
def test_every_cli_subcommand_has_help(command):
    out = _cli_help(command)
    assert out.startswith(f'usage: preisach-ff {command}'), out


def test_the_cli_lists_exactly_these_subcommands():
    out = _cli_help()
    assert '{simulate,figures,analyze,identify,demo,load-model}' in out, out


@pytest.mark.parametrize('name, module', _entry_points())
def test_every_executable_has_help(helps, name, module):
    """A node's help names every parameter of its schema, with its description."""
    from preisach_ff.experiment import schema
    out = _help(helps, module)
    usage = 'preisach-ff' if name == 'preisach-ff' else f'ros2 run preisach_ff {name}'
    assert out.startswith(f'usage: {usage}'), out
    for param in schema.SCHEMAS.get(name, ()):
        assert f'  {param.name} ({param.kind}' in out, (name, param.name)
        assert param.description.split()[0] in out, (name, param.name)
