"""
ROS-free helpers to run ROS 2 processes in an isolated environment, and to supervise them.

Used by the test-suite (``test/conftest.py``), ``preisach-ff demo`` and the
scripts.  Nothing here imports ``rclpy``.

Supervision, one way for every supervisor the package ships (``preisach-ff
demo``, ``scripts/soak.py``, ``repeat_demo.py``, ``split_loop.py``, the test
fixtures): a child started by :func:`start` gets the Linux parent-death signal
(``prctl(PR_SET_PDEATHSIG, SIGTERM)``, :mod:`preisach_ff.io.parent_death`), so
when its supervisor dies without stopping it -- ``SIGKILL``, a crash -- it
receives SIGTERM and stops as it does on a SIGTERM (a node: its state file and
recording finalized, status 0) instead of running on, reparented to init; a
helper process that is not started through :func:`start` (the online identifier's
refit workers) calls :func:`~preisach_ff.io.parent_death.die_with_parent` first.
The supervisor itself runs under
:func:`supervising`: SIGINT, SIGTERM and SIGHUP raise :class:`Stopped` in its
main thread, so its ``with``/``finally`` blocks stop the children (:func:`stop`:
SIGINT, the child's own clean stop, then SIGKILL after a grace) and it exits
with :attr:`Stopped.status`, ``128 + signal`` as a shell reports it (130 SIGINT,
143 SIGTERM, 129 SIGHUP). Signals after the first are ignored while the children
stop. The parent-death signal is sent when the *thread* that started the child
ends: supervisors start their children from the main thread.
"""

import contextlib
import itertools
import os
import signal
import subprocess
import sys

from ..io import parent_death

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


#: The signals a supervisor stops its children on (:func:`supervising`).
SUPERVISOR_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


class Stopped(BaseException):
    """
    A supervisor was asked to stop by signal :attr:`signum` (:func:`supervising`).

    A ``BaseException``, as ``KeyboardInterrupt``: no ``except Exception`` of
    the supervised code swallows it, every ``finally`` runs.
    """

    def __init__(self, signum):
        super().__init__(f'stopped by {signal.Signals(signum).name}')
        self.signum = int(signum)

    @property
    def name(self):
        """Return the signal's name, e.g. ``'SIGTERM'``."""
        return signal.Signals(self.signum).name

    @property
    def status(self):
        """Return the supervisor's exit status: ``128 + signum``, as a shell reports it."""
        return 128 + self.signum


@contextlib.contextmanager
def supervising():
    """
    Within: SIGINT, SIGTERM and SIGHUP raise :class:`Stopped` (once), later ones are ignored.

    Call from the main thread of a supervisor, around the code that starts and
    stops its children; the previous handlers are back after it.
    """
    previous = {sig: signal.getsignal(sig) for sig in SUPERVISOR_SIGNALS}

    def handler(signum, frame):
        for sig in SUPERVISOR_SIGNALS:       # the children's stop runs undisturbed
            signal.signal(sig, signal.SIG_IGN)
        raise Stopped(signum)
    for sig in SUPERVISOR_SIGNALS:
        signal.signal(sig, handler)
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


def start(argv, env, log_path=None):
    """
    Start ``argv`` in a new process group, to receive SIGTERM when this process dies.

    The child takes SIGINT (:func:`stop`) even if this process ignores it.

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
        parent = os.getpid()
        parent_death.resolve()      # resolved here: the child between fork and exec only calls it

        def child_setup():
            # A supervisor started in the background by a non-interactive shell (``cmd &``)
            # ignores SIGINT, and an ignored signal stays ignored across exec: the child
            # would not take the SIGINT stop() sends it.
            signal.signal(signal.SIGINT, signal.SIG_DFL)
            parent_death.die_with_parent(parent=parent)
        proc = subprocess.Popen(
            list(argv), env=env, stdin=subprocess.DEVNULL, stdout=log,
            stderr=subprocess.STDOUT if log is not None else None,
            start_new_session=True, preexec_fn=child_setup)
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


def stop_all(procs, timeout=10.0):
    """
    Stop processes from :func:`start` at once: SIGINT to each, then :func:`stop` each in order.

    Returns their exit codes in order.  Each stops in its own time; the slowest, not
    their sum, is what a supervisor's stop takes.
    """
    procs = list(procs)
    for proc in procs:
        if proc.poll() is None:
            _signal_group(proc, signal.SIGINT)
    return [stop(proc, timeout) for proc in procs]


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
