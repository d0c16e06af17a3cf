"""
A node's status on ``/diagnostics`` (``diagnostic_msgs/DiagnosticArray``) and its counters.

:class:`Diagnostics` publishes a node's status at 1 Hz, with the level rules every
node shares (ERROR after a stall of the executor thread, WARN for
:data:`WARN_WINDOW_S` after a loss); the recorder reports through it directly.
:class:`Health` keeps the per-message counters of the loop's nodes (handled,
rejected by reason, lost by reason, gaps, saturation, compute time, lateness),
the samples missing from the input found by
:class:`~preisach_ff.experiment.pairing.StampGrid`, and reports them through a
:class:`Diagnostics`; :class:`Histogram` keeps percentiles.

Final reports: a loop node's status carries ``stream`` (:data:`STREAMS`) and
``last_stamp_ns`` (the last input's stamp, 0 before any).  When its input has been
quiet for :data:`END_QUIET_S` after samples came (the reference stream complete,
or paused) the node reports at once with ``stream: ended``, and once more with
``stream: stopped`` when it stops (:meth:`Health.final`): a report with a
:data:`FINAL_STREAMS` state holds the counts of every input the node has taken
up to ``last_stamp_ns``, which the recorder waits for before it closes its file
(:func:`is_final`).
"""

import collections
import math
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
import numpy as np
from rclpy.duration import Duration
import rclpy.logging
from rclpy.publisher import Publisher

from ..core.options import HISTOGRAM_COLUMNS, HISTOGRAM_COUNT, HISTOGRAM_MAX, HISTOGRAM_TOTAL
from ..experiment.contract import DIAGNOSTICS
from ..experiment.pairing import StampGrid
from .runtime import LIVENESS, qos

__all__ = ['Diagnostics', 'Health', 'Histogram', 'LOST_REASONS', 'WARN_WINDOW_S',
           'STREAMS', 'FINAL_STREAMS', 'END_QUIET_S', 'is_final',
           'SUBSCRIBERS', 'PUBLISHERS', 'LOG_ITEMS', 'listing', 'non_finite', 'matched_counts']

#: Reasons a sample is counted as lost: missing from the stamp grid of its input.
#: (No rmw ``message_lost`` events: see :mod:`preisach_ff.ros.runtime`; a sample the
#: middleware drops is missing from the grid all the same.)
LOST_REASONS = ('stamp_step',)

#: Messages whose times :meth:`Health.record` holds at most before binning them.
_BIN_EVERY = 4096

#: Seconds a loss keeps the diagnostics level at WARN.
WARN_WINDOW_S = 10.0

#: Key prefix of a publisher's matched subscriptions: ``subscribers.<topic>``.
SUBSCRIBERS = 'subscribers.'
#: Key prefix of a subscription's matched publishers: ``publishers.<topic>``.
PUBLISHERS = 'publishers.'

#: A loop node's input stream: none yet, samples coming, quiet for END_QUIET_S, node stopping.
STREAMS = ('waiting', 'running', 'ended', 'stopped')
#: The ``stream`` states whose report holds the node's final counts (up to ``last_stamp_ns``).
FINAL_STREAMS = ('ended', 'stopped')
#: Seconds without an input, after some, that end a loop node's stream (a report at once).
END_QUIET_S = 0.25
#: Longest wait (s) of a stopping node for its final report to be acknowledged.
FINAL_ACK_S = 0.2
#: Seconds between two looks at whether the input went quiet.
_END_POLL_S = 0.05


def is_final(values, last_stamp_ns=None):
    """
    Whether a loop node's report ``values`` (``{key: text}``) holds its final counts.

    Its ``stream`` is one of :data:`FINAL_STREAMS` and, with ``last_stamp_ns``
    (the last stamp of the node's input the caller has seen), its own
    ``last_stamp_ns`` is not before it (a report of an earlier pause is no final one).
    """
    if values.get('stream') not in FINAL_STREAMS:
        return False
    try:
        return last_stamp_ns is None or int(values.get('last_stamp_ns', 0)) >= last_stamp_ns
    except ValueError:
        return False


#: Items (channels, values) a log line names before ``... and N more``.
LOG_ITEMS = 5


def listing(items, first=LOG_ITEMS):
    """
    Return ``items`` (a mapping or a sequence) as log text naming the first ``first`` only.

    ``{'a': nan, 'b': inf, ... and 998 more}``; as ``repr`` when there are at most
    ``first``.  A line of a rejected message at 1000 channels stays a line: what it
    names is an example, the counters are exact.
    """
    items = dict(items) if hasattr(items, 'keys') else list(items)
    rest = len(items) - first
    if rest <= 0:
        return repr(items)
    if isinstance(items, dict):
        shown = ', '.join(f'{k!r}: {v!r}' for k, v in list(items.items())[:first])
        return f'{{{shown}, ... and {rest} more}}'
    return f'[{", ".join(repr(v) for v in items[:first])}, ... and {rest} more]'


def non_finite(channels, values):
    """Return log text of the channels whose value is not finite, as :func:`listing`."""
    values = values.tolist() if hasattr(values, 'tolist') else list(values)
    bad = {n: v for n, v in zip(channels, values) if not math.isfinite(v)}
    return f'{listing(bad)} ({len(bad)} of {len(values)} channels)'


def matched_counts(endpoints):
    """
    Return ``{key: count}`` of the DDS-matched peers of publishers and subscriptions.

    A publisher gives ``subscribers.<topic>`` (``get_subscription_count()``), a
    subscription ``publishers.<topic>`` (``get_publisher_count()``).  With
    ``rmw_fastrtps_cpp`` both count the peers the DataWriter (DataReader)
    listener saw in ``on_publication_matched`` (``on_subscription_matched``),
    i.e. endpoints that discovered each other with compatible QoS -- not the
    graph's list of endpoints (``count_subscribers()``).  The reference
    generator's ``wait_for`` reads these keys
    (:mod:`preisach_ff.ros.reference_generator_node`).
    """
    out = {}
    for endpoint in endpoints:
        if isinstance(endpoint, Publisher):
            out[SUBSCRIBERS + endpoint.topic_name] = endpoint.get_subscription_count()
        else:
            out[PUBLISHERS + endpoint.topic_name] = endpoint.get_publisher_count()
    return out


class Diagnostics:
    """
    A node's status on ``/diagnostics``, one ``DiagnosticArray`` every ``period`` s.

    ``report()`` returns ``(message, values, warn)``: the status message, the
    values (an ordered mapping of name -> number or text) and whether something
    since the previous report warrants WARN.  Every status also carries
    ``stalls`` and ``stall_max_s`` (the executor thread's,
    :data:`~preisach_ff.ros.runtime.LIVENESS`).  The level is ERROR after a
    stall since the previous report; WARN while a loss (:meth:`lost`) is less
    than :data:`WARN_WINDOW_S` old, or ``warn``; else OK.  The status is named
    ``<node>: messages``, its hardware id the node's fully qualified name.
    """

    def __init__(self, node, report, period=1.0):
        self.node, self._report = node, report
        self._stalls = LIVENESS.stalls
        self._lost_at = -math.inf
        self._pub = node.create_publisher(DiagnosticArray, DIAGNOSTICS, qos('reliable', 10))
        self._timer = node.create_timer(period, self.publish)

    def lost(self):
        """Note a loss now: the level stays WARN for :data:`WARN_WINDOW_S`."""
        self._lost_at = time.monotonic()

    def wait_acked(self, timeout_s):
        """Wait up to ``timeout_s`` until every subscriber acknowledged the reports."""
        self._pub.wait_for_all_acked(Duration(nanoseconds=int(timeout_s * 1e9)))

    def publish(self):
        """Publish one ``DiagnosticArray`` with the node's status now."""
        message, values, warn = self._report()
        stalled, self._stalls = LIVENESS.stalls > self._stalls, LIVENESS.stalls
        warn = warn or time.monotonic() - self._lost_at < WARN_WINDOW_S
        values = dict(values, stalls=LIVENESS.stalls, stall_max_s=LIVENESS.longest_s)
        node = self.node
        status = DiagnosticStatus(
            level=(DiagnosticStatus.ERROR if stalled else
                   DiagnosticStatus.WARN if warn else DiagnosticStatus.OK),
            name=f'{node.get_name()}: messages', hardware_id=node.get_fully_qualified_name(),
            message=message, values=[KeyValue(key=k, value=_fmt(v)) for k, v in values.items()])
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = node.get_clock().now().to_msg()
        self._pub.publish(msg)


class Histogram:
    """
    Percentiles of positive durations (s) from logarithmic bins, with exact mean and max.

    :data:`BINS_PER_DECADE` bins per decade from 100 ns over nine decades, i.e.
    a percentile within 3 %.
    """

    BINS_PER_DECADE = 40
    LOW_S = 1e-7
    _BINS = 9 * BINS_PER_DECADE

    def __init__(self):
        #: Counts per bin (int64) and the sums, columns ``HISTOGRAM_*`` of
        #: :mod:`preisach_ff.core.options` (float64): arrays a compiled kernel adds to.
        self.bins = np.zeros(self._BINS + 1, dtype=np.int64)
        self.sums = np.zeros(HISTOGRAM_COLUMNS)

    @property
    def count(self):
        """Return the number of durations added."""
        return int(self.sums[HISTOGRAM_COUNT])

    @property
    def total(self):
        """Return the sum of the durations (s)."""
        return float(self.sums[HISTOGRAM_TOTAL])

    @property
    def max(self):
        """Return the longest duration (s), 0 when empty."""
        return float(self.sums[HISTOGRAM_MAX])

    def add_all(self, seconds):
        """Add an array of durations (s) at once, as :meth:`add` each in turn."""
        seconds = np.asarray(seconds, dtype=float)
        if not seconds.size:
            return
        k = (np.log10(np.maximum(seconds, self.LOW_S) / self.LOW_S)
             * self.BINS_PER_DECADE).astype(np.int64)
        np.add.at(self.bins, np.minimum(k, self._BINS), 1)
        sums, longest = self.sums, float(seconds.max())
        sums[HISTOGRAM_MAX] = max(sums[HISTOGRAM_MAX], longest) if sums[HISTOGRAM_COUNT] \
            else longest
        sums[HISTOGRAM_COUNT] += seconds.size
        sums[HISTOGRAM_TOTAL] += float(seconds.sum())

    def add(self, seconds):
        """Add one duration (s); negative ones count in the lowest bin."""
        k = int(math.log10(max(seconds, self.LOW_S) / self.LOW_S) * self.BINS_PER_DECADE)
        self.bins[min(k, self._BINS)] += 1
        sums = self.sums
        sums[HISTOGRAM_COUNT] += 1
        sums[HISTOGRAM_TOTAL] += seconds
        sums[HISTOGRAM_MAX] = max(sums[HISTOGRAM_MAX], seconds) \
            if sums[HISTOGRAM_COUNT] > 1 else seconds

    @property
    def mean(self):
        """Return the mean duration (s), 0 when empty."""
        return self.total / self.count if self.count else 0.0

    def percentile(self, q):
        """Return percentile ``q`` (%, in s): the centre of its bin, at most the max."""
        if not self.count:
            return 0.0
        k = int(np.searchsorted(np.cumsum(self.bins), q / 100.0 * self.count))
        return min(self.LOW_S * 10.0 ** ((k + 0.5) / self.BINS_PER_DECADE), self.max)


class Health:
    """
    Message counters of a node, published on ``/diagnostics`` at 1 Hz.

    Parameters
    ----------
    node : rclpy.node.Node
        The node that owns the counters (publisher and timer are created on it).
    reasons : sequence of str
        Reasons a message can be rejected for; each is reported, also at zero.
    channels : sequence of str
        Channel names for the per-channel saturation counters.
    period : float
        Publication period (s).
    grid : StampGrid, optional
        The stamp grid of the node's input stream, for :meth:`stamped`.

    Notes
    -----
    The status reports ``handled``, ``rejected`` and ``rejected.<reason>``;
    ``lost`` and ``lost.<reason>`` (:data:`LOST_REASONS`: ``stamp_step``
    samples missing from the input's stamp grid), ``lost_longest_run``
    (consecutive missing samples) and
    ``period_ms`` (the expected input period, 0 until learned); ``gaps``,
    ``off_grid`` (long input steps off the stamp grid: samples may be missing there,
    stamps at irregular times cannot say; not counted as lost),
    ``resets``, ``saturated.<channel>`` (messages with the command at a limit);
    ``late_ms_p50``/``_p99``/``_max`` (receive time minus the stamp, of the
    accepted inputs);
    ``compute_ms_mean``/``_max``/``_p50``/``_p99`` (since start, see
    :class:`Histogram`), ``handle_ms_mean``/``_max`` (whole callback);
    ``subscribers.<topic>`` and ``publishers.<topic>`` (the matched peers of
    each endpoint in :attr:`endpoints`, :func:`matched_counts`: what the graph
    shows), ``subscribers_in_process.<topic>`` (readers in the process that take a
    publisher's messages without a subscription, :attr:`in_process`: a composed
    recorder's tap, which the graph does not show), plus any
    ``extra`` values, then ``stalls`` and ``stall_max_s`` (:class:`Diagnostics`).
    The level follows :class:`Diagnostics`: ERROR after a stall, WARN for
    :data:`WARN_WINDOW_S` after a lost sample, or when messages were rejected, a
    gap or a step off the grid occurred or a channel saturated since the previous
    report, or while a publisher of :attr:`outputs` has no subscriber (the message then ends with,
    e.g., ``commands have no subscriber``); else OK.

    """

    def __init__(self, node, reasons, channels=(), period=1.0, grid=None):
        self.node = node
        self.handled, self.resets = 0, 0
        self.rejected = {reason: 0 for reason in reasons}
        self.lost = {reason: 0 for reason in LOST_REASONS}
        self.channels = list(channels)
        #: Messages with the command at a limit, per channel (int64, in order).
        self.saturation = np.zeros(len(self.channels), dtype=np.int64)
        self.grid = StampGrid() if grid is None else grid
        #: Stamps of the samples rejected since the last accepted one (for :meth:`stamped`;
        #: while any is held a loop node takes the next sample the general way).
        self.rejected_stamps = []
        self.extra = {}
        #: Publishers and subscriptions whose matched peers are reported.
        self.endpoints = []
        #: ``{publisher: (phrase, local)}``: outputs that warrant WARN with ``phrase``
        #: (e.g. ``'commands have no subscriber'``) while no subscriber is matched and
        #: ``local()`` (subscribers in the process, e.g. a composed recorder's tap) is 0.
        self.outputs = {}
        #: ``{topic: n}``: readers in this process that take a publisher's messages without
        #: a subscription (a composed recorder's tap), as ``subscribers_in_process.<topic>``.
        self.in_process = {}
        self.compute, self.late = Histogram(), Histogram()
        self._handle_sum = self._handle_max = 0.0
        #: Compute and callback times of the handled messages not binned yet (:meth:`record`).
        self._times = []
        self._last = self._snapshot()
        self._loggers = {}
        self._logger_name = node.get_logger().name
        self._diagnostics = Diagnostics(node, self._report, period)
        self._stream, self._inputs, self._input_at = 'waiting', 0, 0.0
        self._last_rejected_ns = 0
        node.create_timer(_END_POLL_S, self._watch_stream)

    @property
    def gaps(self):
        """Return the pauses of the input stream (steps beyond the grid's timeout)."""
        return self.grid.gaps

    @property
    def saturated(self):
        """Return ``{channel: messages with its command at a limit}``."""
        return dict(zip(self.channels, self.saturation.tolist()))

    def _snapshot(self):
        return (sum(self.rejected.values()), self.gaps, self.grid.off_grid,
                int(self.saturation.sum()))

    def reject(self, reason, detail='', stamp_ns=None):
        """
        Count a dropped message and log it, throttled to one line a second.

        ``stamp_ns``, the message's stamp if it has one: a rejected sample on the
        grid is not counted as lost by the next :meth:`stamped` (see there).
        """
        if stamp_ns is not None:
            self.rejected_stamps.append(stamp_ns)
            self._last_rejected_ns = max(self._last_rejected_ns, stamp_ns)
        self.rejected[reason] = self.rejected.get(reason, 0) + 1
        self._log(reason).warning(
            f'dropped message ({reason}): {detail} [{self.rejected[reason]} so far]',
            throttle_duration_sec=1.0)

    def _log(self, reason):
        """Return the logger of ``reason`` (its own throttling)."""
        logger = self._loggers.get(reason)
        if logger is None:
            logger = self._loggers[reason] = rclpy.logging.get_logger(self._logger_name)
        return logger

    def stamped(self, stamp_ns, now_ns, held=''):
        """
        Account for an accepted input sample stamped ``stamp_ns``, received at ``now_ns``.

        Counts the samples missing before it (:class:`StampGrid`; a pause of
        the stream counts in ``gaps``, a long step off the grid in ``off_grid``)
        and its lateness; returns the number missing.  Only accepted samples: a
        rejected one counts in ``rejected`` alone (its stamp, a NaN's 0, says
        nothing of lateness or gaps), and one rejected between two accepted ones
        is not missing from the grid.  Each event is logged in the words of its
        counter (throttled); ``held`` (e.g. ``'holding the command and
        re-synchronizing'``) is what the node did about the step, appended.
        """
        grid = self.grid
        last, rejected = grid.last_ns, self.rejected_stamps
        between = 0
        if rejected:
            between = sum(1 for s in rejected if (last is None or s > last) and s < stamp_ns)
            rejected.clear()
        late = now_ns - stamp_ns
        self.late.add(late * 1e-9)
        missing = grid.observe(stamp_ns, late, between)
        step = '' if last is None else f'a step of {(stamp_ns - last) * 1e-9:.6g} s'
        held = f'; {held}' if held else ''
        if missing:
            queued = (f', received {late * 1e-9:.3g} s late: this node fell behind and its '
                      'queue dropped them' if stamp_ns - last > grid.timeout_ns else '')
            self.count_lost('stamp_step', missing, f'{missing} sample(s) before stamp '
                            f'{stamp_ns * 1e-9:.9f} s ({step} on the '
                            f'{grid.period_ns * 1e-6:g} ms grid{queued})', held)
        elif grid.event == 'gap':
            self.node.get_logger().info(
                f'gap: {step} > the timeout {grid.timeout_ns * 1e-9:g} s (the stream paused; '
                f'{grid.gaps} gaps so far){held}')
        elif grid.event == 'off_grid':
            self._log('off_grid').warning(
                f'off the grid: {step} before stamp {stamp_ns * 1e-9:.9f} s is not a multiple '
                f'of the {grid.period_ns * 1e-6:g} ms period (or the steps before it were '
                'not): stamps at irregular times cannot say whether samples are missing, so '
                f'none is counted as lost [{grid.off_grid} such steps so far]{held}',
                throttle_duration_sec=1.0)
        elif held:        # while the period is learned: the step is judged once it is
            self.node.get_logger().info(f'{step} before stamp {stamp_ns * 1e-9:.9f} s{held}')
        return missing

    def count_lost(self, reason, count, detail='', held=''):
        """Count ``count`` lost samples for ``reason`` and log it, throttled."""
        self.lost[reason] += count
        self._diagnostics.lost()
        # a loss that held the command has its own throttle: its first line always shows
        self._log('lost.' + reason + ('.held' if held else '')).warning(
            f'lost {detail or count} ({reason}) [{sum(self.lost.values())} so far]{held}',
            throttle_duration_sec=1.0)

    def record(self, compute_s, handle_s):
        """
        Record a handled message's compute and whole-callback times (s).

        Counted at once; the times are binned in one vectorized step at the next
        report (:meth:`values`) or every :data:`_BIN_EVERY` messages: at 1 kHz a
        histogram's Python per sample was a tenth of the loop node's callback.
        """
        self.handled += 1
        times = self._times
        times.append((compute_s, handle_s))
        if len(times) >= _BIN_EVERY:
            self._bin()

    def _bin(self):
        """Add the times :meth:`record` holds to the histogram and the callback sums."""
        if not self._times:
            return
        times = np.array(self._times)
        self._times.clear()
        self.compute.add_all(times[:, 0])
        self._handle_sum += float(times[:, 1].sum())
        self._handle_max = max(self._handle_max, float(times[:, 1].max()))

    @property
    def stream(self):
        """Return the input stream's state, one of :data:`STREAMS`."""
        self._observe()
        return self._stream

    def _observe(self):
        """Note new inputs since the last look: the stream is running (unless stopped)."""
        inputs = self.handled + sum(self.rejected.values())
        if inputs != self._inputs and self._stream != 'stopped':
            self._stream, self._inputs, self._input_at = 'running', inputs, time.monotonic()

    @property
    def last_stamp_ns(self):
        """Return the stamp of the last input taken (accepted or rejected), 0 before any."""
        return max(self.grid.last_ns or 0, self._last_rejected_ns)

    def _watch_stream(self):
        """Report at once when the input has been quiet for :data:`END_QUIET_S`."""
        if self.stream == 'running' and time.monotonic() - self._input_at >= END_QUIET_S:
            self._stream = 'ended'
            self.publish()

    def resume(self):
        """Start a new stream (a managed node activated again): ``waiting`` until an input."""
        self._stream, self._inputs = 'waiting', self.handled + sum(self.rejected.values())

    def final(self):
        """Publish the report of a node that stops (``stream: stopped``): its last counts."""
        self._observe()
        self._stream = 'stopped'
        if self.node.context.ok():
            self.publish()
            self._diagnostics.wait_acked(FINAL_ACK_S)

    def values(self):
        """Return the reported values as an ordered dict of name -> number."""
        self._bin()
        out = collections.OrderedDict(
            handled=self.handled, rejected=sum(self.rejected.values()))
        out.update((f'rejected.{k}', v) for k, v in self.rejected.items())
        out['lost'] = sum(self.lost.values())
        out.update((f'lost.{k}', v) for k, v in self.lost.items())
        out['lost_longest_run'] = self.grid.longest
        out['period_ms'] = 1e-6 * (self.grid.period_ns or 0)
        out['gaps'], out['off_grid'] = self.gaps, self.grid.off_grid
        out['resets'] = self.resets
        out.update((f'saturated.{k}', v) for k, v in self.saturated.items())
        late, compute = self.late, self.compute
        out.update(late_ms_p50=1e3 * late.percentile(50.0),
                   late_ms_p99=1e3 * late.percentile(99.0), late_ms_max=1e3 * late.max,
                   compute_ms_mean=1e3 * compute.mean, compute_ms_max=1e3 * compute.max,
                   compute_ms_p50=1e3 * compute.percentile(50.0),
                   compute_ms_p99=1e3 * compute.percentile(99.0),
                   handle_ms_mean=1e3 * self._handle_sum / max(self.handled, 1),
                   handle_ms_max=1e3 * self._handle_max)
        out.update(matched_counts(self.endpoints))
        out.update((f'subscribers_in_process.{topic}', n)
                   for topic, n in self.in_process.items() if n)
        out.update(self.extra)
        out.update(stream=self.stream, last_stamp_ns=self.last_stamp_ns)
        return out

    def watch_output(self, publisher, phrase, local=None):
        """Report ``publisher``'s subscribers; WARN with ``phrase`` while it has none."""
        self.endpoints.append(publisher)
        self.outputs[publisher] = (phrase, local)

    def _report(self):
        """Return ``(message, values, warn)`` for :class:`Diagnostics`."""
        now, values = self._snapshot(), self.values()
        warn, self._last = any(a > b for a, b in zip(now, self._last)), now
        alone = [phrase for pub, (phrase, local) in self.outputs.items()
                 if values[SUBSCRIBERS + pub.topic_name] == 0 and not (local and local())]
        off = values['off_grid']
        return (f'{values["handled"]} handled, {values["rejected"]} rejected, '
                f'{values["lost"]} lost, {values["gaps"]} gaps'
                + (f', {off} steps off the grid' if off else '')
                + ''.join(f'; {phrase}' for phrase in alone)), values, warn or bool(alone)

    def publish(self):
        """Publish one ``DiagnosticArray`` with this node's status now."""
        self._diagnostics.publish()


def _fmt(value):
    if isinstance(value, float):
        return f'{value:.6g}'
    return str(value)
