"""
``preisach-ff load-model NODE FILE`` against a real compensator process.

The command sends a file's model keys in one ``SetParametersAtomically`` request
and reports what the node did; the oracle is the node itself: its parameters read
back with ``GetParameters`` and its swap announcements on ``/compensator/model``,
not the command's own output.  A file it cannot use is refused before anything is
sent (ROS-free).
"""

import json
import os
import subprocess
import sys

from helpers.commands import ros_free
from helpers.compensator import start_compensator
from helpers.parameters import write_params
import numpy as np
from preisach_ff.core import density
import pytest
from rcl_interfaces.srv import GetParameters
from rclpy.parameter import parameter_value_to_python
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String
import yaml


def _model_file(path, **model):
    """Write a parameters file with a compensator section (and one the command ignores)."""
    doc = {'compensator': {'ros__parameters': {'channels': ['actuator'], **model}},
           'plant_simulator': {'ros__parameters': {'mesh': 7}}}
    path.write_text(yaml.safe_dump(doc))
    return str(path)


def _load(ros_env, node, path, *extra):
    """Run the command as a user does (a process of its own); return its outcome."""
    return subprocess.run([sys.executable, '-m', 'preisach_ff.app.cli', 'load-model', node,
                           str(path), '--timeout', '30', *extra], env=ros_env,
                          capture_output=True, text=True, timeout=300)


def _running(harness, names):
    """Return the node's values of ``names`` (GetParameters): what it runs."""
    response = harness.call(GetParameters, '/compensator/get_parameters',
                            GetParameters.Request(names=list(names)))
    values = [parameter_value_to_python(v) for v in response.values]
    return {n: (list(v) if isinstance(v, (list, tuple)) or hasattr(v, 'tolist') else v)
            for n, v in zip(names, values)}


def test_a_file_it_cannot_use_is_refused_before_anything_is_sent(tmp_path):
    """Not YAML, no compensator section, no model key, a bad value: one line, status 2."""
    (tmp_path / 'broken.yaml').write_text('compensator:\n  ros__parameters: [mesh: 40\n')
    (tmp_path / 'other.yaml').write_text(yaml.safe_dump(
        {'recorder': {'ros__parameters': {'output': 'x.mcap'}}}))
    _model_file(tmp_path / 'loop.yaml', gain=100.0)
    _model_file(tmp_path / 'bad.yaml', mesh=0)
    done = ros_free(*[['load-model', '/compensator', tmp_path / name] for name in
                      ('broken.yaml', 'other.yaml', 'loop.yaml', 'bad.yaml', 'nope.yaml')])
    for d, reason in zip(done, [
            'broken.yaml: cannot read parameters: while parsing a flow sequence',
            "no section 'compensator' (it has 'recorder')",
            "section 'compensator' has no model key",
            'compensator.mesh: must be >= 1',
            'nope.yaml: cannot read parameters']):
        assert d.returncode == 2, (d.stdout, d.stderr)
        assert d.stderr.startswith('preisach-ff load-model: ') and reason in d.stderr, d.stderr
        assert 'file.' not in d.stderr, d.stderr
        assert len(d.stderr.splitlines()) == 1, d.stderr
    assert done[0].stderr.startswith(f'preisach-ff load-model: {tmp_path / "broken.yaml"}: ')
    assert 'line 2' in done[0].stderr          # where the YAML breaks


@pytest.mark.ros
def test_load_model_reports_what_the_node_did(harness, ros_process, ros_env, tmp_path):
    """Swapped in (0), refused with the node's reason (1), nothing half set; named keys."""
    np.save(tmp_path / 'new.npy', density.gaussian(40, [0.3, -0.1], [[0.08, 0.02],
                                                                     [0.02, 0.12]]))
    params = write_params(tmp_path / 'p.yaml', shared={'mesh': 30})
    proc, _, _, _ = start_compensator(harness, ros_process, params, tmp_path)
    models = []          # the announcements, transient local: the one at start too
    harness.node.create_subscription(String, '/compensator/model', models.append, QoSProfile(
        depth=100, reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL))
    assert harness.spin_until(lambda: models, 30)
    keys = ('mesh', 'density', 'input_range')
    start = _running(harness, keys)
    assert start['mesh'] == 30

    # a good mesh with a bad density: ros2 param load would print "mesh successful"
    bad = _model_file(tmp_path / 'bad_density.yaml', mesh=40, density='missing.npy')
    done = _load(ros_env, '/compensator', bad)
    assert done.returncode == 1, (done.stdout, done.stderr)
    assert 'refused the model, nothing changed' in done.stdout, done.stdout
    assert 'density' in done.stdout.splitlines()[-1], done.stdout
    assert _running(harness, keys) == start      # the mesh too: one request, all or none

    # a reversed input range: the reason names input_range, the key of the file
    reversed_range = _model_file(tmp_path / 'range.yaml', input_range=[1.0, -1.0])
    done = _load(ros_env, 'compensator', reversed_range)
    assert done.returncode == 1, (done.stdout, done.stderr)
    assert 'compensator.input_range: needs min < max (got [1.0, -1.0])' in done.stdout, \
        done.stdout
    assert 'u_range' not in done.stdout and _running(harness, keys) == start

    # the good file, density relative to it: swapped in, announced, read back
    good = _model_file(tmp_path / 'identified.yaml', mesh=40, density='new.npy',
                       input_range=[-1.5, 1.5])
    done = _load(ros_env, '/compensator', good)
    assert done.returncode == 0, (done.stdout, done.stderr)
    assert done.stdout.splitlines()[0] == 'not sent (not model keys): channels'
    assert '/compensator swapped in the model' in done.stdout and 'swap 1' in done.stdout
    assert _running(harness, keys) == {'mesh': 40, 'density': str(tmp_path / 'new.npy'),
                                       'input_range': [-1.5, 1.5]}
    assert harness.spin_until(lambda: json.loads(models[-1].data)['swaps'] == 1, 30)
    announced = json.loads(models[-1].data)['channels']['actuator']
    assert announced['mesh'] == 40 and announced['density'] == str(tmp_path / 'new.npy')
    assert announced['digest'][:12] in done.stdout

    # the same again: nothing to swap, still status 0
    done = _load(ros_env, '/compensator', good)
    assert done.returncode == 0 and 'it already ran it: nothing to swap' in done.stdout, \
        done.stdout
    log = (tmp_path / 'compensator.log').read_text()
    assert 'u_range' not in log and 'Traceback' not in log, log
    assert proc.poll() is None


@pytest.mark.ros
def test_no_node_is_status_1(ros_env, tmp_path):
    good = _model_file(tmp_path / 'identified.yaml', mesh=40)
    done = subprocess.run([sys.executable, '-m', 'preisach_ff.app.cli', 'load-model',
                           '/nobody', good, '--timeout', '2'], env=ros_env,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 1 and 'no node /nobody answers' in done.stderr, done.stderr
    assert os.path.exists(good)
