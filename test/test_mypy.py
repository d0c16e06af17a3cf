"""
Type hints of the ROS-free layers: mypy passes (``mypy.ini``), every public function has them.

mypy checks the functions that are annotated and refuses a half-annotated one
(``disallow_incomplete_defs``); which functions must be annotated is checked here:
every public function and method (no leading underscore, ``__init__`` and
``__call__`` included) of ``core``, ``experiment`` and ``io``, every parameter but
``self``/``cls`` and the return.
"""

import ast
import os
import subprocess
import sys

from helpers.layers import package_modules, ROS_FREE
from lint_paths import REPO_ROOT
import pytest

PUBLIC_DUNDERS = ('__init__', '__call__')


def mypy(*args, cwd=REPO_ROOT):
    """Run mypy with the project's configuration; return the finished process."""
    return subprocess.run([sys.executable, '-m', 'mypy', '--config-file',
                           os.path.join(REPO_ROOT, 'mypy.ini'), *args], cwd=cwd,
                          capture_output=True, text=True, timeout=300)


def unannotated(path):
    """Return ``(line, qualified name)`` of the public functions in ``path`` lacking hints."""
    with open(path) as f:
        tree = ast.parse(f.read(), path)
    found = []

    def visit(body, prefix):
        for node in body:
            if isinstance(node, ast.ClassDef) and not node.name.startswith('_'):
                visit(node.body, f'{prefix}{node.name}.')
            elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and (
                    not node.name.startswith('_') or node.name in PUBLIC_DUNDERS):
                a = node.args
                params = [p for p in a.posonlyargs + a.args + a.kwonlyargs +
                          [p for p in (a.vararg, a.kwarg) if p]
                          if p.arg not in ('self', 'cls')]
                if (node.returns is None or any(p.annotation is None for p in params)):
                    found.append((node.lineno, prefix + node.name))

    visit(tree.body, '')
    return found


@pytest.mark.linter
def test_mypy_passes():
    proc = mypy()
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert 'Success: no issues found' in proc.stdout


@pytest.mark.linter
def test_every_public_function_is_annotated():
    missing, checked = [], set()
    for layer, module, path in package_modules():
        if layer in ROS_FREE:
            checked.add(module)
            missing += [f'{os.path.relpath(path, REPO_ROOT)}:{line} {function}'
                        for line, function in unannotated(path)]
    assert 'preisach_ff.core.identification.selection' in checked    # subpackages too
    assert len(checked) >= 30
    assert missing == [], 'public functions without type hints:\n' + '\n'.join(missing)


PROBE = '''
def total(values: list[float]) -> int:
    return values[0]


def scale(x: float, k) -> float:
    return k * x


class Loop:
    def __init__(self, gain):
        self.gain = gain

    def _step(self, x):
        return x

    def update(self, r: float, *, h: float = 1e-3) -> float:
        return r


def _helper(x):
    return x
'''


@pytest.mark.linter
def test_the_checks_catch_a_wrong_and_a_missing_hint(tmp_path):
    package = tmp_path / 'preisach_ff' / 'core'
    package.mkdir(parents=True)
    for folder in (package.parent, package):
        (folder / '__init__.py').write_text('')
    (package / 'probe.py').write_text(PROBE)
    assert unannotated(str(package / 'probe.py')) == [(6, 'scale'), (11, 'Loop.__init__')]
    probe = os.path.join('preisach_ff', 'core', 'probe.py')
    proc = mypy('--cache-dir', str(tmp_path / 'cache'), probe, cwd=tmp_path)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    errors = [line.split(': error: ') for line in proc.stdout.splitlines() if ': error: ' in line]
    assert [(where, message.split()[-1]) for where, message in errors] == [
        (os.path.join('preisach_ff', 'core', 'probe.py:3'), '[return-value]'),
        (os.path.join('preisach_ff', 'core', 'probe.py:6'), '[no-untyped-def]')]
