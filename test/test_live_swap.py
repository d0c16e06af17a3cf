"""
A live model swap on a running compensator process, the way ``ros2 param load`` does it.

``ros2 param load`` (``AsyncParameterClient.load_parameter_file``) sends one
``SetParameters`` request with every parameter of the file; the node's
parameter service sets them one at a time.  The harness sends that request in
the middle of a run, built from an ``identified.yaml`` by rclpy's own
``parameter_dict_from_yaml_file`` as ``ros2 param load`` builds it: no command is
missing, the commands equal an offline bank
swapped at the same sample (the independent oracle of what the node did), the
recorder records the swap, a refused request keeps the running model, and the
state file belongs to the swapped-in model across a restart.
"""

import json
import math
import os
import signal
import sys
import time

from helpers.compensator import reference, send, start_compensator, T0_NS
from helpers.parameters import parameter, write_params
from helpers.ros_harness import node_argv
import numpy as np
from preisach_ff.core import density
from preisach_ff.experiment import build, params_file, schema
import pytest
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.parameter import parameter_dict_from_yaml_file
from std_msgs.msg import String

MS = 1_000_000
BLOCK = 300


def _references(first, count):
    t = (first + np.arange(count)) * 1e-3
    r = 0.8 * np.sin(2 * np.pi * 1.5 * t) * (0.7 + 0.3 * np.cos(2.0 * t))
    return [reference(['actuator'], [v], T0_NS + (first + k) * MS) for k, v in enumerate(r)], r


def _offline(values, new_values, r):
    """Return the commands of an offline bank swapped after the first BLOCK samples."""
    bank = build.build_bank(values)
    out = []
    for k, rk in enumerate(r):
        if k == BLOCK:
            bank.swap(build.swapped_models(values, new_values),
                      transfer_time=new_values['swap_time'])
        out.append(bank.update_array(k * 1e-3, [rk])[0])
    return np.array(out)


def _wait_log(path, text, proc, timeout=60.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end and proc.poll() is None:
        if text in path.read_text():
            return True
        time.sleep(0.1)
    return text in path.read_text()


@pytest.mark.ros
def test_swap_mid_run_like_param_load(harness, ros_process, tmp_path):  # noqa: F811
    """A file's model swaps in once, bumplessly, recorded; the state file follows it."""
    np.save(tmp_path / 'new.npy',
            density.gaussian(60, [0.35, -0.05], [[0.08, 0.02], [0.02, 0.12]]))
    np.save(tmp_path / 'bad.npy', np.ones((3, 4)))
    state = tmp_path / 'state.json'
    params = write_params(tmp_path / 'p.yaml', shared={'mesh': 40},
                          compensator={'state_file': str(state), 'state_period': 0.0})
    recording = tmp_path / 'run.mcap'
    recorder = ros_process([sys.executable, '-m', 'preisach_ff.ros.recorder_node',
                            '--ros-args', '-p', f'output:={recording}', '-p',
                            'topics:=[reference, commands, compensator/model]'],
                           name='recorder')
    proc, pub, commands, states = start_compensator(harness, ros_process, params, tmp_path)
    models = harness.collect(String, '/compensator/model')
    assert _wait_log(tmp_path / 'recorder.log', 'recording /compensator/model', recorder)
    assert harness.spin_until(lambda: 'recording /commands' in (
        tmp_path / 'recorder.log').read_text() and 'recording /reference' in (
        tmp_path / 'recorder.log').read_text(), 60)

    first, r1 = _references(0, BLOCK)
    send(harness, pub, first, commands, BLOCK)
    # what `ros2 param load /compensator identified.yaml` sends: one request, every key
    keys = {'channels': ['actuator'], 'density': str(tmp_path / 'new.npy'), 'mesh': 60,
            'mode': 'continuous', 'reversible': [0.05, 0.1], 'input_range': [-1.0, 1.0],
            'output_range': [-1.0, 1.0], 'command_limits': [-1.0, 1.0]}
    identified = tmp_path / 'identified.yaml'
    with open(identified, 'w') as f:
        params_file.dump_file({'compensator': {'ros__parameters': keys}, 'plant_simulator': {
            'ros__parameters': {k: v for k, v in keys.items() if k != 'command_limits'}}}, f)
    # as AsyncParameterClient.load_parameter_file: every section of the file, one request
    request = list(parameter_dict_from_yaml_file(str(identified), False).values())
    reply = harness.call(SetParameters, '/compensator/set_parameters',
                         SetParameters.Request(parameters=request))
    assert [r.successful for r in reply.results] == [True] * len(keys), reply.results
    assert harness.spin_until(lambda: any(json.loads(m.data)['swaps'] == 1 for m in models))
    second, r2 = _references(BLOCK, BLOCK)
    send(harness, pub, second, commands, 2 * BLOCK)

    values = params_file.load_config(params)['compensator']
    new_values = schema.validate('compensator', {**values, **keys})
    live = np.array([c.data[0] for c in commands])
    expected = _offline(values, new_values, np.r_[r1, r2])
    np.testing.assert_allclose(live, expected, rtol=0, atol=1e-12)
    # bumpless: the 100 ms after the swap step no more than the loop did before it, or
    # than the new model alone does over them
    plain = build.build_bank(new_values)
    steps = np.abs(np.diff([plain.update_array(k * 1e-3, [v])[0]
                            for k, v in enumerate(np.r_[r1, r2])]))
    own = np.abs(np.diff(live))
    after = slice(BLOCK - 1, BLOCK + 100)
    assert own[after].max() <= 1.1 * max(own[BLOCK - 101:BLOCK - 1].max(), steps[after].max())
    jump = _offline(values, dict(new_values, swap_time=0.0), np.r_[r1, r2])
    assert np.abs(np.diff(jump))[after].max() > 1.1 * own[BLOCK - 101:BLOCK - 1].max()
    announced = [json.loads(m.data) for m in models]
    swap = next(a for a in announced if a['swaps'] == 1)
    assert swap['since_ns'] == T0_NS + (BLOCK - 1) * MS
    digest = build.swapped_models(values, new_values)['actuator'].digest
    assert swap['channels']['actuator']['digest'] == digest
    diag = harness.fresh_diagnostics(timeout=60.0, check=lambda d: d.get('model_swaps') == '1')
    assert diag is not None and diag['model_digest'] == digest, harness.diagnostics

    # a request with a density that does not load changes nothing (mesh is set back)
    reply = harness.call(SetParameters, '/compensator/set_parameters', SetParameters.Request(
        parameters=[parameter('mesh', 30), parameter('density', str(tmp_path / 'bad.npy'))]))
    assert [r.successful for r in reply.results] == [True, False]
    assert 'density' in reply.results[1].reason
    got = harness.call(GetParameters, '/compensator/get_parameters',
                       GetParameters.Request(names=['mesh', 'density']))
    assert harness.spin_until(lambda: harness.call(
        GetParameters, '/compensator/get_parameters', GetParameters.Request(
            names=['mesh'])).values[0].integer_value == 60)
    got = harness.call(GetParameters, '/compensator/get_parameters',
                       GetParameters.Request(names=['density']))
    assert got.values[0].string_value == str(tmp_path / 'new.npy')
    third, _ = _references(2 * BLOCK, 10)
    send(harness, pub, third, commands, 2 * BLOCK + 10)
    assert max(json.loads(m.data)['swaps'] for m in models) == 1

    os.killpg(proc.pid, signal.SIGTERM)
    assert proc.wait(timeout=60) == 0
    os.killpg(recorder.pid, signal.SIGINT)
    assert recorder.wait(timeout=60) == 0
    doc = json.loads(state.read_text())
    assert doc['models']['actuator']['digest'] == digest

    # the recording (read with mcap_ros2, not the package) shows when the model took over
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    with open(recording, 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        texts = [json.loads(msg.data) for _, _, _, msg in
                 reader.iter_decoded_messages(topics=['/compensator/model'])]
    assert [t['swaps'] for t in texts] == [0, 1]
    assert texts[1]['since_ns'] == T0_NS + (BLOCK - 1) * MS

    # restart: the parameters of the start are refused, the swapped-in model's restore
    again = ros_process(node_argv('compensator_node', params), name='again')
    assert again.wait(timeout=60) == 2
    log = (tmp_path / 'again.log').read_text()
    assert 'belongs to the model' in log and 'new.npy' in log, log
    swapped = write_params(tmp_path / 'q.yaml', shared={'mesh': 40}, compensator={
        **{k: v for k, v in keys.items() if k != 'channels'}, 'state_file': str(state)})
    restored = ros_process(node_argv('compensator_node', swapped), name='restored')
    assert _wait_log(tmp_path / 'restored.log', 'restored the memory', restored), \
        (tmp_path / 'restored.log').read_text()
    assert not math.isnan(doc['bank']['states']['actuator']['u'])


DRIFT = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                     'config', 'drift.yaml')


@pytest.mark.ros
def test_identifier_in_the_bench_swaps_the_drifted_model(ros_env, tmp_path):
    """
    ``preisach-ff demo`` of a short drift run with the identifier: its refits swap in.

    The recording (read with mcap_ros2) holds the compensator's announcements of
    the swaps the identifier asked for; the identifier's report names them and
    its candidate files load.  Samples lost on a loaded machine are not asserted
    here (the demo's own test counts them).
    """
    doc = params_file.merge_files([DRIFT])
    doc['reference_generator']['ros__parameters'].update(duration=40.0)
    doc['plant_simulator']['ros__parameters'].update(change_at=5.0)
    # the live swap path is the subject: a whole core for the refits, so that the refits
    # after the change are not deferred past this short run by the default budget (0.2)
    # and a 10 s window: a candidate's record out of sample must span the window (or
    # half of it after a change), which the default 20 s leaves no time for in 40 s
    doc['online_identifier']['ros__parameters'].update(cpu_budget=1.0, window=10.0)
    config = tmp_path / 'drift.yaml'
    with open(config, 'w') as f:
        params_file.dump_file(doc, f)
    env = dict(ros_env)
    proc = __import__('subprocess').run(
        [sys.executable, '-m', 'preisach_ff.app.cli', 'demo', '--config', str(config),
         '--out', str(tmp_path / 'out'), '--domain-id', env['ROS_DOMAIN_ID']],
        env=env, capture_output=True, text=True, timeout=600)
    recording = tmp_path / 'out' / 'demo.mcap'
    assert recording.exists(), proc.stdout + proc.stderr
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    with open(recording, 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        texts = [json.loads(msg.data) for _, _, _, msg in
                 reader.iter_decoded_messages(topics=['/compensator/model'])]
    report = json.loads((tmp_path / 'out' / 'identifier' / 'report.json').read_text())
    swapped = [r for r in report['refits'] if r['swap']]
    assert swapped, report
    assert [t['swaps'] for t in texts] == list(range(len(texts))) and len(texts) >= 2
    digests = {t['channels']['actuator']['digest'] for t in texts[1:]}
    files = [params_file.load_config(r['files']['yaml'])['compensator'] for r in swapped]
    built = {build.build_bank(values).channels['actuator'].model.digest for values in files}
    assert digests <= built, (digests, built)
    # the refit worker pool is shut down with the node: no queue left to the exit handlers
    log = (tmp_path / 'out' / 'logs' / 'test_bench.log').read_text()
    assert 'refit failed' not in log and 'leaked' not in log, log[-2000:]


@pytest.mark.parametrize('niceness', [19, 0])
def test_identifier_worker_runs_nice(ros_env, tmp_path, niceness):
    """The refit worker process runs at least ``niceness`` nice (the loop's CPU first)."""
    import rclpy
    from rclpy.parameter import Parameter
    from rclpy.signals import SignalHandlerOptions
    from preisach_ff.ros.online_identifier_node import OnlineIdentifierNode
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=int(ros_env['ROS_DOMAIN_ID']),
               signal_handler_options=SignalHandlerOptions.NO)
    try:
        node = OnlineIdentifierNode(context=context, parameter_overrides=[
            Parameter('niceness', value=niceness),
            Parameter('out_dir', value=str(tmp_path / 'identifier'))])
        try:
            worker = node._pool.submit(os.nice, 0).result(timeout=120)
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
    assert worker == max(niceness, os.nice(0))
