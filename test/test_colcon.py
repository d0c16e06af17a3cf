"""
Build the package with colcon (ament_python) and run an installed executable.

The package files are copied to a temporary source tree first, so colcon never
crawls ``.venv`` or build output of the working tree.
"""

import os
import shutil
import stat
import subprocess
import sys

from helpers.ros_harness import Harness, REPO_ROOT
from preisach_ff.app import processes
import pytest


def _console_scripts():
    """Return the names of ``setup.py``'s ``console_scripts`` (setup() captured, not run)."""
    code = ('import runpy, setuptools\n'
            'seen = {}\n'
            'setuptools.setup = lambda **kw: seen.update(kw)\n'
            'runpy.run_path("setup.py")\n'
            'print(" ".join(e.split("=")[0].strip() '
            'for e in seen["entry_points"]["console_scripts"]))\n')
    proc = subprocess.run([sys.executable, '-c', code], cwd=REPO_ROOT, capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    return tuple(proc.stdout.split())


#: Every executable colcon installs to ``lib/preisach_ff``: setup.py's console scripts.
EXECUTABLES = _console_scripts()
PACKAGE_FILES = ('package.xml', 'setup.py', 'setup.cfg', 'resource', 'preisach_ff',
                 'config', 'launch')
COLCON = os.path.join(os.path.dirname(sys.executable), 'colcon')


@pytest.fixture(scope='module')
def install(tmp_path_factory):
    """Build the package once; return its install prefix ``<install>/preisach_ff``."""
    root = tmp_path_factory.mktemp('colcon')
    src = root / 'src' / 'preisach_ff'
    src.mkdir(parents=True)
    for name in PACKAGE_FILES:
        path = os.path.join(REPO_ROOT, name)
        if os.path.isdir(path):
            shutil.copytree(path, src / name, ignore=shutil.ignore_patterns(
                '__pycache__', '*.pyc', '*.egg-info'))
        else:
            shutil.copy2(path, src / name)
    out = subprocess.run(
        [COLCON, '--log-base', str(root / 'log'), 'build', '--base-paths', str(root / 'src'),
         '--build-base', str(root / 'build'), '--install-base', str(root / 'install')],
        cwd=root, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr
    assert 'Summary: 1 package finished' in out.stdout, out.stdout
    return root / 'install' / 'preisach_ff'


def _site_packages(prefix):
    version = f'python{sys.version_info.major}.{sys.version_info.minor}'
    return prefix / 'lib' / version / 'site-packages'


def test_install_tree(install):
    assert {'compensator', 'plant_simulator', 'reference_generator', 'recorder',
            'test_bench', 'online_identifier', 'preisach-ff'} <= set(EXECUTABLES)
    for name in EXECUTABLES:
        path = install / 'lib' / 'preisach_ff' / name
        assert path.is_file(), path
        assert path.stat().st_mode & stat.S_IXUSR, path
    assert (install / 'share' / 'ament_index' / 'resource_index' / 'packages' /
            'preisach_ff').is_file()
    share = install / 'share' / 'preisach_ff'
    assert (share / 'package.xml').is_file()
    assert (share / 'launch' / 'closed_loop.launch.py').is_file()
    configs = sorted(p.name for p in (share / 'config').glob('*.yaml'))
    assert configs == sorted(n for n in os.listdir(os.path.join(REPO_ROOT, 'config'))
                             if n.endswith('.yaml'))
    package = _site_packages(install) / 'preisach_ff'
    for root, _, files in os.walk(os.path.join(REPO_ROOT, 'preisach_ff')):
        if '__init__.py' in files:      # every subpackage, core/identification too
            sub = os.path.relpath(root, os.path.join(REPO_ROOT, 'preisach_ff'))
            assert (package / sub / '__init__.py').is_file(), sub
    assert (package / 'ros' / 'compensator_node.py').is_file()


@pytest.mark.ros
def test_installed_compensator_joins_graph(install, ros_env, ros_process, tmp_path):
    env = dict(ros_env)
    env['PYTHONPATH'] = os.pathsep.join(
        [str(_site_packages(install))] + [p for p in env.get('PYTHONPATH', '').split(
            os.pathsep) if p])
    env['AMENT_PREFIX_PATH'] = os.pathsep.join([str(install), env['AMENT_PREFIX_PATH']])
    # The installed copy (not the working tree) is what runs, and ament finds its share.
    probe = subprocess.run(
        [sys.executable, '-c', 'import preisach_ff, ament_index_python as a; '
         'print(preisach_ff.__file__); print(a.get_package_share_directory("preisach_ff"))'],
        env=env, cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert probe.returncode == 0, probe.stderr
    module_file, share = probe.stdout.split()
    assert module_file.startswith(str(install)), module_file
    assert share == str(install / 'share' / 'preisach_ff')

    params = install / 'share' / 'preisach_ff' / 'config' / 'demo.yaml'
    proc = ros_process([str(install / 'lib' / 'preisach_ff' / 'compensator'), '--ros-args',
                        '--params-file', str(params)], name='compensator', env=env)
    harness = Harness(ros_env['ROS_DOMAIN_ID'])
    try:
        up = harness.wait_for_nodes({'/compensator'}, timeout=60)
    finally:
        harness.close()
    log = (tmp_path / 'compensator.log').read_text() if proc.poll() is not None else ''
    assert up, log
    assert proc.poll() is None, log
    # Joined: stop it now, its exit is not this test's subject (its model is still being
    # built, the installed copy's kernels compiling cold: SIGINT waited out the 10 s).
    processes.stop(proc, timeout=1.0)
