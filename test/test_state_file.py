"""State files (atomic JSON) and the stamp-grid loss accounting, without processes."""

import json
import math

from preisach_ff.experiment import build, schema
from preisach_ff.io import state_file
from preisach_ff.experiment.contract import StampGrid
import pytest

MS = 1_000_000


def test_write_read_round_trip_leaves_no_temporary(tmp_path):
    path = tmp_path / 'deep' / 'state.json'
    values = schema.validate('compensator', {'mesh': 20})
    bank = build.build_bank(values)
    bank.update(0.0, {'actuator': 0.0})
    bank.update(1e-3, {'actuator': 0.7})
    state_file.write(path, 'compensator', {'bank': bank.snapshot()})
    state_file.write(path, 'compensator', {'bank': bank.snapshot(), 'n': 2})  # replaced
    assert sorted(p.name for p in path.parent.iterdir()) == ['state.json']
    doc = state_file.read(path, 'compensator')
    assert doc['n'] == 2 and doc['format'] == state_file.FORMAT
    fresh = build.build_bank(values)
    fresh.restore(doc['bank'])
    assert fresh.channels['actuator'].command == bank.channels['actuator'].command
    assert state_file.read(tmp_path / 'missing.json', 'compensator') is None


@pytest.mark.parametrize('content,reason', [
    ('{"format": 1, "node": "compe', 'cannot read'),
    ('[1, 2]', 'not a state file'),
    ('{"format": 2, "node": "compensator"}', 'not a state file'),
    ('{"format": 1, "node": "plant_simulator"}', "holds the state of 'plant_simulator'"),
])
def test_read_refuses_with_the_reason(tmp_path, content, reason):
    path = tmp_path / 'state.json'
    path.write_text(content)
    with pytest.raises(ValueError, match=reason):
        state_file.read(path, 'compensator')


def test_write_refuses_non_finite_and_keeps_the_old_file(tmp_path):
    path = tmp_path / 'state.json'
    state_file.write(path, 'plant_simulator', {'x': 1.0})
    with pytest.raises(ValueError):
        state_file.write(path, 'plant_simulator', {'x': math.nan})
    assert json.loads(path.read_text())['x'] == 1.0
    assert [p.name for p in tmp_path.iterdir()] == ['state.json']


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
    assert [grid.observe(t * MS) for t in (0, 2, 3, 5, 11)] == [0, 0, 0, 0, 2]


def test_stamp_grid_does_not_count_rejected_samples_as_missing():
    """Samples received but rejected between two stamps are not holes (``between``)."""
    grid = StampGrid(timeout_ns=100 * MS)
    # learning: two rejected at 5 and 6 ms, one never sent at 30 ms
    missing = [grid.observe(k * MS, between=2 if k == 7 else 0)
               for k in range(40) if k not in (5, 6, 30)]
    assert (sum(missing), grid.lost, grid.longest) == (1, 1, 1)
    assert grid.observe(43 * MS, between=1) == 2 and grid.lost == 3   # 40-42: one rejected
    assert grid.observe(45 * MS, between=5) == 0 and grid.lost == 3   # never below 0
