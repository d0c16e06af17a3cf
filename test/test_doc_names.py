"""
Docs that match the code: every ``preisach_ff.`` name resolves, nodes list their parameters.

Names are collected from the docstrings and ``#:`` doc comments of every Python file
(package, scripts, launch files, tests, the docs' own code) and from every Markdown
and reST page (README, ``docs/``, ``config/README.md``): ``preisach_ff.<module>...``
anywhere, and ``x.y`` written as code when ``x`` is a layer (``ros.runtime.run_node``).
A name resolves if it is a module of the package or an attribute reached from one: the
ROS-free layers and the package's own names (:data:`preisach_ff.__all__`) are
imported, the ``ros`` and ``app`` modules are read without importing them (their
top-level names, a class's body and the ``self.`` attributes its methods assign),
imported only for a name their source does not show (e.g. a method inherited from
``rclpy.node.Node``).

Every file named as code (``core/bank.py``) exists.  Each node's section of
``docs/nodes.md`` refers to its parameters and names every reason it drops a message
under; ``docs/architecture.md`` names every module of each layer.
"""

import ast
import glob
import importlib
import os
import re

from helpers.layers import LAYERS, package_modules
from lint_paths import REPO_ROOT
from preisach_ff.experiment import schema
import pytest

NAME = re.compile(r'\bpreisach_ff(?:\.[A-Za-z_]\w*)+')
#: A name relative to the package, written as code: ``ros.runtime.run_node``.
RELATIVE = re.compile(rf'(?<=`)(?:{"|".join(LAYERS)})(?:\.[A-Za-z_]\w*)+(?=`)')
#: Layers read from their source instead of imported (they import rclpy).
ROS_LAYERS = ('ros', 'app')
PYTHON = ['preisach_ff/**/*.py', 'scripts/*.py', 'launch/*.py', 'test/**/*.py',
          'docs/**/*.py', 'setup.py']
PAGES = ['README.md', 'config/README.md', 'docs/**/*.md', 'docs/**/*.rst']


def _files(patterns):
    return sorted({path for pattern in patterns
                   for path in glob.glob(os.path.join(REPO_ROOT, pattern), recursive=True)})


def docstrings(path):
    """Return ``(line, text)`` of the docstrings and ``#:`` comments of a Python file."""
    with open(path) as f:
        source = f.read()
    found = [(n + 1, line) for n, line in enumerate(source.splitlines())
             if line.lstrip().startswith('#:')]
    for node in ast.walk(ast.parse(source, path)):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            text = ast.get_docstring(node, clean=False)
            if text is not None:
                found.append((node.body[0].lineno, text))
    return found


def named(text):
    """Return the dotted ``preisach_ff.`` names in ``text``, also those relative to it."""
    return NAME.findall(text) + ['preisach_ff.' + name for name in RELATIVE.findall(text)]


def _source_path(module):
    """Return the file of a package module, or None if there is none."""
    base = os.path.join(REPO_ROOT, *module.split('.'))
    for path in (base + '.py', os.path.join(base, '__init__.py')):
        if os.path.isfile(path):
            return path
    return None


def _defined(body):
    """Return the names a module or class body binds (also under ``if``/``try``)."""
    names = set()
    for node in body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, (ast.Assign, ast.AnnAssign)):
            for target in getattr(node, 'targets', [getattr(node, 'target', None)]):
                names |= {n.id for n in ast.walk(target) if isinstance(n, ast.Name)}
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            names |= {(a.asname or a.name).split('.')[0] for a in node.names}
        elif isinstance(node, (ast.If, ast.Try)):
            names |= _defined(node.body + node.orelse + getattr(node, 'finalbody', []) +
                              [n for h in getattr(node, 'handlers', []) for n in h.body])
    return names


def _statically(path, attributes):
    """Return whether ``attributes`` (a top-level name, then a class member) are in ``path``."""
    with open(path) as f:
        tree = ast.parse(f.read(), path)
    if attributes[0] not in _defined(tree.body):
        return False
    if len(attributes) == 1:
        return True
    classes = [n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == attributes[0]]
    if len(attributes) > 2 or not classes:
        return False
    members = _defined(classes[0].body) | {
        n.attr for n in ast.walk(classes[0]) if isinstance(n, ast.Attribute)
        and isinstance(n.ctx, ast.Store) and getattr(n.value, 'id', '') == 'self'}
    return attributes[1] in members


def resolves(name):
    """Return whether the dotted ``name`` is a package module or an attribute of one."""
    parts = name.split('.')
    cut = max(n for n in range(1, len(parts) + 1) if _source_path('.'.join(parts[:n])))
    module, attributes = '.'.join(parts[:cut]), parts[cut:]
    if not attributes:
        return True
    layer = module.split('.')[1] if '.' in module else None
    if layer in ROS_LAYERS and _statically(_source_path(module), attributes):
        return True
    obj = importlib.import_module(module)
    for attribute in attributes:
        if not hasattr(obj, attribute):
            return False
        obj = getattr(obj, attribute)
    return True


def _all_names():
    """Return ``{name: [where, ...]}`` of every name the docs mention."""
    found = {}
    for path, line, text in _texts():
        for name in named(text):
            found.setdefault(name, []).append(f'{os.path.relpath(path, REPO_ROOT)}:{line}')
    return found


def test_every_named_object_exists():
    found = _all_names()
    assert len(found) >= 50
    assert any(where.startswith('docs/') for places in found.values() for where in places)
    stale = {name: places for name, places in found.items() if not resolves(name)}
    assert stale == {}, f'names that are no module or attribute of preisach_ff: {stale}'


#: A file of the repository written as code: ``core/bank.py``, ``config/demo.yaml``.
FILE = re.compile(r'(?<=`)[\w.-]+(?:/[\w.-]+)+\.[a-z]+(?=`)')
#: Prefixes of paths that a build or an install makes (not in the repository).
MADE = ('build/', 'share/', 'install/')


def _texts():
    """Yield ``(path, line, text)`` of every docstring, doc comment and page line."""
    for path in _files(PYTHON):
        for line, text in docstrings(path):
            yield path, line, text
    for path in _files(PAGES):
        with open(path) as f:
            for line, text in enumerate(f, 1):
                yield path, line, text


def file_exists(name, where):
    """Return whether ``name`` is a file of the repo, of the package or beside ``where``."""
    return name.startswith(MADE) or any(
        os.path.exists(os.path.join(base, name))
        for base in (REPO_ROOT, os.path.join(REPO_ROOT, 'preisach_ff'), os.path.dirname(where)))


def test_every_named_file_exists():
    found = [(name, f'{os.path.relpath(path, REPO_ROOT)}:{line}')
             for path, line, text in _texts() for name in FILE.findall(text)
             if not file_exists(name, path)]
    assert found == [], f'files the docs name that do not exist: {found}'


def test_a_wrong_file_name_is_found():
    where = os.path.join(REPO_ROOT, 'test', 'test_stress.py')
    assert FILE.findall('see `core/bank.py` and ``helpers/flood.py``') == [
        'core/bank.py', 'helpers/flood.py']
    assert file_exists('core/bank.py', where) and file_exists('helpers/flood.py', where)
    assert file_exists('share/preisach_ff/config/demo.yaml', where)
    assert not file_exists('core/banks.py', where)
    assert not file_exists('config/no_such.yaml', where)


@pytest.mark.parametrize('name, exists', [
    ('preisach_ff.core.density.uniform', True),
    ('preisach_ff.density', True),                      # the package's own name
    ('preisach_ff.ros.recorder_node.RecorderNode.tap', True),
    ('preisach_ff.ros.compensator_node.CompensatorNode.get_logger', True),   # inherited
    ('preisach_ff.app.cli', True),
    ('preisach_ff.cli', False),
    ('preisach_ff.plant.Plant', False),
    ('preisach_ff.core.density.no_such', False),
    ('preisach_ff.ros.health.Health.no_such', False),
    ('preisach_ff.app.processes.no_such', False),
])
def test_a_wrong_name_does_not_resolve(name, exists):
    assert resolves(name) == exists


def test_names_are_found_in_docstrings_and_comments(tmp_path):
    path = tmp_path / 'm.py'
    path.write_text('"""See :mod:`preisach_ff.cli`."""\n\n'
                    '#: As preisach_ff.plant.Plant, `io.cdr`.\nX = 1\n'
                    "\n\ndef f():\n    '''Like preisach_ff.core.plant.Plant.'''\n"
                    "    return 'preisach_ff.recorder'\n")
    names = [name for _, text in docstrings(str(path)) for name in named(text)]
    assert sorted(names) == ['preisach_ff.cli', 'preisach_ff.core.plant.Plant',
                             'preisach_ff.io.cdr', 'preisach_ff.plant.Plant']


def _nodes():
    """Return ``{node name: module path}`` of every ``ros/*_node.py``."""
    paths = glob.glob(os.path.join(REPO_ROOT, 'preisach_ff', 'ros', '*_node.py'))
    return {os.path.basename(p)[:-len('_node.py')]: p for p in sorted(paths)}


def declared_parameters(node):
    """Return the parameters ``node`` declares: its schema's."""
    return [p.name for p in schema.SCHEMAS[node]]


def drop_reasons(path):
    """Return the reasons a node counts a dropped message under, read from its source."""
    with open(path) as f:
        tree = ast.parse(f.read(), path)
    reasons = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and getattr(node.func, 'attr', '') == 'reject' and \
                node.args and isinstance(node.args[0], ast.Constant):
            reasons.add(node.args[0].value)
        elif isinstance(node, ast.Return) and isinstance(node.value, ast.Tuple) and \
                isinstance(node.value.elts[0], ast.Constant) and \
                isinstance(node.value.elts[0].value, str):    # ``return 'reason', detail``
            reasons.add(node.value.elts[0].value)
    return reasons


def node_section(node):
    """Return the section ``## `node``` of ``docs/nodes.md``: where a node is documented."""
    with open(os.path.join(REPO_ROOT, 'docs', 'nodes.md')) as f:
        page = f.read()
    start = page.index(f'\n## `{node}`\n')
    end = page.find('\n## ', start + 1)
    return page[start:] if end < 0 else page[start:end]


def test_every_node_section_refers_to_its_parameters():
    """Its parameters are generated into docs/configuration.md (test_docs checks them)."""
    nodes = _nodes()
    assert set(nodes) == set(schema.SCHEMAS)
    missing = [node for node in nodes if f'<config-{node}>`' not in node_section(node)]
    assert missing == []


def test_every_node_section_lists_its_drop_reasons():
    nodes = _nodes()
    reasons = {node: drop_reasons(path) for node, path in nodes.items()}
    assert {'invalid', 'non_finite_command', 'short_array'} <= reasons['compensator']
    assert {'invalid', 'wrong_length'} <= reasons['plant_simulator']
    missing = {node: sorted(r for r in reasons[node] if f'`{r}`' not in node_section(node))
               for node in nodes}
    assert missing == {node: [] for node in nodes}


def test_architecture_names_every_module():
    with open(os.path.join(REPO_ROOT, 'docs', 'architecture.md')) as f:
        rows = dict(re.findall(r'^\| `([\w/]+)/` \| (.*?) \|', f.read(), re.M))
    assert set(LAYERS) | {'scripts', 'launch', 'config', 'test/helpers'} <= set(rows)
    missing = {layer: [] for layer in LAYERS}
    for layer, module, _ in package_modules():     # subpackages too: core/identification/rows
        name = module.rpartition('.')[2]
        if module == f'preisach_ff.{layer}':
            continue
        spelled = f'`{name}/`' if os.path.isdir(os.path.join(REPO_ROOT, *module.split('.'))) \
            else f'`{name}`'
        if spelled not in rows[layer]:
            missing[layer].append(module)
    assert missing == {layer: [] for layer in LAYERS}, 'modules docs/architecture.md omits'
    for folder in ('scripts', 'launch', 'test/helpers'):     # and the files outside them
        names = [n if folder == 'launch' else n[:-3]
                 for n in os.listdir(os.path.join(REPO_ROOT, folder)) if n.endswith('.py')]
        assert [n for n in names if f'`{n}`' not in rows[folder]] == [], folder


def _executables():
    """Return ``{executable: module}`` of setup.py's console scripts of the nodes."""
    with open(os.path.join(REPO_ROOT, 'setup.py')) as f:
        found = re.findall(r"'(\w+) = (preisach_ff\.ros\.\w+):main'", f.read())
    assert len(found) >= 7, found
    return dict(found)


@pytest.mark.parametrize('module', sorted(set(_executables().values())))
def test_a_node_module_is_summarized_and_points_to_the_manual(module):
    """A node's documentation lives in docs/nodes.md; its docstring (``--help``) is short."""
    with open(os.path.join(REPO_ROOT, *module.split('.')) + '.py') as f:
        doc = ast.get_docstring(ast.parse(f.read())) or ''
    assert 0 < len(doc.splitlines()) <= 20, (module, len(doc.splitlines()))
    assert 'docs/nodes.md' in doc, module
