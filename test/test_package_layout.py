"""The package manifest and the layering of ``preisach_ff`` (docs/architecture.md)."""

import ast
import graphlib
import os
import subprocess
import sys
import xml.etree.ElementTree as ET

from helpers.layers import LAYERS, package_modules, ROS_FREE
from lint_paths import REPO_ROOT
import pytest

PACKAGE = os.path.join(REPO_ROOT, 'preisach_ff')


def _imports(module, path):
    """Yield ``(line, target, names)`` of every import in ``path``, relative ones resolved."""
    with open(path) as f:
        tree = ast.parse(f.read(), path)
    package = module.split('.')
    if not path.endswith('__init__.py'):
        package = package[:-1]
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[:len(package) - node.level + 1]
                target = '.'.join(base + (node.module.split('.') if node.module else []))
            else:
                target = node.module or ''
            yield node.lineno, target, [alias.name for alias in node.names]
        elif isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name, []


def _imported_modules(module, path, known=None):
    """Return the modules of ``known`` (default: the package's) that ``module`` imports."""
    known = known or {m for _, m, _ in package_modules()}
    found = set()
    for _, target, names in _imports(module, path):
        for name in names or [None]:    # ``from .. import x`` names a submodule
            found |= {f'{target}.{name}'} & known or {target} & known
    return found


def _unresolved(module, path, known):
    """Return ``(line, target)`` of the imports of the package that name no module of it."""
    return [(line, target) for line, target, _ in _imports(module, path)
            if target.split('.')[0] == 'preisach_ff' and target not in known]


def _imported_layers(module, path):
    """Return the package layers that ``module`` imports."""
    return {name.split('.')[1] for name in _imported_modules(module, path)}


def test_every_module_is_in_a_layer():
    stray = [n for n in os.listdir(PACKAGE) if n.endswith('.py') and n != '__init__.py']
    assert stray == []
    assert set(LAYERS) <= set(os.listdir(PACKAGE))


@pytest.mark.parametrize('layer, module, path', list(package_modules()),
                         ids=[m for _, m, _ in package_modules()])
def test_imports_only_downward(layer, module, path):
    allowed = set(LAYERS[:LAYERS.index(layer) + 1])
    upward = _imported_layers(module, path) - allowed
    assert not upward, f'{module} imports the higher layer(s) {sorted(upward)}'


def test_every_import_of_the_package_names_one_of_its_modules():
    known = {m for _, m, _ in package_modules()} | {'preisach_ff'}
    unresolved = [(module, line, target) for _, module, path in package_modules()
                  for line, target in _unresolved(module, path, known)]
    assert unresolved == [], f'imports the layer check does not see: {unresolved}'
    inside = {m for m in known if m.count('.') > 2}     # modules of subpackages
    assert 'preisach_ff.core.identification.fit' in inside


def test_import_check_catches_an_import_of_an_unknown_module(tmp_path):
    bad = tmp_path / 'bad.py'
    bad.write_text('from .identification import fit\n\n\ndef f():\n'
                   '    import preisach_ff.nowhere.x\n')
    known = {'preisach_ff', 'preisach_ff.core', 'preisach_ff.core.identification'}
    assert _unresolved('preisach_ff.core.bad', str(bad), known) == [
        (5, 'preisach_ff.nowhere.x')]


def test_layer_check_catches_an_upward_import(tmp_path):
    bad = tmp_path / 'bad.py'
    bad.write_text('from ..app import cli\n\n\ndef f():\n    from ..ros import params\n')
    assert _imported_layers('preisach_ff.core.bad', str(bad)) == {'app', 'ros'}


def _import_cycle(graph):
    """Return one import cycle of ``graph`` (module -> imported modules), or None."""
    try:
        tuple(graphlib.TopologicalSorter(graph).static_order())
    except graphlib.CycleError as err:
        return err.args[1]
    return None


def test_no_import_cycle():
    graph = {module: _imported_modules(module, path) for _, module, path in package_modules()}
    assert sum(map(len, graph.values())) >= 40
    cycle = _import_cycle(graph)
    assert cycle is None, f'import cycle {" -> ".join(cycle)}'


def test_cycle_check_catches_a_cycle_within_a_layer(tmp_path):
    (tmp_path / 'a.py').write_text('from . import b\n')
    (tmp_path / 'b.py').write_text('def f():\n    from .a import g\n')
    known = {'preisach_ff.core.a', 'preisach_ff.core.b'}
    graph = {m: _imported_modules(m, str(tmp_path / f'{m[-1]}.py'), known) for m in known}
    assert graph == {'preisach_ff.core.a': {'preisach_ff.core.b'},
                     'preisach_ff.core.b': {'preisach_ff.core.a'}}
    assert set(_import_cycle(graph)) == known


#: The longest module, in lines; the compiled kernels alone are longer (one concern, many
#: kernels over the same arrays).
MAX_LINES, LONGER = 600, {'preisach_ff.core.kernels'}


def test_no_module_is_a_warehouse():
    """One concern a module: none is over :data:`MAX_LINES` lines but the kernels."""
    lengths = {}
    for _, module, path in package_modules():
        with open(path) as f:
            lengths[module] = sum(1 for _ in f)
    assert len(lengths) >= 60
    long = {m: n for m, n in lengths.items() if n > MAX_LINES and m not in LONGER}
    assert long == {}, f'modules over {MAX_LINES} lines: {long}'


SCRIPTS = os.path.join(REPO_ROOT, 'scripts')


def _imported_scripts(path, scripts):
    """Return ``(line, name)`` of every import in ``path`` whose top module is in ``scripts``."""
    return [(line, target) for line, target, _ in _imports('script', path)
            if target.split('.')[0] in scripts]


def test_no_script_or_test_imports_a_script():
    """A script's shared code is ``scripts/benchmarks``' (or the package's), never a script."""
    scripts = {name[:-3] for name in os.listdir(SCRIPTS) if name.endswith('.py')}
    assert {'benchmark_loop_cpu', 'soak'} <= scripts
    paths = [os.path.join(root, name) for top in ('scripts', 'test')
             for root, folders, files in os.walk(os.path.join(REPO_ROOT, top))
             for name in files if name.endswith('.py')]
    found = [(os.path.relpath(path, REPO_ROOT), line, target) for path in paths
             for line, target in _imported_scripts(path, scripts)]
    assert found == [], f'a script imported as a module: {found}'


def test_script_check_catches_an_imported_script(tmp_path):
    path = tmp_path / 'm.py'
    path.write_text('import os\n\n\ndef f():\n    import soak as s\n    from soak import x\n')
    assert _imported_scripts(str(path), {'soak'}) == [(5, 'soak'), (6, 'soak')]


def test_no_test_imports_a_test_module():
    """What tests share is in ``test/helpers`` (or ``lint_paths``), never in a test module."""
    tests = os.path.join(REPO_ROOT, 'test')
    paths = [os.path.join(root, name) for root, folders, files in os.walk(tests)
             for name in files if name.endswith('.py')]
    found = [(os.path.relpath(path, REPO_ROOT), line, target) for path in paths
             for line, target, _ in _imports('test', path)
             if target.split('.')[0].startswith('test_') or target == 'conftest']
    assert found == [], f'a test module imported: {found}'


def _spelled_topics(path, topics):
    """Return ``(line, name)`` of the string constants in ``path`` (no docstring) in ``topics``."""
    with open(path) as f:
        tree = ast.parse(f.read(), path)
    docstrings = {id(node.body[0].value) for node in ast.walk(tree)
                  if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef,
                                       ast.AsyncFunctionDef))
                  and node.body and isinstance(node.body[0], ast.Expr)}
    return [(node.lineno, node.value) for node in ast.walk(tree)
            if isinstance(node, ast.Constant) and node.value in topics
            and id(node) not in docstrings]


def _recorded_topics():
    from preisach_ff.experiment import contract
    return {t.recorded for t in contract.TOPICS.values()} | {contract.DIAGNOSTICS}


def test_topic_names_are_spelled_only_in_the_contract():
    topics = _recorded_topics()
    assert {'/reference', '/commands', '/compensator/state', '/output'} <= topics
    spelled = [(module, line, name) for _, module, path in package_modules()
               if module != 'preisach_ff.experiment.contract'
               for line, name in _spelled_topics(path, topics)]
    assert spelled == [], f'topic names outside experiment/contract.py: {spelled}'


def test_topic_check_catches_a_spelled_topic(tmp_path):
    path = tmp_path / 'm.py'
    path.write_text('"""Reads ``/output``."""\n\n\ndef f(topic=\'/output\'):\n'
                    '    """Read \'/output\'."""\n    return {\'/commands\': 1}\n')
    assert sorted(_spelled_topics(str(path), _recorded_topics())) == [
        (4, '/output'), (6, '/commands')]


def test_lower_layers_import_without_ros():
    modules = [m for layer, m, _ in package_modules() if layer in ROS_FREE]
    code = ('import importlib, sys\n'
            'class Block:\n'
            '    def find_spec(self, name, path=None, target=None):\n'
            '        top = name.split(".")[0]\n'
            '        if top in ("rclpy", "rosidl_runtime_py", "launch", "launch_ros") or \\\n'
            '                top.endswith("_msgs") or top.endswith("_srvs"):\n'
            '            raise ImportError("ROS blocked: " + name)\n'
            'sys.meta_path.insert(0, Block())\n'
            f'for m in {modules!r}:\n'
            '    importlib.import_module(m)\n'
            'print(len(sys.modules))\n')
    proc = subprocess.run([sys.executable, '-c', code], cwd=REPO_ROOT,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert len(modules) >= 12


def test_setup_lists_every_subpackage():
    code = ('import runpy, setuptools\n'
            'seen = {}\n'
            'setuptools.setup = lambda **kw: seen.update(kw)\n'
            'runpy.run_path("setup.py")\n'
            'print(" ".join(seen["packages"]))\n')
    proc = subprocess.run([sys.executable, '-c', code], cwd=REPO_ROOT,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    on_disk = {os.path.relpath(root, REPO_ROOT).replace(os.sep, '.')
               for root, _, files in os.walk(PACKAGE) if '__init__.py' in files}
    assert {f'preisach_ff.{x}' for x in LAYERS} <= on_disk     # the layers, and below them
    assert set(proc.stdout.split()) == on_disk


def test_package_xml_format3():
    root = ET.parse(os.path.join(REPO_ROOT, 'package.xml')).getroot()
    assert root.tag == 'package'
    assert root.get('format') == '3'
    assert root.findtext('name') == 'preisach_ff'
    assert root.findtext('license') == 'Apache-2.0'
    assert root.find('maintainer').get('email')
    exec_deps = {e.text for e in root.findall('exec_depend')}
    assert {'rclpy', 'std_msgs', 'sensor_msgs', 'std_srvs', 'diagnostic_msgs',
            'python3-numpy', 'python3-yaml'} <= exec_deps
    assert root.find('export').findtext('build_type') == 'ament_python'


def test_package_xml_catkin_pkg():
    from catkin_pkg.package import parse_package
    pkg = parse_package(os.path.join(REPO_ROOT, 'package.xml'))
    pkg.validate()
    assert pkg.name == 'preisach_ff'
    assert pkg.package_format == 3


def test_package_xml_version_matches_the_package():
    root = ET.parse(os.path.join(REPO_ROOT, 'package.xml')).getroot()
    import preisach_ff
    assert root.findtext('version') == preisach_ff.__version__


def test_ament_resource_marker():
    assert os.path.isfile(os.path.join(REPO_ROOT, 'resource', 'preisach_ff'))


def test_changelog_releases_the_package_version():
    """CHANGELOG.rst as ROS packages keep it (catkin_pkg parses it): Forthcoming, then releases."""
    from catkin_pkg.changelog import get_changelog_from_path
    path = os.path.join(REPO_ROOT, 'CHANGELOG.rst')
    releases = [(version, date) for version, date, _ in
                get_changelog_from_path(path, 'preisach_ff').foreach_version()]
    root = ET.parse(os.path.join(REPO_ROOT, 'package.xml')).getroot()
    assert releases and releases[0][0] == root.findtext('version')
    with open(path) as f:
        lines = [line.rstrip('\n') for line in f]
    titles = [title for title, under in zip(lines, lines[1:])
              if under and set(under) == {'-'} and len(under) == len(title)]
    version, date = releases[0]
    assert titles[:2] == ['Forthcoming', f'{version} ({date:%Y-%m-%d})']
