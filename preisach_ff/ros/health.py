"""
Message counters of a node, published as ``diagnostic_msgs/DiagnosticArray``.

:class:`Health` keeps the per-message counters (handled, rejected by reason,
gaps, saturation, compute time) and publishes them on ``/diagnostics`` at 1 Hz.
"""

import collections
import math

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
import numpy as np
import rclpy.logging

from ..experiment.contract import DIAGNOSTICS
from .runtime import qos

__all__ = ['Health']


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

    Notes
    -----
    The status reports ``handled``, ``rejected`` and ``rejected.<reason>``,
    ``gaps``, ``resets``, ``saturated.<channel>`` (messages with the command at
    a limit), ``compute_ms_mean``/``_max`` (since start) and
    ``compute_ms_p50``/``_p99`` (since start, from a histogram with
    :data:`BINS_PER_DECADE` logarithmic bins, i.e. within 3 %),
    ``handle_ms_mean``/``_max`` (whole callback), ``subscribers.<topic>`` (matched
    subscriptions of each publisher in :attr:`publishers`), plus any ``extra``
    values.
    The level is WARN while messages were rejected, a gap occurred or a channel
    saturated since the previous report, else OK.

    """

    #: Logarithmic histogram bins per decade of compute time (from 100 ns).
    BINS_PER_DECADE = 40
    _BIN_LOW_S = 1e-7
    _BINS = 9 * BINS_PER_DECADE

    def __init__(self, node, reasons, channels=(), period=1.0):
        self.node = node
        self.handled, self.gaps, self.resets = 0, 0, 0
        self.rejected = {reason: 0 for reason in reasons}
        self.saturated = {name: 0 for name in channels}
        self.extra = {}
        self.publishers = []
        self._histogram = np.zeros(self._BINS + 1, dtype=np.int64)
        self._count = 0
        self._compute_sum = self._compute_max = 0.0
        self._handle_sum = self._handle_max = 0.0
        self._last = self._snapshot()
        self._loggers = {}
        self._logger_name = node.get_logger().name
        self._pub = node.create_publisher(DiagnosticArray, DIAGNOSTICS, qos('reliable', 10))
        self._timer = node.create_timer(period, self.publish)

    def _snapshot(self):
        return (sum(self.rejected.values()), self.gaps, sum(self.saturated.values()))

    def reject(self, reason, detail=''):
        """Count a dropped message and log it, throttled per reason to one line a second."""
        self.rejected[reason] = self.rejected.get(reason, 0) + 1
        logger = self._loggers.get(reason)
        if logger is None:
            logger = self._loggers[reason] = rclpy.logging.get_logger(self._logger_name)
        logger.warning(f'dropped message ({reason}): {detail} [{self.rejected[reason]} so far]',
                       throttle_duration_sec=1.0)

    def record(self, compute_s, handle_s):
        """Record a handled message's compute and whole-callback times (s)."""
        self.handled += 1
        k = int(math.log10(max(compute_s, self._BIN_LOW_S) / self._BIN_LOW_S)
                * self.BINS_PER_DECADE)
        self._histogram[min(k, self._BINS)] += 1
        self._count += 1
        self._compute_sum += compute_s
        self._compute_max = max(self._compute_max, compute_s)
        self._handle_sum += handle_s
        self._handle_max = max(self._handle_max, handle_s)

    def percentile(self, q):
        """Return a compute-time percentile ``q`` (%, in s): the centre of its histogram bin."""
        if not self._count:
            return 0.0
        k = int(np.searchsorted(np.cumsum(self._histogram), q / 100.0 * self._count))
        return min(self._BIN_LOW_S * 10.0 ** ((k + 0.5) / self.BINS_PER_DECADE),
                   self._compute_max)

    def values(self):
        """Return the reported values as an ordered dict of name -> number."""
        n = max(self._count, 1)
        p50, p99 = self.percentile(50.0), self.percentile(99.0)
        out = collections.OrderedDict(
            handled=self.handled, rejected=sum(self.rejected.values()))
        out.update((f'rejected.{k}', v) for k, v in self.rejected.items())
        out['gaps'], out['resets'] = self.gaps, self.resets
        out.update((f'saturated.{k}', v) for k, v in self.saturated.items())
        out.update(compute_ms_mean=1e3 * self._compute_sum / n,
                   compute_ms_max=1e3 * self._compute_max,
                   compute_ms_p50=1e3 * float(p50), compute_ms_p99=1e3 * float(p99),
                   handle_ms_mean=1e3 * self._handle_sum / n,
                   handle_ms_max=1e3 * self._handle_max)
        out.update((f'subscribers.{pub.topic_name}', pub.get_subscription_count())
                   for pub in self.publishers)
        out.update(self.extra)
        return out

    def publish(self):
        """Publish one ``DiagnosticArray`` with this node's status."""
        now = self._snapshot()
        warn = any(a > b for a, b in zip(now, self._last))
        self._last = now
        values = self.values()
        status = DiagnosticStatus(
            level=DiagnosticStatus.WARN if warn else DiagnosticStatus.OK,
            name=f'{self.node.get_name()}: messages',
            hardware_id=self.node.get_fully_qualified_name(),
            message=(f'{values["handled"]} handled, {values["rejected"]} rejected, '
                     f'{values["gaps"]} gaps'),
            values=[KeyValue(key=k, value=_fmt(v)) for k, v in values.items()])
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.node.get_clock().now().to_msg()
        self._pub.publish(msg)


def _fmt(value):
    if isinstance(value, float):
        return f'{value:.6g}'
    return str(value)
