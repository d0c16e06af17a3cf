"""
The ``main()`` of every node, its ``--help``, signals, executor, QoS and timing helpers.

A bad parameter (or an output file it cannot create) ends a node at start-up with
one error line naming the key and exit status :data:`EXIT_BAD_PARAMETER` (the
node class's own ``EXIT_BAD_PARAMETER`` if it sets one: the recorder's is 1).
SIGINT (once or repeatedly), SIGTERM and SIGHUP end it cleanly with status 0 (SIGTERM is
also what a node started by a supervisor of the package receives when that supervisor
dies: :mod:`preisach_ff.app.processes`): a signal only sets a flag
(:class:`StopSignals`), the callback in progress completes (nothing is half
published), the spin loop returns, the node finalizes in ``destroy_node``
(state file, recording), and rclpy shuts down.  Callbacks run on rclpy's
``EventsExecutor``, which dispatches a message about ten times cheaper than the
``SingleThreadedExecutor`` (that rebuilds its wait set for every message).
No subscription registers a QoS event callback (``message_lost``): with the
``EventsExecutor``, the pinned ``rmw_fastrtps_cpp`` 8.4.3 can deadlock between
a lost sample and the executor taking the event (ros2/rmw_fastrtps#890), so
losses are counted from the stamps alone.  :data:`LIVENESS` watches the
executor thread from a second thread: a spin that does not come back within
:data:`STALL_S` is logged as an error and counted in ``/diagnostics``; a stop
that the spin does not reach within :data:`STOP_GRACE_S` finalizes the nodes'
files from that thread and ends the process (status 1) instead of hanging.  An
orphan (its supervisor died) that has not stopped :data:`ORPHAN_GRACE_S` after the
signal is ended the same way, and by the kernel after :data:`ORPHAN_DEADLINE_S`
should even the watch be held.
"""

import ctypes
import os
import signal
import sys
import threading
import time

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.experimental import EventsExecutor
import rclpy.logging
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from ..experiment import schema

__all__ = ['EXIT_BAD_PARAMETER', 'SPIN_TIMEOUT_S', 'STALL_S', 'STOP_GRACE_S', 'FINISH_GRACE_S',
           'ORPHAN_GRACE_S', 'ORPHAN_DEADLINE_S', 'TEARDOWN_GRACE_S', 'orphaned', 'exit_status',
           'leave',
           'StopSignals', 'Liveness', 'LIVENESS', 'init', 'bad_parameter_status', 'create_node',
           'help_requested', 'print_help', 'spin', 'serve', 'run_node', 'qos', 'warm_up',
           'wall_seconds', 'init_args']

#: Exit status of a node whose parameters are invalid.
EXIT_BAD_PARAMETER = 2

#: Longest wait of one executor call (s): how soon a signal is seen while idle.
SPIN_TIMEOUT_S = 0.1

#: A spin call that has not returned for this long (s) is a stall of the executor thread.
STALL_S = 1.0

#: Longest time (s) a requested stop may wait for the spin loop before the process ends.
STOP_GRACE_S = 5.0

#: Longest time (s) the nodes may take to finalize once the spin loop has returned.
FINISH_GRACE_S = 60.0
#: Longest time (s) an orphaned node (its supervisor died: the parent-death signal,
#: :mod:`preisach_ff.app.processes`) may take to stop: after it the watch finalizes the
#: files and ends the process (status 1), as for a stuck spin; nobody waits for it.
ORPHAN_GRACE_S = 1.5
#: The kernel ends an orphaned node this long (s) after its stop signal (``SIGALRM``'s
#: default action, status -14) should the watch itself not get to run (the interpreter
#: lock held by a call that never returns).
ORPHAN_DEADLINE_S = 2.5
#: Longest time (s) the middleware's teardown (``executor.shutdown``, ``rclpy``'s
#: shutdown) may take once every node is destroyed and its files are written.
TEARDOWN_GRACE_S = 5.0


class StopSignals:
    """
    SIGINT, SIGTERM and SIGHUP handlers of a node process that only set :attr:`stop`.

    Made once in a process main, they stay installed for the rest of the
    process: every later signal (a second Ctrl-C, ``timeout -s INT``, a
    supervisor's SIGTERM while the node finalizes) is only recorded in
    :attr:`received`, never a ``KeyboardInterrupt`` in the middle of
    ``destroy_node`` or after it.  The first signal of an orphan (the parent-death
    SIGTERM) also arms ``SIGALRM`` at :data:`ORPHAN_DEADLINE_S`, default action.
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)

    def __init__(self):
        self.stop = threading.Event()
        self.received = []
        for sig in self.SIGNALS:
            signal.signal(sig, self._handler)

    def _handler(self, signum, frame):
        self.received.append(signal.Signals(signum).name)
        if orphaned() and not self.stop.is_set():
            # the kernel's last word: nothing of this process needs to run for it
            signal.signal(signal.SIGALRM, signal.SIG_DFL)
            signal.setitimer(signal.ITIMER_REAL, ORPHAN_DEADLINE_S)
        self.stop.set()

    def ignore(self):
        """
        Ignore the signals from now on: the process only exits.

        Python's finalization would put back the default action (die by the
        signal, status -2) for a signal that arrives late.
        """
        for sig in self.SIGNALS:
            signal.signal(sig, signal.SIG_IGN)


class Liveness:
    """
    The executor thread's heartbeat, watched from a daemon thread.

    :func:`spin` calls :meth:`beat` after every executor call (at least every
    :data:`SPIN_TIMEOUT_S` while idle), so a heartbeat older than
    :data:`STALL_S` means a callback or the middleware holds the thread: it is
    logged as an error once per stall, counted in :attr:`stalls`, and its
    length kept in :attr:`longest_s` (both in every node's ``/diagnostics``).
    Once a stop was requested, a spin loop still stuck after
    :data:`STOP_GRACE_S` runs the :attr:`finalizers` (the recorder closes its
    file) from the watch thread and ends the process with status 1.  After the
    spin loop returned, :meth:`finishing` gives the nodes' own finalization
    :data:`FINISH_GRACE_S` instead, without counting stalls; once every node is
    destroyed (:meth:`finalized`), a teardown of the middleware still running after
    :data:`TEARDOWN_GRACE_S` is logged and the process ends with the status it
    would have had (nothing of the nodes' is left to do).  In an orphan
    (:func:`orphaned`) every grace is :data:`ORPHAN_GRACE_S` from the stop request.
    """

    def __init__(self):
        self.stalls, self.longest_s = 0, 0.0
        self.finalizers = []
        self._beat = time.monotonic()
        self._finishing = False
        self._status = None
        self._thread = None
        self._logger = None

    def finishing(self):
        """Mark that the spin loop has returned: the nodes finalize (no stalls counted now)."""
        self._finishing = True
        self.beat()

    def finalized(self, status):
        """Mark that every node is destroyed: only the middleware's teardown is left."""
        self._status = status
        self.beat()

    def beat(self):
        """Record that the executor thread is alive."""
        self._beat = time.monotonic()

    def start(self, logger, stop):
        """Start watching (once per process); ``stop`` is the process's stop event."""
        self._logger, self._beat = logger, time.monotonic()
        if self._thread is None:
            self._thread = threading.Thread(target=self._watch, args=(stop,), daemon=True,
                                            name='liveness')
            self._thread.start()

    def _watch(self, stop):
        stalled, stop_seen = False, None
        while True:
            time.sleep(STALL_S / 4)
            late = time.monotonic() - self._beat
            if late > STALL_S and not self._finishing:
                if not stalled:
                    self.stalls += 1
                    self._logger.error(f'executor stalled: no spin for {late:.1f} s '
                                       f'[{self.stalls} stall(s) so far]')
                stalled = True
                self.longest_s = max(self.longest_s, late)
            elif stalled:
                stalled = False
                self._logger.warning(f'executor resumed after {self.longest_s:.1f} s')
            if self._status is not None and late > TEARDOWN_GRACE_S:
                self._logger.warning(
                    f'the middleware teardown has not returned {TEARDOWN_GRACE_S:g} s after '
                    f'every node finalized: exiting with status {self._status}')
                sys.stdout.flush()
                sys.stderr.flush()
                os._exit(self._status)
            if stop.is_set():
                stop_seen = stop_seen or time.monotonic()
                orphan = orphaned()     # nobody waits for it: a bound from the stop alone
                grace = ORPHAN_GRACE_S if orphan else \
                    FINISH_GRACE_S if self._finishing else STOP_GRACE_S
                if time.monotonic() - stop_seen > grace and (orphan or late > grace):
                    self._logger.error(
                        f'stopping after its supervisor died, not stopped within {grace:g} s: '
                        'finalizing and exiting' if orphan else
                        'stop requested but the executor is stuck: finalizing and exiting')
                    for finalize in self.finalizers:
                        finalize()
                    os._exit(1)


#: The liveness watch of this process (one executor thread per process).
LIVENESS = Liveness()

#: The process that started this one (read at import, before any stop).
_PARENT = os.getppid()


def orphaned():
    """Return whether the process that started this one has died (reparented since)."""
    return os.getppid() != _PARENT


_INIT_ARGS = []


def init_args():
    """Return the arguments the process handed to :func:`init` (empty before it)."""
    return list(_INIT_ARGS)


def init(args, name):
    """
    Initialize rclpy with ``args``, without its signal handlers; False if unreadable.

    rcl parses ``--params-file`` files here, so a YAML syntax error surfaces
    as ``RCLError`` before any node exists; it gets one error line on logger
    ``name`` instead of a traceback.  The arguments are kept (:func:`init_args`):
    rclpy keeps no view of the parameters files, which
    :func:`preisach_ff.ros.params.params_files` reads from them.
    """
    _INIT_ARGS[:] = list(sys.argv if args is None else args)
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except RuntimeError as err:  # rclpy._rclpy_pybind11.RCLError
        rclpy.logging.get_logger(name).error(f'bad parameters: {err}')
        return False
    return True


def bad_parameter_status(node_class):
    """Return the exit status of ``node_class`` for a bad parameter (see :func:`create_node`)."""
    return getattr(node_class, 'EXIT_BAD_PARAMETER', EXIT_BAD_PARAMETER)


def create_node(node_class, *args, **kwargs):
    """
    Construct ``node_class``; on a bad parameter log one error line and return None.

    Call after ``rclpy.init``.  The line reads ``bad parameter <node>.<key>: why
    (got value)`` (or ``cannot start: why`` for a file it cannot create) on the
    node's logger; the caller exits with :func:`bad_parameter_status`.
    """
    log = rclpy.logging.get_logger(getattr(node_class, 'NODE_NAME', node_class.__name__))
    try:
        return node_class(*args, **kwargs)
    except schema.ConfigError as err:
        log.error(f'bad parameter {err}')
    except ParameterException as err:
        log.error(f'bad parameter: {err}')
    except OSError as err:
        log.error(f'cannot start: {err}')
    return None


def help_requested(args=None):
    """Return whether ``-h``/``--help`` is among the non-ROS arguments (default argv)."""
    argv = sys.argv[1:] if args is None else list(args)[1:]
    ours = argv[:argv.index('--ros-args')] if '--ros-args' in argv else argv
    return '-h' in ours or '--help' in ours


def print_help(name, doc, params=()):
    """Print a node's usage, its module docstring and its parameter schema."""
    print(f'usage: ros2 run preisach_ff {name} [--ros-args --params-file FILE] '
          '[--ros-args -p NAME:=VALUE ...]\n')
    print(doc.strip())
    if params:
        print('\nparameters:')
    for p in params:
        bounds = '' if p.low is None else f', [{p.low:g}, {p.high:g}]'
        choices = '' if p.choices is None else f', one of {"|".join(p.choices)}'
        ro = ', read-only' if p.read_only else ''
        print(f'  {p.name} ({p.kind}, default {p.default!r}{bounds}{choices}{ro})\n'
              f'      {p.description}')


def spin(executor, stop, done=None):
    """
    Spin ``executor`` until ``stop`` is set, rclpy shuts down or ``done()`` is true.

    One call waits at most :data:`SPIN_TIMEOUT_S`, so that a signal (which only
    sets ``stop``) is seen while idle; every callback started runs to its end.
    """
    beat = LIVENESS.beat
    while not stop.is_set() and rclpy.ok() and not (done is not None and done()):
        executor.spin_once(timeout_sec=SPIN_TIMEOUT_S)
        beat()


def run_node(node_class, args=None, until_done=False, before_stop=None):
    """
    Run a node as its process ``main()``; return the process exit status.

    :func:`run_nodes` of the one node: spin until SIGINT, SIGTERM or external
    shutdown -- or, with ``until_done``, until the node's ``finished`` future
    completes; ``before_stop(executor, node)`` if given (the recorder drains its
    queues).  ``-h``/``--help`` prints the node's docstring and parameters (its
    :data:`~preisach_ff.experiment.schema.SCHEMAS` entry, if any) instead.
    """
    name = node_class.NODE_NAME
    if help_requested(args):     # the executable's name (EXECUTABLE), the node's schema
        print_help(getattr(node_class, 'EXECUTABLE', name),
                   sys.modules[node_class.__module__].__doc__, schema.SCHEMAS.get(name, ()))
        return 0

    def compose(nodes):
        node, = nodes
        return (nodes, node.finished.done if until_done else None,
                None if before_stop is None else lambda executor: before_stop(executor, node))
    return run_nodes([node_class], args, name, compose)


def run_nodes(node_classes, args, name, compose):
    """
    Run nodes composed in one process (one node: its ``main()``); return the exit status.

    Signals as :class:`StopSignals`; ``rclpy.init`` (unreadable parameters files:
    :func:`bad_parameter_status`); construct each class in order (a bad parameter
    destroys those made, after ``discard()`` of those that have one: the recorder
    removes its file, and gives the class's :func:`bad_parameter_status`);
    ``compose(nodes)`` returns ``(nodes in the order to destroy them, done or None,
    before_stop(executor) or None)`` for :func:`serve`.  Status 0, also when
    interrupted -- or the first non-zero ``exit_status`` of a node (the reference
    generator's when its loop never connected); a run that started ends the process
    there (:func:`leave`), without the interpreter's slow finalization.
    """
    signals = StopSignals()
    if not init(args, name):
        return (bad_parameter_status(node_classes[0]) if len(node_classes) == 1
                else EXIT_BAD_PARAMETER)
    nodes = []
    for node_class in node_classes:
        node = create_node(node_class)
        if node is None:
            for made in nodes:
                if hasattr(made, 'discard'):
                    made.discard()    # the recorder: no empty file of a run that never ran
                made.destroy_node()
            rclpy.try_shutdown()
            return bad_parameter_status(node_class)
        nodes.append(node)
    order, done, before_stop = compose(nodes)
    serve(order, signals, done, before_stop)
    leave(exit_status(nodes))


def leave(status):
    """
    End the process with ``status`` now: every node is destroyed, its files written.

    The interpreter's own finalization would then take another 2 to 3 s (measured on
    the 2-core machine of docs/benchmarks.md: 0.07 s from a SIGTERM to the end of
    ``main``, 2.4 s more to the process's exit), almost all of it in the middleware's
    static teardown; a supervisor's stop, and a parent-death stop
    (:mod:`preisach_ff.app.processes`), should not wait for it.  Output is flushed first.
    """
    sys.stdout.flush()
    sys.stderr.flush()
    ctypes.CDLL(None).fflush(None)      # C's stdio too (rcutils writes the console lines)
    os._exit(status)


def exit_status(nodes):
    """Return the first non-zero ``exit_status`` of ``nodes`` (the process's), else 0."""
    return next((node.exit_status for node in nodes if getattr(node, 'exit_status', 0)), 0)


def serve(nodes, signals, done=None, before_stop=None):
    """
    Spin ``nodes`` on one ``EventsExecutor`` until a signal, shutdown or ``done()``; stop.

    ``nodes`` is a node or a list of nodes sharing the process (composition),
    watched by :data:`LIVENESS`.  Once the spin ends, ``halt()`` of each node that
    has one (the reference generator's publishing thread stops between two samples),
    then ``before_stop(executor)`` (e.g. the recorder drains its queues); then
    ``destroy_node`` of each (where a node finalizes its files), rclpy shuts down,
    and further signals are ignored (a late second SIGINT must not kill the interpreter while it
    finalizes).
    """
    nodes = list(nodes) if isinstance(nodes, (list, tuple)) else [nodes]
    executor = EventsExecutor()
    for node in nodes:
        executor.add_node(node)
    LIVENESS.start(nodes[0].get_logger(), signals.stop)
    try:
        spin(executor, signals.stop, done)
        for node in nodes:    # a node publishing from a thread of its own stops there too
            getattr(node, 'halt', lambda: None)()
        if before_stop is not None:
            before_stop(executor)
    except ExternalShutdownException:
        pass
    finally:
        LIVENESS.finishing()
        signals.stop.set()      # what the watch needs to end a stuck finalization
        if signals.received:
            nodes[0].get_logger().info(f'stopping on {signals.received[0]}')
        for node in nodes:
            executor.remove_node(node)
            node.destroy_node()
        LIVENESS.finalized(exit_status(nodes))
        executor.shutdown()
        rclpy.try_shutdown()
        signals.ignore()


def qos(reliability='reliable', depth=10):
    """Return a keep-last ``QoSProfile`` (``reliable`` or ``best_effort``, ``depth``)."""
    policy = (ReliabilityPolicy.BEST_EFFORT if reliability == 'best_effort'
              else ReliabilityPolicy.RELIABLE)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=int(depth), reliability=policy)


def warm_up(bank, step):
    """
    Call ``step(bank)`` once, then restore the bank's ``snapshot()``: a rehearsal.

    The compiled kernels' first call compiles or loads them (up to seconds);
    rehearsed at construction, it delays no message (a stall that long would
    overflow the subscription queue).
    """
    state = bank.snapshot()
    step(bank)
    bank.restore(state)


#: Elapsed wall-clock seconds for compute and handling times: ``time.perf_counter``
#: itself (monotonic, the finest clock; not the time of day), no call in between on the
#: 1 kHz path.
wall_seconds = time.perf_counter
