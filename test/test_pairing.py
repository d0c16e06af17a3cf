"""
The one pairing policy and the loss accounting (``experiment.pairing``), without processes.

The expected pairs and counts are written out by hand for small streams.
"""

import numpy as np
from preisach_ff.experiment import pairing
from preisach_ff.experiment.pairing import StampGrid
import pytest

MS = 1_000_000


def test_stamp_grid_counts_missing_samples_exactly():
    grid = StampGrid(timeout_ns=100 * MS)
    dropped = {3, 10, 20, 21, 22, 40}
    # Missing samples while the period is still being learned are counted once it is.
    missing = [grid.observe(k * MS) for k in range(60) if k not in dropped]
    assert (sum(missing), grid.lost, grid.longest, grid.period_ns) == (6, 6, 3, MS)
    assert grid.observe(59 * MS) == 0 and grid.observe(58 * MS) == 0  # not after: ignored
    assert grid.observe(600 * MS) == 0 and grid.gaps == 1             # a pause: a gap
    assert grid.observe(1200 * MS, late_ns=200 * MS) == 599           # queued, then dropped
    assert (grid.lost, grid.longest, grid.gaps) == (605, 599, 1)


def test_stamp_grid_with_a_set_period():
    grid = StampGrid(period_ns=2 * MS)
    assert [grid.observe(t * MS) for t in (0, 2, 4, 10)] == [0, 0, 0, 2]
    assert grid.event == 'lost' and (grid.lost, grid.off_grid) == (2, 0)


def test_stamps_off_the_grid_say_nothing_is_missing():
    """
    ``ros2 topic pub -r 10000 ... stamp: now``: stamps at irregular times lose nothing.

    Steps drawn between 0.3 and 3 periods: the old rule (a step over 1.5 periods
    misses samples) counted each long one as lost; none was.  Each long step is
    counted as off the grid instead -- the oracle counts them from the steps.
    """
    rng = np.random.default_rng(7)
    steps = (rng.uniform(0.3, 3.0, 2000) * MS).astype(np.int64)
    stamps = 10**15 + np.cumsum(steps)
    for period in (MS, 0):                      # set, and learned from the stream
        grid = StampGrid(period_ns=period, timeout_ns=100 * MS)
        events = []
        for stamp in stamps:
            grid.observe(int(stamp))
            events.append(grid.event)
        learned = grid.period_ns
        long_steps = int(np.sum(np.diff(stamps) > 1.5 * learned))
        assert grid.lost == 0 and grid.gaps == 0, period
        assert grid.off_grid == long_steps > 100, period
        assert events.count('off_grid') <= long_steps    # (learning: the last one's)
        assert 'lost' not in events


def test_a_stream_back_on_the_grid_counts_again():
    """After a step off the grid, REGULAR steps on it before a long one counts as lost."""
    grid = StampGrid(period_ns=MS)
    t = [0, 1, 2, 3, 4, 6]                       # 6: one missing, on the grid: lost
    t += [6.5]                                   # off the grid: the run of steps ends
    t += [6.5 + k for k in range(1, StampGrid.REGULAR + 1)]
    t += [t[-1] + 3]                             # on the grid again, 16 steps: 2 missing
    missing = [grid.observe(int(v * MS)) for v in t]
    assert sum(missing) == 3 and (grid.lost, grid.off_grid) == (3, 0)   # 6.5 is short
    grid.observe(int((t[-1] + 2.5) * MS))        # a long step off the grid
    assert grid.event == 'off_grid' and (grid.lost, grid.off_grid) == (3, 1)
    grid.observe(int((t[-1] + 4.5) * MS))        # on the grid, but right after: not counted
    assert grid.event == 'off_grid' and (grid.lost, grid.off_grid) == (3, 2)


def test_jitter_within_the_tolerance_still_counts_every_loss():
    """A driver stamping on its 1 kHz timer with 1 % jitter: drops counted exactly."""
    rng = np.random.default_rng(3)
    k = np.arange(5000)
    dropped = rng.choice(np.arange(100, 5000), 60, replace=False)
    kept = np.setdiff1d(k, dropped)
    stamps = kept * MS + (rng.uniform(-0.01, 0.01, kept.size) * MS).astype(np.int64)
    grid = StampGrid(period_ns=MS, timeout_ns=100 * MS)
    missing = sum(grid.observe(int(s)) for s in stamps)
    assert missing == grid.lost == 60 and grid.off_grid == 0


def test_a_queue_that_overflowed_is_lost_not_a_gap():
    """A long step whose sample arrived late: the node's queue dropped the ones between."""
    grid = StampGrid(period_ns=MS, timeout_ns=10 * MS)
    for k in range(20):
        grid.observe(k * MS)
    assert grid.observe(70 * MS, late_ns=500 * MS) == 50 and grid.event == 'lost'
    assert grid.gaps == 0
    assert grid.observe(200 * MS) == 0 and grid.event == 'gap' and grid.gaps == 1


def test_stamp_grid_does_not_count_rejected_samples_as_missing():
    """Samples received but rejected between two stamps are not holes (``between``)."""
    grid = StampGrid(timeout_ns=100 * MS)
    # learning: two rejected at 5 and 6 ms, one never sent at 30 ms
    missing = [grid.observe(k * MS, between=2 if k == 7 else 0)
               for k in range(40) if k not in (5, 6, 30)]
    assert (sum(missing), grid.lost, grid.longest) == (1, 1, 1)
    assert grid.observe(43 * MS, between=1) == 2 and grid.lost == 3   # 40-42: one rejected
    assert grid.observe(45 * MS, between=5) == 0 and grid.lost == 3   # never below 0


def test_outputs_without_the_reference_stamp_pair_by_order():
    refs = [(1000 * k, ['a'], [0.1 * k]) for k in range(10)]
    states = [(1000 * k, ['a/command', 'a/model_output', 'a/error'], [k, k, 0.0])
              for k in range(10) if k != 4]
    # a plant stamping the receive time: no output stamp matches a reference
    outputs = [(1000 * k + 7, ['a'], [float(k)]) for k in range(10) if k not in (4, 6)]
    paired = pairing.pair(refs, states, outputs, ['a'])
    assert paired.losses.missing_commands == 1 and paired.losses.missing_outputs == 1
    assert paired.losses.order_paired == 8 and paired.losses.longest_miss_run == 1
    # the k-th answered reference takes the k-th output: the lost one shows at the end
    assert paired.y[:, 0].tolist() == [0, 1, 2, 3, 5, 7, 8, 9]
    assert paired.stamps_ns.tolist() == [0, 1000, 2000, 3000, 5000, 6000, 7000, 8000]
    # a pause longer than gap_ns is not a loss; a shorter hole is
    stamps = [0, 1000, 2000, 3000, 11000, 12000, 14000, 15000]
    refs = [(k, ['a'], [0.0]) for k in stamps]
    states = [(k, ['a/command', 'a/model_output', 'a/error'], [0.0] * 3) for k in stamps]
    outputs = [(k, ['a'], [0.0]) for k in stamps]
    paired = pairing.pair(refs, states, outputs, ['a'], gap_ns=5000)
    assert paired.losses.missing_references == 1 and paired.losses.longest_miss_run == 1
    assert paired.losses.order_paired == 0 and paired.stamps_ns.tolist() == stamps
    assert pairing.pair(refs, states, outputs, ['a']).losses.missing_references == 8


@pytest.mark.parametrize('stamps, outputs, samples, answers, by', [
    ([10, 20, None, 30], [20, 20, 10, None, 40], [0, 1], [2, 0], 'stamp'),  # first of a stamp
    ([10, 20], [None, 11, 21], [0, 1], [0, 1], 'order'),                   # none matches
    ([None, None, None], [None, None], [0, 1], [0, 1], 'order'),           # the shorter
])
def test_match_by_stamp_else_by_order(stamps, outputs, samples, answers, by):
    found = pairing.match(stamps, outputs)
    assert (found.samples.tolist(), found.outputs.tolist(), found.by) == (samples, answers, by)
    assert found.order_paired == (len(samples) if by == 'order' else 0)
