"""The launch files' checks (preisach_ff.app.launch_support), made before any node starts."""

import os
import sys
import types

from preisach_ff.app import launch_support
from preisach_ff.app.launch_support import LaunchError
import pytest
import yaml

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DEMO = os.path.join(REPO, 'config', 'demo.yaml')


def write_config(tmp_path, **changes):
    """Write config/demo.yaml with ``{node: {key: value}}`` changes; return its path."""
    with open(DEMO) as f:
        doc = yaml.safe_load(f)
    for node, values in changes.items():
        doc.setdefault(node, {'ros__parameters': {}})['ros__parameters'].update(values)
    path = tmp_path / 'params.yaml'
    path.write_text(yaml.safe_dump(doc))
    return str(path)


def test_a_good_config_is_checked_and_returned(tmp_path):
    checked = launch_support.check_closed_loop(DEMO, 'true', str(tmp_path / 'runs'))
    assert checked.config == DEMO and checked.record
    assert checked.params['compensator']['method'] == 'implicit'
    assert checked.output == str(tmp_path / 'runs') and (tmp_path / 'runs').is_dir()
    default = launch_support.check_closed_loop('', 'false', '/proc/nowhere')
    assert default.config.endswith(os.path.join('config', 'demo.yaml'))
    assert default.output == '' and not default.record   # no recorder: output unchecked


@pytest.mark.parametrize('case, reason', [
    ('missing', 'nope.yaml: no such file'),
    ('directory', ': not a file'),
    ('unparsable', 'cannot read parameters'),
    ('schema', 'bad parameter compensator.gain: expected a double'),
    ('unknown', 'bad parameter compensator.gian: unknown parameter'),
    ('unstable', 'bad parameter compensator.max_step:'),
    ('channels', 'plant_simulator.channels: must equal the compensator channels'),
])
def test_a_bad_config_fails_with_the_reason(tmp_path, case, reason):
    path = {
        'missing': lambda: str(tmp_path / 'nope.yaml'),
        'directory': lambda: str(tmp_path),
        'unparsable': lambda: (tmp_path / 'bad.yaml').write_text('a: [1, 2\n') and
        str(tmp_path / 'bad.yaml'),
        'schema': lambda: write_config(tmp_path, compensator={'gain': 1}),
        'unknown': lambda: write_config(tmp_path, compensator={'gian': 1.0}),
        # the schema accepts each value; only the built compensator sees K h A+ >= 2
        'unstable': lambda: write_config(tmp_path, compensator={
            'method': 'explicit', 'gain': 1e6, 'max_step': 1e-3}),
        'channels': lambda: write_config(tmp_path, plant_simulator={'channels': ['other']}),
    }[case]()
    with pytest.raises(LaunchError) as info:
        launch_support.check_closed_loop(path, 'true', str(tmp_path))
    message = str(info.value)
    assert message.startswith(f'config:={path}') and reason in message
    assert len(message.splitlines()) == 1


def test_output_is_a_directory_or_an_mcap_path(tmp_path):
    (tmp_path / 'plain.txt').write_text('x')
    assert launch_support.check_output(str(tmp_path)) == str(tmp_path)
    new = tmp_path / 'new' / 'rec'
    assert launch_support.check_output(str(new)) == str(new) and new.is_dir()
    path = tmp_path / 'deep' / 'run.mcap'
    assert launch_support.check_output(str(path)) == str(path)
    assert path.parent.is_dir() and not path.exists()
    for bad, reason in ((tmp_path / 'plain.txt', 'an existing file that is not .mcap'),
                        (tmp_path / 'rec.db3', 'neither a directory nor a path ending .mcap'),
                        (tmp_path / 'plain.txt' / 'run.mcap', 'cannot create'),
                        ('', 'empty')):
        with pytest.raises(LaunchError, match=reason):
            launch_support.check_output(str(bad))
    assert not (tmp_path / 'rec.db3').exists()
    with pytest.raises(LaunchError, match='record:=maybe: expected true or false'):
        launch_support.check_closed_loop(DEMO, 'maybe')


def test_node_exits_decide_the_launch_status():
    assert launch_support.node_exit('reference_generator', 0, False) == 'reference complete'
    assert launch_support.node_exit('compensator', 0, True) is None
    assert launch_support.node_exit('reference_generator', 0, True) is None
    for name, code, shutting_down, reason in (
            ('recorder', 1, False, 'recorder exited with status 1'),
            ('compensator', 2, False, 'compensator exited with status 2'),
            ('plant_simulator', -15, True, 'plant_simulator exited with status -15'),
            ('compensator', 0, False, 'compensator exited before the reference was complete')):
        with pytest.raises(LaunchError) as info:
            launch_support.node_exit(name, code, shutting_down)
        assert str(info.value) == reason


class _Stub:
    """Stands in for a launch action: keeps its arguments."""

    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


def _stub_launch(monkeypatch, arguments):
    """Install stub ``launch``, ``launch_ros`` modules; configurations come from ``arguments``."""
    class Configuration(_Stub):
        def perform(self, context):
            return arguments[self.args[0]]

    modules = {
        'launch': {'LaunchDescription': _Stub},
        'launch.actions': {name: _Stub for name in (
            'DeclareLaunchArgument', 'EmitEvent', 'OpaqueFunction', 'RegisterEventHandler')},
        'launch.event_handlers': {'OnProcessExit': _Stub},
        'launch.events': {'Shutdown': _Stub},
        'launch.substitutions': {'LaunchConfiguration': Configuration},
        'launch_ros': {}, 'launch_ros.actions': {'Node': _Stub},
    }
    for name, attrs in modules.items():
        module = types.ModuleType(name)
        module.__dict__.update(attrs)
        monkeypatch.setitem(sys.modules, name, module)


def _launch_setup(monkeypatch, launch_file, arguments):
    """Return the launch file's OpaqueFunction body, executed with stub ``launch`` modules."""
    _stub_launch(monkeypatch, arguments)
    share = types.ModuleType('ament_index_python.packages')
    share.get_package_share_directory = lambda package: REPO   # the source tree's config/
    monkeypatch.setitem(sys.modules, 'ament_index_python.packages', share)
    namespace = {'__name__': 'launch_file'}
    path = os.path.join(REPO, 'launch', launch_file)
    with open(path) as f:
        exec(compile(f.read(), path, 'exec'), namespace)
    description = namespace['generate_launch_description']()
    opaque, = [a for a in description.args[0] if 'function' in a.kwargs]
    return lambda: opaque.kwargs['function'](None)


@pytest.mark.parametrize('launch_file, arguments, names, config', [
    ('closed_loop.launch.py', {'record': 'true'}, ['compensator', 'test_bench'], DEMO),
    ('identify.launch.py', {'plant': 'true'}, ['plant_simulator', 'recorder',
                                               'reference_generator'],
     os.path.join(REPO, 'config', 'identify_forc.yaml')),
])
def test_a_launch_file_starts_nothing_on_a_bad_config(monkeypatch, tmp_path, launch_file,
                                                      arguments, names, config):
    arguments = dict(arguments, config=str(tmp_path / 'nope.yaml'), output='.')
    setup = _launch_setup(monkeypatch, launch_file, arguments)
    with pytest.raises(LaunchError, match='no such file'):
        setup()
    arguments.update(config=config, output=str(tmp_path / 'rec'))
    entities = setup()
    nodes = [e for e in entities if 'executable' in e.kwargs]
    assert [n.kwargs['executable'] for n in nodes] == names
    assert nodes[0].kwargs['parameters'][0] == config
    recording = 'recorder' if 'recorder' in names else 'test_bench'   # or the bench's
    parameters = nodes[names.index(recording)].kwargs['parameters']
    if isinstance(parameters[0], dict):
        recorder = parameters[0]
    else:
        with open(parameters[1]) as f:
            recorder = yaml.safe_load(f)['recorder']['ros__parameters']
    assert recorder['output'] == str(tmp_path / 'rec') and recorder['experiment'] == config
    assert (tmp_path / 'rec').is_dir()
    handlers = [e for e in entities if e not in nodes]
    exits = [h.args[0].kwargs for h in handlers]
    assert [e['target_action'] for e in exits] == nodes
    # the recorder dying makes the launch fail; the generator's exit 0 shuts it down
    running = types.SimpleNamespace(is_shutdown=False)
    with pytest.raises(LaunchError, match=f'{recording} exited with status 1'):
        exits[names.index(recording)]['on_exit'](types.SimpleNamespace(returncode=1), running)
    shutdown, = exits[-1]['on_exit'](types.SimpleNamespace(returncode=0), running)
    assert shutdown.kwargs['event'].kwargs == {'reason': 'reference complete'}
