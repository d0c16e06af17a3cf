"""
A loop split over processes starts connected: the generator's ``wait_for`` (issue 26).

The rule (:func:`~preisach_ff.ros.reference_generator_node.link_state`) on plain
data; the launch settings; then real processes over DDS: a plant simulator started
late loses no command, a loop that never connects gives up after ``wait_timeout``
with one clear line, and the compensator and the plant say in ``/diagnostics`` when
their outputs have no subscriber.  Nothing asserts timing: waits poll with
generous timeouts, the assertions count.
"""

import os

from diagnostic_msgs.msg import DiagnosticStatus
from helpers.independent import decode_run
from helpers.ros_harness import Harness, node_argv, REPO_ROOT
from preisach_ff.app import launch_support, processes
from preisach_ff.experiment import schema
from preisach_ff.ros.reference_generator_node import EXIT_NOT_CONNECTED, link_state
import pytest
from sensor_msgs.msg import JointState
import yaml

DEMO = os.path.join(REPO_ROOT, 'config', 'demo.yaml')
COMP, PLANT, REC = '/compensator', '/plant_simulator', '/recorder'
LOOP = ['/reference', '/commands', '/compensator/state', '/output']


# ----------------------------------------------------------------------- the rule
def test_a_link_needs_both_ends_matched_as_they_report():
    both = {COMP: {'subscribers./commands': '1'}, PLANT: {'publishers./commands': '1'}}
    assert link_state('/commands', [COMP], [PLANT], both, {COMP, PLANT}) is None
    # the graph lists both, the writer matched, the reader not yet: not connected
    one_sided = dict(both, **{PLANT: {'publishers./commands': '0'}})
    assert link_state('/commands', [COMP], [PLANT], one_sided, {COMP, PLANT}) == \
        '/plant_simulator matched 0 of 1 publisher(s)'
    # a subscriber more on the graph than the publisher has matched
    assert link_state('/commands', [COMP], [PLANT, REC], both, {COMP, PLANT}) == \
        '/compensator matched 1 of 2 subscriber(s)'
    assert link_state('/commands', [], [PLANT], both, {PLANT}) == 'no publisher on the graph'
    assert link_state('/commands', [COMP], [], both, {COMP}) == 'no subscriber on the graph'
    # a node that publishes /diagnostics is awaited; one that does not is judged by its peers
    assert link_state('/commands', [COMP], [PLANT], {COMP: both[COMP]}, {COMP, PLANT}) == \
        'no report from /plant_simulator yet'
    assert link_state('/commands', [COMP], ['/driver'], both, {COMP, PLANT}) is None
    # the graph alone proves nothing
    assert link_state('/commands', ['/a'], ['/b'], {}, ()) == \
        'no endpoint reports its matched peers (/a, /b)'
    # a recorder that has not subscribed yet reports 0 without a graph endpoint
    waiting = {PLANT: {'subscribers./output': '0'}, REC: {'publishers./output': '0'}}
    assert link_state('/output', [PLANT], ['/viewer'], waiting, {PLANT, REC}) == \
        '/plant_simulator matched 0 of 1 subscriber(s)'
    waiting[PLANT]['subscribers./output'] = '1'
    assert link_state('/output', [PLANT], ['/viewer'], waiting, {PLANT, REC}) == \
        '/recorder matched 0 of 1 publisher(s)'


def test_wait_parameters_are_validated_with_a_reason():
    values = schema.validate('reference_generator', {'wait_for': ['/commands', 'output']})
    assert values['wait_for'] == ['/commands', 'output'] and values['wait_timeout'] == 30.0
    assert schema.validate('reference_generator', {})['wait_for'] == ['']
    for bad, why in ((['/commands', '/out put'], "not a topic name: '/out put'"),
                     (['//commands'], "not a topic name: '//commands'"),
                     (['/commands/'], "not a topic name: '/commands/'"),
                     ([7], 'expected a string')):
        with pytest.raises(schema.ConfigError, match=why):
            schema.validate('reference_generator', {'wait_for': bad})
    for bad in (0.0, 1e6):
        with pytest.raises(schema.ConfigError, match='reference_generator.wait_timeout: must'):
            schema.validate('reference_generator', {'wait_timeout': bad})


def test_the_launch_files_wait_for_the_whole_loop(tmp_path):
    def generator_files(files):
        found = [yaml.safe_load(open(p)).get('reference_generator', {})
                 for p in files[1:]]
        return [section['ros__parameters'] for section in found if section]
    checked = launch_support.check_closed_loop(DEMO, 'true', str(tmp_path))
    assert generator_files(launch_support.bench_parameters(checked)) == [{'wait_for': LOOP}]
    checked = launch_support.check_closed_loop(DEMO, 'false', str(tmp_path))
    assert generator_files(launch_support.bench_parameters(checked)) == \
        [{'wait_for': ['/reference', '/commands']}]
    identify = os.path.join(REPO_ROOT, 'config', 'identify_forc.yaml')
    plan = dict(launch_support.identify_plan(identify, 'true', str(tmp_path)))
    assert generator_files(plan['reference_generator']) == \
        [{'wait_for': ['/commands', '/output']}]
    # a file that names its own topics keeps them
    doc = yaml.safe_load(open(DEMO))
    doc['reference_generator']['ros__parameters']['wait_for'] = ['/commands']
    own = tmp_path / 'own.yaml'
    own.write_text(yaml.safe_dump(doc))
    checked = launch_support.check_closed_loop(str(own), 'true', str(tmp_path))
    assert generator_files(launch_support.bench_parameters(checked)) == \
        [{'wait_for': ['/commands']}]


# -------------------------------------------------------------------- processes
def write_params(path, **sections):
    """config/demo.yaml with mesh 30 and the given node sections' changes."""
    with open(DEMO) as f:
        doc = yaml.safe_load(f)
    doc['/**']['ros__parameters']['mesh'] = 30
    for node, values in sections.items():
        doc[node]['ros__parameters'].update(values)
    path.write_text(yaml.safe_dump(doc))
    return path


def log_of(tmp_path, name):
    return (tmp_path / f'{name}.log').read_text()


@pytest.mark.ros
def test_a_late_plant_loses_no_command(ros_env, ros_process, tmp_path):
    """
    The plant starts a second and a half after the rest is up: the run waits for it.

    At 100 Hz a run that started without the plant would lose about 150 of the 201
    commands; the generator waits, so every reference has its output in the
    recording (decoded by an independent reader).
    """
    rate, duration = 100.0, 2.0
    samples = round(rate * duration) + 1
    params = write_params(tmp_path / 'loop.yaml', reference_generator={
        'rate': rate, 'duration': duration, 'f1': 1.0, 'start_delay': 0.0,
        'wait_for': LOOP, 'wait_timeout': 300.0})
    recording = tmp_path / 'run.mcap'
    harness = Harness(ros_env['ROS_DOMAIN_ID'])
    try:
        harness.watch_diagnostics()
        procs = {'recorder': ros_process(
            node_argv('recorder_node', params, '-p', f'output:={recording}'),
            name='recorder')}
        for name in ('compensator', 'reference_generator'):
            procs[name] = ros_process(node_argv(f'{name}_node', params), name=name)
        # the compensator is past its start-up, the recorder and the generator are up
        assert harness.wait_for_nodes({COMP, REC, '/reference_generator'}, 120)
        assert harness.first_report(COMP, lambda d: True, 120) is not None
        assert harness.first_report(REC, lambda d: True, 120) is not None
        harness.spin_for(1.5)         # the plant comes late: not an assertion on time
        assert procs['reference_generator'].poll() is None
        procs['plant'] = ros_process(node_argv('plant_simulator_node', params), name='plant')
        assert harness.spin_until(lambda: procs['reference_generator'].poll() is not None,
                                  180), log_of(tmp_path, 'reference_generator')
        assert procs['reference_generator'].returncode == 0
        report = harness.first_report(REC, lambda d: int(d.get('recorded./output', 0))
                                      + int(d.get('lost./output', 0)) >= samples, 60)
        assert report is not None, log_of(tmp_path, 'recorder')
        plant = harness.first_report(PLANT, lambda d: int(d['handled']) >= samples, 30)
    finally:
        harness.close()
    assert processes.stop(procs['recorder']) == 0
    generator = log_of(tmp_path, 'reference_generator')
    assert f'reference complete: {samples} samples' in generator
    assert 'waiting for /output: no publisher on the graph' in generator
    assert 'loop connected: ' + ', '.join(LOOP) in generator
    run = decode_run(recording)
    grid = sorted(run['/reference'])
    assert len(grid) == samples
    assert sorted(run['/output']) == grid          # every command reached the plant
    assert sorted(run['/compensator/state']) == grid
    assert (plant['handled'], plant['lost'], plant['rejected']) == (str(samples), '0', '0')
    assert report['lost./output'] == '0'


@pytest.mark.ros
def test_a_loop_that_never_connects_does_not_start(ros_env, ros_process, tmp_path, harness):
    """No plant, no compensator: after wait_timeout one error line, exit 3, nothing sent."""
    params = write_params(tmp_path / 'alone.yaml', reference_generator={
        'start_delay': 0.0, 'wait_for': ['/commands', '/output'], 'wait_timeout': 2.0})
    references = harness.collect(JointState, '/reference')
    proc = ros_process(node_argv('reference_generator_node', params), name='generator')
    assert harness.spin_until(lambda: proc.poll() is not None, 120)
    log = log_of(tmp_path, 'generator')
    assert proc.returncode == EXIT_NOT_CONNECTED == 3, log
    errors = [line for line in log.splitlines() if '[ERROR]' in line]
    assert len(errors) == 1 and errors[0].endswith(
        'not connected after 2 s (wait_timeout): /commands: no publisher on the graph; '
        'the run does not start (exit status 3)'), log
    assert 'waiting for /commands: no publisher on the graph' in log
    assert 'reference complete' not in log and 'publishing to' not in log
    harness.spin_for(0.5)
    assert references == []


@pytest.mark.ros
def test_outputs_without_subscriber_warn(ros_env, ros_process, tmp_path, harness):
    """'commands have no subscriber' (WARN) until one is matched; the plant's output too."""
    params = write_params(tmp_path / 'nodes.yaml')
    harness.watch_diagnostics()
    alone = {}
    for name, node, topic in (('compensator', COMP, '/commands'),
                              ('plant_simulator', PLANT, '/output')):
        ros_process(node_argv(f'{name}_node', params), name=name)
        alone[node] = harness.first_report(node, lambda d: True, 120)
        assert alone[node] is not None
        assert alone[node]['subscribers.' + topic] == '0'
        assert alone[node]['_level'] == DiagnosticStatus.WARN
    # the plant's commands subscription is matched to the compensator's publisher
    assert harness.first_report(COMP, lambda d: d['subscribers./commands'] == '1', 30)
    assert harness.first_report(PLANT, lambda d: d['publishers./commands'] == '1', 30)
    harness.collect(JointState, '/output')
    fresh = harness.fresh_diagnostics(PLANT, 30, lambda d: d['subscribers./output'] == '1')
    assert fresh is not None and fresh['_level'] == DiagnosticStatus.OK
    assert 'subscriber' not in fresh['_message'], fresh
    compensator = harness.fresh_diagnostics(COMP, 30)
    assert compensator['_level'] == DiagnosticStatus.OK, compensator
    assert 'subscriber' not in compensator['_message'], compensator
    for node, phrase in ((COMP, '; commands have no subscriber'),
                         (PLANT, '; output has no subscriber')):
        assert alone[node]['_message'].endswith(phrase), alone[node]
