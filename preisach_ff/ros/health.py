"""
Message counters of a node, published as ``diagnostic_msgs/DiagnosticArray``.

:class:`Health` keeps the per-message counters (handled, rejected by reason,
lost by reason, gaps, saturation, compute time, lateness) and publishes them on
``/diagnostics`` at 1 Hz; :class:`StampGrid` finds the samples missing from a
stream of stamps on a regular grid, :class:`Histogram` keeps percentiles.
"""

import collections
import math
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
import numpy as np
import rclpy.logging

from ..experiment.contract import DIAGNOSTICS
from .runtime import qos

__all__ = ['Health', 'Histogram', 'StampGrid', 'LOST_REASONS', 'WARN_WINDOW_S']

#: Reasons a sample is counted as lost: missing from the stamp grid, or reported
#: lost by the middleware (an rmw ``message_lost`` event).
LOST_REASONS = ('stamp_step', 'middleware')

#: Seconds a loss keeps the diagnostics level at WARN.
WARN_WINDOW_S = 10.0


class Histogram:
    """
    Percentiles of positive durations (s) from logarithmic bins, with exact mean and max.

    :data:`BINS_PER_DECADE` bins per decade from 100 ns over nine decades, i.e.
    a percentile within 3 %.
    """

    BINS_PER_DECADE = 40
    _LOW_S = 1e-7
    _BINS = 9 * BINS_PER_DECADE

    def __init__(self):
        self._bins = np.zeros(self._BINS + 1, dtype=np.int64)
        self.count = 0
        self.total = self.max = 0.0

    def add(self, seconds):
        """Add one duration (s); negative ones count in the lowest bin."""
        k = int(math.log10(max(seconds, self._LOW_S) / self._LOW_S) * self.BINS_PER_DECADE)
        self._bins[min(k, self._BINS)] += 1
        self.count += 1
        self.total += seconds
        self.max = max(self.max, seconds) if self.count > 1 else seconds

    @property
    def mean(self):
        """Return the mean duration (s), 0 when empty."""
        return self.total / self.count if self.count else 0.0

    def percentile(self, q):
        """Return percentile ``q`` (%, in s): the centre of its bin, at most the max."""
        if not self.count:
            return 0.0
        k = int(np.searchsorted(np.cumsum(self._bins), q / 100.0 * self.count))
        return min(self._LOW_S * 10.0 ** ((k + 0.5) / self.BINS_PER_DECADE), self.max)


class StampGrid:
    """
    Samples missing from a stream whose stamps lie on a regular grid.

    Parameters
    ----------
    period_ns : int
        Expected period (ns); 0 learns it as the median of the first
        :data:`LEARN` steps of at most ``timeout_ns`` (the samples missing
        meanwhile are counted once it is known).
    timeout_ns : float
        A longer step is a pause of the stream (a gap), not a loss -- unless
        the sample after it arrives more than ``timeout_ns`` late: then it
        waited in this node's queue, which dropped the samples between (a
        keep-last queue overflowing while the node was stalled).

    Notes
    -----
    A step ``d`` of more than 1.5 periods, and at most ``timeout_ns`` or late,
    misses ``round(d / period) - 1`` samples.  Stamps not after the last one
    are ignored.  ``lost`` is the total, ``longest`` the longest run of
    consecutive missing samples, ``gaps`` the pauses.

    """

    LEARN = 16

    def __init__(self, period_ns=0, timeout_ns=math.inf):
        self.period_ns = int(period_ns) or None
        self.timeout_ns = timeout_ns
        self.last_ns = None
        self.lost = self.longest = self.gaps = 0
        self._learning = []

    def observe(self, stamp_ns, late_ns=0):
        """
        Take the next stamp (ns), received ``late_ns`` after it; return the samples missing.

        A pause (see the class notes) counts in :attr:`gaps` and misses none.
        """
        last = self.last_ns
        if last is not None and stamp_ns <= last:
            return 0
        self.last_ns = stamp_ns
        if last is None:
            return 0
        step = stamp_ns - last
        if step > self.timeout_ns and late_ns <= self.timeout_ns:
            self.gaps += 1
            return 0
        if self.period_ns is not None:
            return self._count(step)
        self._learning.append(step)
        short = [d for d in self._learning if d <= self.timeout_ns]
        if len(short) < self.LEARN:
            return 0
        steps, self._learning = self._learning, []
        self.period_ns = int(np.median(short))
        return sum(self._count(d) for d in steps)

    def _count(self, step):
        if step <= 1.5 * self.period_ns:
            return 0
        missing = int(round(step / self.period_ns)) - 1
        self.lost += missing
        self.longest = max(self.longest, missing)
        return missing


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
    samples missing from the input's stamp grid, ``middleware`` samples the rmw
    reported lost), ``lost_longest_run`` (consecutive missing samples) and
    ``period_ms`` (the expected input period, 0 until learned); ``gaps``,
    ``resets``, ``saturated.<channel>`` (messages with the command at a limit);
    ``late_ms_p50``/``_p99``/``_max`` (receive time minus the input's stamp);
    ``compute_ms_mean``/``_max``/``_p50``/``_p99`` (since start, see
    :class:`Histogram`), ``handle_ms_mean``/``_max`` (whole callback);
    ``subscribers.<topic>`` (matched subscriptions of each publisher in
    :attr:`publishers`), plus any ``extra`` values.
    The level is WARN while a sample was lost in the last :data:`WARN_WINDOW_S`
    seconds, or messages were rejected, a gap occurred or a channel saturated
    since the previous report; else OK.

    """

    def __init__(self, node, reasons, channels=(), period=1.0, grid=None):
        self.node = node
        self.handled, self.gaps, self.resets = 0, 0, 0
        self.rejected = {reason: 0 for reason in reasons}
        self.lost = {reason: 0 for reason in LOST_REASONS}
        self.saturated = {name: 0 for name in channels}
        self.grid = StampGrid() if grid is None else grid
        self.extra = {}
        self.publishers = []
        self.compute, self.late = Histogram(), Histogram()
        self._handle_sum = self._handle_max = 0.0
        self._lost_at = -math.inf
        self._last = self._snapshot()
        self._loggers = {}
        self._logger_name = node.get_logger().name
        self._pub = node.create_publisher(DiagnosticArray, DIAGNOSTICS, qos('reliable', 10))
        self._timer = node.create_timer(period, self.publish)

    def _snapshot(self):
        return (sum(self.rejected.values()), self.gaps, sum(self.saturated.values()))

    def reject(self, reason, detail=''):
        """Count a dropped message and log it, throttled to one line a second."""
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

    def stamped(self, stamp_ns, now_ns):
        """
        Account for an input message stamped ``stamp_ns``, received at ``now_ns``.

        Counts the samples missing before it (:class:`StampGrid`; a pause of
        the stream counts in ``gaps``) and its lateness; returns the number
        missing.
        """
        gaps = self.grid.gaps
        self.late.add((now_ns - stamp_ns) * 1e-9)
        missing = self.grid.observe(stamp_ns, now_ns - stamp_ns)
        if missing:
            self.count_lost('stamp_step', missing, f'{missing} sample(s) before stamp '
                            f'{stamp_ns * 1e-9:.9f} s')
        self.gaps += self.grid.gaps - gaps
        return missing

    def count_lost(self, reason, count, detail=''):
        """Count ``count`` lost samples for ``reason`` and log it, throttled."""
        self.lost[reason] += count
        self._lost_at = time.monotonic()
        self._log('lost.' + reason).warning(
            f'lost {detail or count} ({reason}) [{sum(self.lost.values())} so far]',
            throttle_duration_sec=1.0)

    def on_message_lost(self, event):
        """Count an rmw ``message_lost`` event (``SubscriptionEventCallbacks``)."""
        if event.total_count_change:
            self.count_lost('middleware', event.total_count_change,
                            f'{event.total_count_change} message(s) in the middleware')

    def record(self, compute_s, handle_s):
        """Record a handled message's compute and whole-callback times (s)."""
        self.handled += 1
        self.compute.add(compute_s)
        self._handle_sum += handle_s
        self._handle_max = max(self._handle_max, handle_s)

    def values(self):
        """Return the reported values as an ordered dict of name -> number."""
        out = collections.OrderedDict(
            handled=self.handled, rejected=sum(self.rejected.values()))
        out.update((f'rejected.{k}', v) for k, v in self.rejected.items())
        out['lost'] = sum(self.lost.values())
        out.update((f'lost.{k}', v) for k, v in self.lost.items())
        out['lost_longest_run'] = self.grid.longest
        out['period_ms'] = 1e-6 * (self.grid.period_ns or 0)
        out['gaps'], out['resets'] = self.gaps, self.resets
        out.update((f'saturated.{k}', v) for k, v in self.saturated.items())
        late, compute = self.late, self.compute
        out.update(late_ms_p50=1e3 * late.percentile(50.0),
                   late_ms_p99=1e3 * late.percentile(99.0), late_ms_max=1e3 * late.max,
                   compute_ms_mean=1e3 * compute.mean, compute_ms_max=1e3 * compute.max,
                   compute_ms_p50=1e3 * compute.percentile(50.0),
                   compute_ms_p99=1e3 * compute.percentile(99.0),
                   handle_ms_mean=1e3 * self._handle_sum / max(self.handled, 1),
                   handle_ms_max=1e3 * self._handle_max)
        out.update((f'subscribers.{pub.topic_name}', pub.get_subscription_count())
                   for pub in self.publishers)
        out.update(self.extra)
        return out

    def publish(self):
        """Publish one ``DiagnosticArray`` with this node's status."""
        now = self._snapshot()
        warn = any(a > b for a, b in zip(now, self._last)) \
            or time.monotonic() - self._lost_at < WARN_WINDOW_S
        self._last = now
        values = self.values()
        status = DiagnosticStatus(
            level=DiagnosticStatus.WARN if warn else DiagnosticStatus.OK,
            name=f'{self.node.get_name()}: messages',
            hardware_id=self.node.get_fully_qualified_name(),
            message=(f'{values["handled"]} handled, {values["rejected"]} rejected, '
                     f'{values["lost"]} lost, {values["gaps"]} gaps'),
            values=[KeyValue(key=k, value=_fmt(v)) for k, v in values.items()])
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.node.get_clock().now().to_msg()
        self._pub.publish(msg)


def _fmt(value):
    if isinstance(value, float):
        return f'{value:.6g}'
    return str(value)
