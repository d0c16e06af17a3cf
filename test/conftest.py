"""
Shared pytest fixtures: an isolated ROS 2 environment per test.

``ros_env`` gives each test its own ``ROS_DOMAIN_ID`` (1..101, never 0; see
:func:`preisach_ff.app.processes.pick_domain_id`: disjoint blocks per
pytest-xdist worker, a per-process counter offset by the pid), DDS discovery
limited to localhost, and ``ROS_HOME``/``ROS_LOG_DIR`` under ``tmp_path``.
Start and stop processes with ``preisach_ff.app.processes.start``/``stop``.
``context`` is an rclpy context of its own in that domain, for nodes in the test's
process.  ``demo_run`` is one ``preisach-ff demo`` of ``config/demo.yaml`` that
several test files check (its accounting, its recording's layouts): made once per
session.
"""

import os
import subprocess
import sys
import types

import pytest

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from preisach_ff.app import processes  # noqa: E402


@pytest.hookimpl(trylast=True)
def pytest_collection_modifyitems(config, items):
    """
    Give a test marked ``xdist_group(name)`` the node id ``<id>@<name>`` (``--dist loadgroup``).

    pytest-xdist 3.8 does this by setting ``item._nodeid``, which pytest 9 no longer reads
    (a node's id is ``item._id``): without this every test went to any worker and a
    module-scoped run (test_analysis, test_identify_campaign, ...) was made on both.
    The tests of the session-scoped :func:`demo_run` share the group ``demo_run``.
    """
    if not getattr(config.option, 'loadgroup', False):
        return
    from _pytest.nodeid import NodeId
    for item in items:
        if 'demo_run' in getattr(item, 'fixturenames', ()):   # one demo run, one worker
            item.add_marker(pytest.mark.xdist_group('demo_run'))
        names = sorted({str(mark.args[0] if mark.args else mark.kwargs.get('name', 'default'))
                        for mark in item.iter_markers('xdist_group')})
        suffix = '@' + '_'.join(names)
        if names and not item.nodeid.endswith(suffix):
            item._id = NodeId.parse(item.nodeid + suffix)


@pytest.fixture
def ros_env(tmp_path):
    """Return an environment dict for ROS 2 child processes of one test."""
    return processes.ros_environment(processes.pick_domain_id(), tmp_path / 'ros_home')


@pytest.fixture
def ros_process(ros_env, tmp_path):
    """
    Start processes in ``ros_env``; all still running are stopped at teardown.

    Call as ``proc = ros_process([sys.executable, '-m', 'x'], name='x')``;
    output goes to ``tmp_path/<name>.log``.
    """
    started = []

    def _start(argv, name='proc', env=None):
        proc = processes.start(argv, env or ros_env, tmp_path / (name + '.log'))
        started.append(proc)
        return proc

    yield _start
    for proc in reversed(started):
        processes.stop(proc)


@pytest.fixture
def context(ros_env):
    """Return an rclpy ``Context`` of its own in the test's domain (no signal handlers)."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=int(ros_env['ROS_DOMAIN_ID']),
               signal_handler_options=SignalHandlerOptions.NO)
    yield context
    rclpy.try_shutdown(context=context)


@pytest.fixture
def harness(ros_env):
    """Return a :class:`helpers.ros_harness.Harness` in the test's domain; closed after."""
    from helpers.ros_harness import Harness
    h = Harness(ros_env['ROS_DOMAIN_ID'])
    yield h
    h.close()


# The demo in a child interpreter: its environment must come out unchanged, and it
# must not join a ROS domain itself (every participant is a child with the loop's env).
DEMO = '''
import os, sys
before = dict(os.environ)
from preisach_ff.app import cli
status = cli.main(sys.argv[1:])
assert dict(os.environ) == before, 'the demo changed its environment'
assert 'rclpy' not in sys.modules, 'the demo process imported rclpy'
sys.exit(status)
'''


@pytest.fixture(scope='session')
def demo_run(tmp_path_factory):
    """
    Run ``preisach-ff demo --out <tmp>/demo`` (config/demo.yaml) once, in :data:`DEMO`.

    Returns ``proc`` (the finished ``subprocess.CompletedProcess``), ``out`` (the
    demo's ``--out``) and ``cwd`` (a directory of its own); read-only for the tests.
    """
    cwd = tmp_path_factory.mktemp('demo_run')
    env = processes.ros_environment(processes.pick_domain_id(), cwd / 'ros_home')
    out = cwd / 'demo'
    proc = subprocess.run([sys.executable, '-c', DEMO, 'demo', '--out', str(out)],
                          env=env, cwd=cwd, capture_output=True, text=True, timeout=300)
    return types.SimpleNamespace(proc=proc, out=out, cwd=cwd)
