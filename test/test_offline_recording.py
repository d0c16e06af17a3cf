"""
``preisach-ff simulate``'s recording without ROS, read back by an independent reader.

``simulate`` runs in a process where rclpy and every message package are blocked;
its ``run.mcap`` is then decoded with ``mcap_ros2`` (not the project's reader) and
checked against the installed ``.msg`` files and the run contract as the nodes
follow it (stamps, the ``stamp_ns=`` command label, the state layout).  The
metrics computed from the decoded messages (``helpers/independent.py``) equal
those ``simulate`` computed from its arrays (its ``metrics.json``), and the
project's reader gives back the decoded values.  Also: the open-loop run and
its overrides (a discrete plant's output steps only where the input crosses a
relay threshold of its mesh), and the ``--figures`` choices.
"""

import json
import os
import shutil
import sys

from helpers import commands, independent
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
import numpy as np
from preisach_ff.app import plots
from preisach_ff.core import density
from preisach_ff.experiment import contract
from preisach_ff.io import recording
from preisach_ff.io.cdr import JointStateCodec
from preisach_ff.io.recording import McapWriter
import pytest
import yaml

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SEPARATOR = '\n' + '=' * 80 + '\n'


def ros_free_cli(*args):
    """Run one ``preisach-ff`` command in a child where ROS cannot be imported."""
    return commands.ros_free(args, cwd=REPO)[0]


def installed_msg(type_name):
    """Return the text of an installed ``.msg`` file (``pkg/Type``), read here directly."""
    package, name = type_name.split('/')
    for prefix in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) + [sys.prefix]:
        path = os.path.join(prefix, 'share', package, 'msg', name + '.msg')
        if prefix and os.path.isfile(path):
            with open(path) as f:
                return f.read()
    raise AssertionError(f'{type_name}.msg is not installed')


#: The dependencies of each recorded type, as the .msg files name them (typed here).
DEPENDENCIES = {
    'sensor_msgs/msg/JointState': {'std_msgs/Header', 'builtin_interfaces/Time'},
    'std_msgs/msg/Float64MultiArray': {'std_msgs/MultiArrayLayout',
                                       'std_msgs/MultiArrayDimension'},
}


def check_schema(schema_record):
    assert schema_record.encoding == 'ros2msg'
    top, *deps = schema_record.data.decode().split(SEPARATOR)
    package, _, name = schema_record.name.split('/')
    assert top.rstrip('\n') == installed_msg(f'{package}/{name}').rstrip('\n')
    names = set()
    for dep in deps:
        head, text = dep.split('\n', 1)
        assert head.startswith('MSG: ')
        names.add(head[5:])
        assert text.rstrip('\n') == installed_msg(head[5:]).rstrip('\n')
    assert names == DEPENDENCIES[schema_record.name]


def decode(path):
    """Return ``{topic: [(log_time, publish_time, message)]}`` and the metadata records."""
    with open(path, 'rb') as f:
        reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        for channel in summary.channels.values():
            assert channel.message_encoding == 'cdr'
            check_schema(summary.schemas[channel.schema_id])
        out = {channel.topic: [] for channel in summary.channels.values()}
        for _, channel, message, decoded in reader.iter_decoded_messages(log_time_order=False):
            out[channel.topic].append((message.log_time, message.publish_time, decoded))
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    return out, metadata


def stamp(msg):
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def multi_config(tmp_path, channels=3, duration=1.0, gains=None):
    """Write a short closed-loop file of ``channels`` channels (gains per channel)."""
    with open(os.path.join(REPO, 'config', 'demo.yaml')) as f:
        doc = yaml.safe_load(f)
    names = [f'c{k}' for k in range(channels)]
    doc['/**']['ros__parameters'].update(channels=names, mesh=30)
    doc['reference_generator']['ros__parameters'].update(duration=duration, start_delay=0.0)
    comp = doc['compensator']['ros__parameters']
    for name, gain in zip(names, gains or []):
        comp[name] = {'gain': float(gain)}
    path = tmp_path / 'multi.yaml'
    path.write_text(yaml.safe_dump(doc))
    return path


def test_simulate_records_without_ros_what_the_nodes_would(tmp_path):
    config = multi_config(tmp_path, gains=(6e3, 3e3, 8e2))     # three different channels
    out = tmp_path / 'run'
    proc = ros_free_cli('simulate', config, '--out', out, '--quiet', '--figures', 'none')
    assert proc.returncode == 0, proc.stderr
    messages, metadata = decode(out / 'run.mcap')
    assert set(messages) == {t.recorded for t in contract.TOPICS.values()}
    assert metadata['preisach_ff']['config_yaml'] == config.read_text()
    names = ['c0', 'c1', 'c2']
    refs, commands, states, outputs = (messages[contract.TOPICS[role].recorded] for role in
                                       ('reference', 'commands', 'state', 'output'))
    count = 1001                                    # 1 s at 1 kHz, both ends
    assert len(refs) == len(commands) == len(states) == len(outputs) == count
    arrays = {name: np.empty((count, 3)) for name in ('r', 'u', 'y_model', 'y')}
    for k in range(count):
        ns = k * 1_000_000
        (lr, pr, ref), (lc, pc, cmd), (ls, ps, state), (lo, po, out_msg) = (
            refs[k], commands[k], states[k], outputs[k])
        assert {lr, pr, lc, pc, ls, ps, lo, po} == {ns}
        assert stamp(ref) == stamp(state) == stamp(out_msg) == ns
        dim, = cmd.layout.dim
        assert (dim.label, dim.size, dim.stride) == (f'stamp_ns={ns}', 3, 3)
        assert list(ref.name) == list(out_msg.name) == names
        assert list(state.name) == [f'{c}/{f}' for c in names
                                    for f in ('command', 'model_output', 'error')]
        u, y_model, e = (np.array(state.position[j::3]) for j in range(3))
        assert np.array_equal(u, cmd.data) and np.array_equal(e, np.array(ref.position)
                                                              - y_model)
        for name, values in (('r', ref.position), ('u', u), ('y_model', y_model),
                             ('y', out_msg.position)):
            arrays[name][k] = values
    # the recording holds what simulate computed its metrics from ...
    written = json.loads((out / 'metrics.json').read_text())['channels']
    assert [m['channel'] for m in written] == names
    for m in written:
        expected = independent.run_metrics(out / 'run.mcap', channel=m['channel'])
        assert m['samples'] == expected['samples'] == count
        for key in ('max_abs_error', 'rms_error', 'model_max_abs_error', 'model_rms_error'):
            assert m[key] == pytest.approx(expected[key], rel=1e-12, abs=0), key
    assert len({m['max_abs_error'] for m in written}) == 3   # three different channels
    # ... and the project's analysis reads the same run back, complete.
    recorded = recording.read_run(out / 'run.mcap')
    assert recorded.complete and recorded.losses.references == count
    for name, values in arrays.items():
        assert np.array_equal(getattr(recorded, name), values), name


def test_open_loop_run_applies_mode_and_mesh_and_refuses_the_compensator_options(tmp_path):
    with open(os.path.join(REPO, 'config', 'identify_excitation.yaml')) as f:
        doc = yaml.safe_load(f)
    doc['reference_generator']['ros__parameters'].update(duration=1.0)
    doc['plant_simulator']['ros__parameters'].update(noise_std=0.0)
    shutil.copy(os.path.join(REPO, 'config', 'identify_plant.npy'), tmp_path)  # beside it
    config = tmp_path / 'open.yaml'
    config.write_text(yaml.safe_dump(doc))
    refused = (['--gain', '5'], ['--method', 'inverse'], ['--max-step', '1e-5'],
               ['--figures', 'all'])
    made = (('file', []), ('override', ['--mesh', '20', '--mode', 'discrete']))
    # one ROS-free child runs the six commands, one after another
    procs = commands.ros_free(
        *[('simulate', config, '--out', tmp_path / 'refused', *option) for option in refused],
        *[('simulate', config, '--out', tmp_path / name, '--quiet', *option)
          for name, option in made], cwd=REPO)
    for option, proc in zip(refused, procs):
        assert proc.returncode == 2, (option, proc.stderr)
        assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr
        assert option[0] in proc.stderr and 'publish_as: command' in proc.stderr
    assert not (tmp_path / 'refused').exists()

    runs = {}
    for (name, _), proc in zip(made, procs[len(refused):]):
        assert proc.returncode == 0, proc.stderr
        runs[name] = decode(tmp_path / name / 'run.mcap')
    messages, metadata = runs['override']
    assert set(messages) == {'/commands', '/output'}
    info = json.loads(metadata['preisach_ff']['info'])
    assert (info['mesh'], info['mode']) == (20, 'discrete')
    assert len(messages['/commands']) == len(messages['/output']) == 1001
    u, y = {}, {}
    for name, (recorded, _) in runs.items():
        pairs = list(zip(recorded['/commands'], recorded['/output']))
        for k, ((lc, _, cmd), (lo, _, out_msg)) in enumerate(pairs):
            ns = k * 1_000_000
            assert lc == lo == stamp(out_msg) == ns
            assert cmd.layout.dim[0].label == f'stamp_ns={ns}'
            assert list(out_msg.name) == ['actuator']
        u[name] = np.array([cmd.data[0] for _, _, cmd in recorded['/commands']])
        y[name] = np.array([out_msg.position[0] for _, _, out_msg in recorded['/output']])
    assert np.array_equal(u['file'], u['override'])       # the same signal drives both
    assert not np.array_equal(y['file'], y['override'])   # the overrides changed the plant
    # a discrete plant of mesh 20 on input_range [-1, 1]: its output steps only where the
    # input crosses one of the 20 relay thresholds, the cell centres
    edges = density.edges(20)
    edges = (edges[:-1] + edges[1:]) / 2

    def crossing(u, y):
        """Whether each step of ``y`` has an edge between the inputs before and at it."""
        steps = np.flatnonzero(np.diff(y) != 0) + 1
        lo, hi = np.minimum(u[steps - 1], u[steps]), np.maximum(u[steps - 1], u[steps])
        return [bool(np.any((edges >= a - 1e-12) & (edges <= b + 1e-12)))
                for a, b in zip(lo, hi)]
    assert crossing(u['override'], y['override']) and all(crossing(u['override'],
                                                                   y['override']))
    assert not all(crossing(u['file'], y['file']))       # the continuous plant of the file


def pngs(directory):
    return sorted(os.path.relpath(os.path.join(root, name), directory)
                  for root, _, files in os.walk(directory) for name in files
                  if name.endswith('.png'))


@pytest.mark.slow
def test_figures_default_to_a_summary_for_many_channels(tmp_path):
    gains = [6000, 3000, 800, 5000, 300]              # c4, then c2, then c1 track worst
    config = multi_config(tmp_path, channels=5, gains=gains)
    choices = (None, 'all', 'none')
    # one ROS-free child: the three simulate runs, then analyze of the last one's recording
    procs = commands.ros_free(
        *[('simulate', config, '--out', tmp_path / f'figures_{choice}', '--quiet',
           *(['--figures', choice] if choice else [])) for choice in choices],
        ('analyze', tmp_path / 'figures_none' / 'run.mcap', '--out', tmp_path / 'analysis'),
        cwd=REPO)
    for proc in procs:
        assert proc.returncode == 0, proc.stderr
    runs = {choice: pngs(tmp_path / f'figures_{choice}') for choice in choices}
    per_channel = ['error_vs_frequency.png', 'loops.png', 'time_series.png']
    assert runs[None] == ['summary.png']
    assert runs['none'] == []
    assert runs['all'] == sorted(per_channel + ['summary.png'] + [
        os.path.join(f'c{k}', name) for k in range(1, 5) for name in per_channel])
    assert pngs(tmp_path / 'analysis') == ['summary.png']
    # The summary's worst channels are those of the largest max |r - y| in metrics.json.
    result = json.load(open(tmp_path / 'figures_none' / 'metrics.json'))
    ranked = sorted(result['channels'], key=lambda m: -m['max_abs_error'])
    assert [m['channel'] for m in ranked[:3]] == ['c4', 'c2', 'c1']
    run = recording.read_run(tmp_path / 'figures_none' / 'run.mcap')
    _, worst = plots.plot_summary(str(tmp_path / 'summary.png'), run,
                                  result['channels'])
    assert worst == ['c4', 'c2', 'c1']


def test_messages_in_another_name_order_are_read_by_name(tmp_path):
    """The reader reads a run's messages in place while the names repeat; others by name."""
    out, config = tmp_path / 'run', multi_config(tmp_path, 3, 0.2, (6e3, 3e3, 8e2))
    proc = ros_free_cli('simulate', config, '--out', out, '--quiet', '--figures', 'none')
    assert proc.returncode == 0, proc.stderr
    names = ['c0', 'c1', 'c2']
    same, turned = JointStateCodec(names), JointStateCodec(names[::-1])
    changed = tmp_path / 'turned.mcap'
    with open(out / 'run.mcap', 'rb') as f, McapWriter(changed) as recorder:
        reader = make_reader(f)
        for topic in reader.get_summary().channels.values():
            recorder.add_channel(topic.topic, reader.get_summary().schemas[
                topic.schema_id].name)
        for _, channel, message in reader.iter_messages(log_time_order=True):
            data = message.data
            if channel.topic == '/output' and message.log_time // 1_000_000 in (5, 6, 50):
                stamp_ns, y = same.decode(data)
                data = turned.encode(stamp_ns, y[::-1])       # c2, c1, c0
            recorder.write(channel.topic, data, message.log_time, message.publish_time)
    want = recording.read_run(out / 'run.mcap')
    got = recording.read_run(changed)
    assert want.channels == got.channels == names
    for name in ('r', 'u', 'y_model', 'y'):
        assert np.array_equal(getattr(got, name), getattr(want, name))
    # the original decoded independently: the outputs, by name
    messages, _ = decode(out / 'run.mcap')
    y = np.array([list(msg.position) for _, _, msg in messages['/output']])
    assert np.array_equal(got.y, y)
