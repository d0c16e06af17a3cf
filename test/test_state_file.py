"""State files (atomic JSON), without processes."""

import json
import math

from preisach_ff.experiment import build, schema
from preisach_ff.io import state_file
import pytest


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
