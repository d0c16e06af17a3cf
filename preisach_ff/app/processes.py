"""
ROS-free helpers to run ROS 2 processes in an isolated environment.

Used by the test-suite (``test/conftest.py``) and by ``preisach-ff demo``.
Nothing here imports ``rclpy``.
"""

import itertools
import os
import signal
import subprocess
import sys

#: Highest domain id handed out.  Ids 1..101 keep every Fast DDS port
#: (7400 + 250 * id + offsets) below Linux's ephemeral range (32768).
MAX_DOMAIN_ID = 101

_counter = itertools.count()


def pick_domain_id(worker=None, worker_count=None):
    """
    Pick a ROS domain id in ``1..MAX_DOMAIN_ID`` (0 is never used).

    Under pytest-xdist each worker ``gwN`` gets its own disjoint block of
    ids, so concurrent workers never share a domain; inside one process
    consecutive calls walk through the block, starting at an offset
    derived from the pid so that unrelated runs rarely collide.  Runs that
    must never collide (suites in parallel on one machine) each set
    ``PREISACH_FF_DOMAIN_IDS=LOW-HIGH`` to a range of their own.

    Parameters
    ----------
    worker : str, optional
        xdist worker name such as ``'gw3'``; default ``$PYTEST_XDIST_WORKER``.
    worker_count : int, optional
        Number of workers; default ``$PYTEST_XDIST_WORKER_COUNT`` or 1.

    Returns
    -------
    int
        The domain id.

    """
    low, high = _domain_pool()
    if worker is None:
        worker = os.environ.get('PYTEST_XDIST_WORKER', '')
    if worker_count is None:
        worker_count = int(os.environ.get('PYTEST_XDIST_WORKER_COUNT', '1') or 1)
    digits = ''.join(c for c in worker if c.isdigit())
    index = int(digits) if digits else 0
    worker_count = max(1, min(worker_count, MAX_DOMAIN_ID))
    worker_count = min(worker_count, high - low + 1)
    block = (high - low + 1) // worker_count
    slot = (os.getpid() + next(_counter)) % block
    return low + (index % worker_count) * block + slot


def _domain_pool():
    """Ids ``(low, high)`` to pick from: ``$PREISACH_FF_DOMAIN_IDS`` (``'LOW-HIGH'``) or all."""
    text = os.environ.get('PREISACH_FF_DOMAIN_IDS', '').strip()
    if not text:
        return 1, MAX_DOMAIN_ID
    try:
        low, high = (int(part) for part in text.split('-'))
    except ValueError:
        raise ValueError(f'PREISACH_FF_DOMAIN_IDS={text!r}: expected LOW-HIGH') from None
    if not 1 <= low <= high <= MAX_DOMAIN_ID:
        raise ValueError(f'PREISACH_FF_DOMAIN_IDS={text!r}: expected 1 <= LOW <= HIGH <= '
                         f'{MAX_DOMAIN_ID}')
    return low, high


def ros_environment(domain_id, ros_home, base=None):
    """
    Return an environment dict for an isolated, localhost-only ROS 2 process.

    Parameters
    ----------
    domain_id : int
        Value of ``ROS_DOMAIN_ID`` (see :func:`pick_domain_id`).
    ros_home : str or os.PathLike
        Directory for ``ROS_HOME``; logs go to ``<ros_home>/log``.  Created.
    base : dict, optional
        Environment to start from; default a copy of ``os.environ``.

    Returns
    -------
    dict
        The new environment (``base`` is not modified).

    Notes
    -----
    ``AMENT_PREFIX_PATH`` gets the running interpreter's prefix (the venv)
    prepended, so ``ament_index_python`` finds the PyPI ROS wheels' share
    directories.  ``_ROS_WHEELS_BOOTSTRAP_COMPLETE`` is dropped so that the
    child's ``ros_wheels_bootstrapper`` recomputes ``LD_LIBRARY_PATH`` for
    its own interpreter (it re-execs itself once on start-up).

    """
    env = dict(os.environ if base is None else base)
    ros_home = os.fspath(ros_home)
    log_dir = os.path.join(ros_home, 'log')
    os.makedirs(log_dir, exist_ok=True)
    env.pop('ROS_LOCALHOST_ONLY', None)
    env.pop('_ROS_WHEELS_BOOTSTRAP_COMPLETE', None)
    prefixes = [p for p in env.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    if os.path.isdir(os.path.join(sys.prefix, 'share', 'ament_index')) \
            and sys.prefix not in prefixes:
        prefixes.insert(0, sys.prefix)
    if prefixes:
        env['AMENT_PREFIX_PATH'] = os.pathsep.join(prefixes)
    env.update({
        'ROS_DOMAIN_ID': str(int(domain_id)),
        'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
        'ROS_HOME': ros_home,
        'ROS_LOG_DIR': log_dir,
        'RMW_IMPLEMENTATION': 'rmw_fastrtps_cpp',
        'PYTHONUNBUFFERED': '1',
    })
    return env


def start(argv, env, log_path=None):
    """
    Start ``argv`` in a new process group.

    Parameters
    ----------
    argv : sequence of str
        Command line, e.g. ``[sys.executable, '-m', 'preisach_ff.app.cli', 'demo']``.
    env : dict
        Environment, usually from :func:`ros_environment`.
    log_path : str or os.PathLike, optional
        File receiving stdout and stderr; default: inherit the parent's.

    Returns
    -------
    subprocess.Popen
        The running process; pass it to :func:`stop`.

    """
    log = None
    if log_path is not None:
        log_dir = os.path.dirname(os.fspath(log_path))
        if log_dir:
            os.makedirs(log_dir, exist_ok=True)
        log = open(log_path, 'wb')
    try:
        proc = subprocess.Popen(
            list(argv), env=env, stdin=subprocess.DEVNULL, stdout=log,
            stderr=subprocess.STDOUT if log is not None else None,
            start_new_session=True)
    except BaseException:
        if log is not None:
            log.close()
        raise
    proc.log_file = log
    return proc


def _signal_group(proc, sig):
    try:
        os.killpg(proc.pid, sig)
    except (ProcessLookupError, PermissionError):
        pass


def stop(proc, timeout=10.0):
    """
    Stop a process from :func:`start`: SIGINT, wait, then SIGKILL.

    Parameters
    ----------
    proc : subprocess.Popen
        Process started by :func:`start` (its own process group).
    timeout : float
        Seconds to wait after SIGINT before killing the group.

    Returns
    -------
    int
        The exit code (negative signal number if killed by a signal).

    """
    try:
        if proc.poll() is None:
            _signal_group(proc, signal.SIGINT)
            try:
                proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                _signal_group(proc, signal.SIGKILL)
                proc.wait()
        else:
            # Reap any children the leader left behind in its group.
            _signal_group(proc, signal.SIGKILL)
    finally:
        log = getattr(proc, 'log_file', None)
        if log is not None:
            log.close()
    return proc.returncode
