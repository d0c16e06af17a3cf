"""The package's Python face: lazy exports, doctest examples, a cheap ROS-free import."""

import doctest
import json
import re
import subprocess
import sys

import preisach_ff
import pytest

HEAVY = ('rclpy', 'numba', 'llvmlite', 'scipy', 'matplotlib')


def test_import_loads_neither_ros_nor_numba():
    code = ('import json, sys; import preisach_ff; dir(preisach_ff); '
            'print(json.dumps(sorted(sys.modules)))')
    proc = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          timeout=60, check=True)
    modules = json.loads(proc.stdout.splitlines()[-1])
    loaded = [m for m in modules if m.split('.')[0] in HEAVY]
    assert loaded == []
    assert [m for m in modules if m.startswith('preisach_ff')] == ['preisach_ff']


def test_exports_are_the_defining_modules_objects():
    from preisach_ff.core import compensator, density, identification, plant, preisach
    from preisach_ff.experiment import params_file, simulation
    from preisach_ff.io import recording
    assert preisach_ff.PreisachModel is preisach.PreisachModel
    assert preisach_ff.density is density
    assert preisach_ff.Compensator is compensator.Compensator
    assert preisach_ff.CompensatorBank is compensator.CompensatorBank
    assert preisach_ff.Plant is plant.Plant
    assert preisach_ff.identify is identification.identify
    assert preisach_ff.load_config is params_file.load_config
    assert preisach_ff.simulate is simulation.simulate
    assert preisach_ff.read_run is recording.read_run
    assert preisach_ff.write_run is recording.write_run
    assert set(preisach_ff.__all__) <= set(dir(preisach_ff))
    with pytest.raises(AttributeError, match='no attribute'):
        preisach_ff.no_such_name


def test_every_exported_name_has_an_example():
    examples = doctest.DocTestParser().get_examples(preisach_ff.__doc__)
    used = {name for ex in examples for name in re.findall(r'\bpf\.(\w+)', ex.source)}
    assert sorted(set(preisach_ff.__all__) - used) == []


def test_doctests_pass():
    report = []
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS)
    for test in doctest.DocTestFinder().find(preisach_ff):
        runner.run(test, out=report.append)
    assert runner.tries >= len(preisach_ff.__all__)
    assert runner.failures == 0, ''.join(report)
