"""The launch files' checks (preisach_ff.app.launch_support), made before any node starts."""

import os
import re
import sys
import tempfile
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


# ---------------------------------------------------------------------------- launch files
# No wheel of launch/launch_ros exists here, so the launch files run against strict
# stand-ins of the launch API they use.  Each declares the constructor parameters of the
# ROS 2 Jazzy class it stands for (ros2/launch 3.4 and ros2/launch_ros 0.26, jazzy
# branch) and Python refuses any other; the types the Jazzy constructors check are
# checked too.  The signatures mirrored, with what ``**kwargs`` passes on to:
#   launch.LaunchDescription(initial_entities=None, *, deprecated_reason=None)
#   launch.Action(*, condition=None)
#   launch.actions.DeclareLaunchArgument(name, *, default_value=None, description=None,
#       choices=None, **kwargs -> Action)
#   launch.actions.OpaqueFunction(*, function, args=None, kwargs=None,
#       **left_over_kwargs -> Action)
#   launch.actions.EmitEvent(*, event, **kwargs -> Action)
#   launch.actions.RegisterEventHandler(event_handler, **kwargs -> Action)
#   launch.actions.ExecuteLocal(*, process_description, shell=False, sigterm_timeout=...,
#       sigkill_timeout=..., emulate_tty=False, output='log', output_format=...,
#       cached_output=False, log_cmd=False, on_exit=None, respawn=False,
#       respawn_delay=None, **kwargs -> Action)
#   launch.actions.ExecuteProcess(*, cmd, prefix=None, name=None, cwd=None, env=None,
#       additional_env=None, **kwargs -> ExecuteLocal)
#   launch.event_handler.BaseEventHandler(*, matcher, entities=None, handle_once=False)
#   launch.event_handlers.OnProcessExit(*, target_action=None, on_exit,
#       **kwargs -> BaseEventHandler)
#   launch.event_handlers.OnShutdown(*, on_shutdown, **kwargs -> BaseEventHandler)
#   launch.events.Shutdown(*, reason='reason not given', due_to_sigint=False)
#   launch.substitutions.LaunchConfiguration(variable_name, *, default=None)
#   launch_ros.actions.Node(*, executable, package=None, name=None, namespace=None,
#       exec_name=None, parameters=None, remappings=None, ros_arguments=None,
#       arguments=None, **kwargs -> ExecuteProcess, with name=exec_name)
OUTPUTS = ('screen', 'log', 'both', 'own_log', 'full')


def _require(condition, what):
    if not condition:
        raise TypeError(what)


def _text(value):
    """Whether ``value`` is a substitution type as these launch files use it."""
    return isinstance(value, (str, LaunchConfiguration))


class LaunchDescriptionEntity:
    """``launch.LaunchDescriptionEntity``."""


class Action(LaunchDescriptionEntity):
    """``launch.Action``."""

    def __init__(self, *, condition=None):
        self.condition = condition


class LaunchDescription(LaunchDescriptionEntity):
    """``launch.LaunchDescription``."""

    def __init__(self, initial_entities=None, *, deprecated_reason=None):
        self.entities = list(initial_entities or [])
        for entity in self.entities:
            _require(isinstance(entity, LaunchDescriptionEntity), f'not an entity: {entity!r}')


class LaunchConfiguration:
    """``launch.substitutions.LaunchConfiguration``: the value from the context."""

    def __init__(self, variable_name, *, default=None):
        _require(isinstance(variable_name, str), 'variable_name')
        self.variable_name, self.default = variable_name, default

    def perform(self, context):
        if self.variable_name in context.launch_configurations:
            return context.launch_configurations[self.variable_name]
        _require(self.default is not None, f"launch configuration '{self.variable_name}' "
                 'does not exist')
        return self.default


class DeclareLaunchArgument(Action):
    """``launch.actions.DeclareLaunchArgument``."""

    def __init__(self, name, *, default_value=None, description=None, choices=None,
                 **kwargs):
        super().__init__(**kwargs)
        _require(isinstance(name, str), 'name')
        _require(default_value is None or _text(default_value), 'default_value')
        _require(description is None or isinstance(description, str), 'description')
        self.name, self.default_value, self.description = name, default_value, description


class OpaqueFunction(Action):
    """``launch.actions.OpaqueFunction``: ``function(context, *args, **kwargs)``."""

    def __init__(self, *, function, args=None, kwargs=None, **left_over_kwargs):
        super().__init__(**left_over_kwargs)
        _require(callable(function), 'function')
        self.function, self.args, self.kwargs = function, args or [], kwargs or {}

    def execute(self, context):
        return self.function(context, *self.args, **self.kwargs)


class Event:
    """``launch.Event``."""


class Shutdown(Event):
    """``launch.events.Shutdown``."""

    def __init__(self, *, reason='reason not given', due_to_sigint=False):
        _require(isinstance(reason, str), 'reason')
        self.reason, self.due_to_sigint = reason, due_to_sigint


class EmitEvent(Action):
    """``launch.actions.EmitEvent``."""

    def __init__(self, *, event, **kwargs):
        super().__init__(**kwargs)
        _require(isinstance(event, Event), 'event must be a launch.Event')
        self.event = event


class ExecuteLocal(Action):
    """``launch.actions.ExecuteLocal``."""

    def __init__(self, *, process_description, shell=False, sigterm_timeout=5,
                 sigkill_timeout=5, emulate_tty=False, output='log', output_format='',
                 cached_output=False, log_cmd=False, on_exit=None, respawn=False,
                 respawn_delay=None, **kwargs):
        super().__init__(**kwargs)
        _require(isinstance(output, dict) or output in OUTPUTS, f'output {output!r}')
        self.output = output


class ExecuteProcess(ExecuteLocal):
    """``launch.actions.ExecuteProcess``."""

    def __init__(self, *, cmd, prefix=None, name=None, cwd=None, env=None,
                 additional_env=None, **kwargs):
        super().__init__(process_description=cmd, **kwargs)
        _require(all(_text(part) for part in cmd), f'cmd {cmd!r}')
        self.cmd, self.name = cmd, name


class Node(ExecuteProcess):
    """``launch_ros.actions.Node``."""

    def __init__(self, *, executable, package=None, name=None, namespace=None,
                 exec_name=None, parameters=None, remappings=None, ros_arguments=None,
                 arguments=None, **kwargs):
        _require(parameters is None or isinstance(parameters, list), 'parameters: list')
        for p in parameters or []:
            _require(isinstance(p, (str, os.PathLike, dict)), f'parameter {p!r}')
        _require(arguments is None or not isinstance(arguments, str), 'arguments: list')
        kwargs['name'] = exec_name
        super().__init__(cmd=[executable, *(arguments or []), '--ros-args'], **kwargs)
        self.package, self.executable, self.node_name = package, executable, name
        self.parameters, self.arguments = parameters, arguments


class BaseEventHandler:
    """``launch.event_handler.BaseEventHandler``."""

    def __init__(self, *, matcher, entities=None, handle_once=False):
        _require(callable(matcher), 'matcher')


class OnProcessExit(BaseEventHandler):
    """``launch.event_handlers.OnProcessExit``."""

    def __init__(self, *, target_action=None, on_exit, **kwargs):
        _require(target_action is None or callable(target_action)
                 or isinstance(target_action, ExecuteLocal), 'target_action')
        _require(callable(on_exit) or isinstance(on_exit, LaunchDescriptionEntity), 'on_exit')
        super().__init__(matcher=lambda event: True, **kwargs)
        self.target_action, self.on_exit = target_action, on_exit


class OnShutdown(BaseEventHandler):
    """``launch.event_handlers.OnShutdown``: ``on_shutdown(event, context)``."""

    def __init__(self, *, on_shutdown, **kwargs):
        _require(callable(on_shutdown) or isinstance(on_shutdown, LaunchDescriptionEntity),
                 'on_shutdown')
        super().__init__(matcher=lambda event: isinstance(event, Shutdown), **kwargs)
        self.on_shutdown = on_shutdown


class RegisterEventHandler(Action):
    """``launch.actions.RegisterEventHandler``."""

    def __init__(self, event_handler, **kwargs):
        super().__init__(**kwargs)
        _require(isinstance(event_handler, BaseEventHandler), 'event_handler')
        self.event_handler = event_handler


class LogInfo(Action):
    """``launch.actions.LogInfo``."""

    def __init__(self, *, msg, **kwargs):
        super().__init__(**kwargs)
        _require(_text(msg), 'msg')
        self.msg = msg


class OnProcessStart(BaseEventHandler):
    """``launch.event_handlers.OnProcessStart``."""

    def __init__(self, *, target_action=None, on_start, **kwargs):
        _require(target_action is None or isinstance(target_action, ExecuteLocal),
                 'target_action')
        super().__init__(matcher=lambda event: True, **kwargs)
        self.target_action, self.on_start = target_action, on_start


def matches_action(target_action):
    """``launch.events.matches_action``."""
    return lambda action: action is target_action


class LifecycleNode(Node):
    """``launch_ros.actions.LifecycleNode``: ``name`` and ``namespace`` required."""

    def __init__(self, *, name, namespace, **kwargs):
        super().__init__(name=name, namespace=namespace, **kwargs)


class OnStateTransition(BaseEventHandler):
    """``launch_ros.event_handlers.OnStateTransition``."""

    def __init__(self, *, entities, target_lifecycle_node=None, transition=None,
                 start_state=None, goal_state=None, matcher=None, **kwargs):
        super().__init__(matcher=lambda event: True, entities=entities, **kwargs)
        self.target_lifecycle_node = target_lifecycle_node


class ChangeState(Event):
    """``launch_ros.events.lifecycle.ChangeState``."""

    def __init__(self, *, lifecycle_node_matcher, transition_id):
        _require(callable(lifecycle_node_matcher), 'lifecycle_node_matcher')
        self.transition_id = transition_id


def _stub_launch(monkeypatch):
    """Install the stand-ins as the ``launch`` and ``launch_ros`` modules."""
    modules = {
        'launch': {'LaunchDescription': LaunchDescription, 'Action': Action,
                   'Event': Event, 'LaunchDescriptionEntity': LaunchDescriptionEntity},
        'launch.actions': {c.__name__: c for c in (
            DeclareLaunchArgument, EmitEvent, ExecuteLocal, ExecuteProcess, LogInfo,
            OpaqueFunction, RegisterEventHandler)},
        'launch.event_handlers': {'OnProcessExit': OnProcessExit, 'OnProcessStart': OnProcessStart,
                                  'OnShutdown': OnShutdown},
        'launch.events': {'Shutdown': Shutdown, 'matches_action': matches_action},
        'launch.substitutions': {'LaunchConfiguration': LaunchConfiguration},
        'launch_ros': {}, 'launch_ros.actions': {'Node': Node, 'LifecycleNode': LifecycleNode},
        'launch_ros.event_handlers': {'OnStateTransition': OnStateTransition},
        'launch_ros.events': {}, 'launch_ros.events.lifecycle': {'ChangeState': ChangeState},
    }
    for name, attrs in modules.items():
        module = types.ModuleType(name)
        module.__dict__.update(attrs)
        monkeypatch.setitem(sys.modules, name, module)


def _description(monkeypatch, launch_file):
    """Return the launch file's description, built against the stand-ins."""
    _stub_launch(monkeypatch)
    share = types.ModuleType('ament_index_python.packages')
    share.get_package_share_directory = lambda package: REPO   # the source tree's config/
    monkeypatch.setitem(sys.modules, 'ament_index_python.packages', share)
    namespace = {'__name__': 'launch_file'}
    path = os.path.join(REPO, 'launch', launch_file)
    with open(path) as f:
        exec(compile(f.read(), path, 'exec'), namespace)
    description = namespace['generate_launch_description']()
    assert isinstance(description, LaunchDescription)
    return description


def _declared(description):
    """Return ``{name: (default, description)}`` of a description's arguments, in order."""
    return {a.name: (a.default_value, a.description) for a in description.entities
            if isinstance(a, DeclareLaunchArgument)}


def _launch_setup(monkeypatch, launch_file, arguments, known=True):
    """Return the launch file's OpaqueFunction, executed as ``ros2 launch`` would."""
    description = _description(monkeypatch, launch_file)
    declared = {name: default for name, (default, _) in _declared(description).items()}
    opaque, = [a for a in description.entities if isinstance(a, OpaqueFunction)]
    # ros2 launch: the declared defaults, then the command line's name:=value (any name:
    # ros2 launch sets a configuration for every one typed, declared or not)
    context = types.SimpleNamespace(launch_configurations={**declared, **arguments})
    assert not known or set(arguments) <= set(declared), (arguments, declared)
    return lambda: opaque.execute(context)


def test_the_stand_ins_refuse_what_jazzy_refuses():
    """A wrong use of the launch API fails here as it would with Jazzy."""
    with pytest.raises(TypeError, match='node_name'):         # removed after Humble
        Node(package='p', executable='x', node_name='n')
    with pytest.raises(TypeError, match='parameters'):
        Node(package='p', executable='x', parameters='params.yaml')
    with pytest.raises(TypeError, match='output'):
        Node(package='p', executable='x', output='screne')
    with pytest.raises(TypeError, match='event'):
        EmitEvent(event='shutdown')
    with pytest.raises(TypeError):
        Shutdown('reference complete')                       # keyword only
    with pytest.raises(TypeError, match='on_exit'):
        OnProcessExit(target_action=Node(package='p', executable='x'))
    with pytest.raises(TypeError, match='event_handler'):
        RegisterEventHandler(lambda event, context: None)
    with pytest.raises(TypeError, match='default'):
        DeclareLaunchArgument('a', default='1')
    with pytest.raises(TypeError, match="'b' does not exist"):
        LaunchConfiguration('b').perform(types.SimpleNamespace(launch_configurations={}))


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
    setup = _launch_setup(monkeypatch, launch_file, arguments)
    entities = setup()
    nodes = [e for e in entities if isinstance(e, Node)]
    assert [n.executable for n in nodes] == names
    assert all(n.package == 'preisach_ff' and n.output == 'screen' for n in nodes)
    assert nodes[0].parameters[0] == config
    recording = 'recorder' if 'recorder' in names else 'test_bench'   # or the bench's
    parameters = nodes[names.index(recording)].parameters
    assert all(isinstance(p, str) for p in parameters)   # a launch dict is a /** entry
    with open(parameters[-1]) as f:
        recorder = yaml.safe_load(f)['recorder']['ros__parameters']
    assert recorder['output'] == str(tmp_path / 'rec') and recorder['experiment'] == config
    assert recorder.get('experiment_files', [config]) == [config]
    assert (tmp_path / 'rec').is_dir()
    handlers = [e.event_handler for e in entities if isinstance(e, RegisterEventHandler)]
    assert len(handlers) + len(nodes) == len(entities)
    # the parameters files the launch wrote for its nodes go at its shutdown
    on_shutdown, = [h for h in handlers if isinstance(h, OnShutdown)]
    handlers.remove(on_shutdown)
    written = [p for n in nodes for p in n.parameters   # (a checkout may lie in /tmp too)
               if isinstance(p, str) and os.path.dirname(p) == tempfile.gettempdir()]
    assert written and all(os.path.exists(p) for p in written)
    assert [h.target_action for h in handlers] == nodes
    # the recorder dying makes the launch fail; the generator's exit 0 shuts it down
    running = types.SimpleNamespace(is_shutdown=False)
    with pytest.raises(LaunchError, match=f'{recording} exited with status 1'):
        handlers[names.index(recording)].on_exit(types.SimpleNamespace(returncode=1), running)
    shutdown, = handlers[-1].on_exit(types.SimpleNamespace(returncode=0), running)
    assert isinstance(shutdown, EmitEvent) and shutdown.event.reason == 'reference complete'
    on_shutdown.on_shutdown(shutdown.event, running)
    assert not any(os.path.exists(p) for p in written)


def _model_file(tmp_path, channels=('actuator',)):
    """Write a parameters file as ``identify`` writes one (relative density beside it)."""
    np_path = os.path.join(REPO, 'config', 'identify_plant.npy')
    (tmp_path / 'density.npy').write_bytes(open(np_path, 'rb').read())
    model = {'density': 'density.npy', 'mesh': 40, 'mode': 'discrete', 'reversible': [0.1],
             'input_range': [-2.0, 2.0], 'output_range': [-0.8, 1.2]}
    doc = {node: {'ros__parameters': {'channels': list(channels), **model}}
           for node in ('compensator', 'plant_simulator')}
    doc['compensator']['ros__parameters']['command_limits'] = [-2.0, 2.0]
    path = tmp_path / 'identified.yaml'
    path.write_text(yaml.safe_dump(doc))
    return str(path)


def test_model_gives_the_compensator_its_model_and_nothing_else(monkeypatch, tmp_path):
    """``model:=identified.yaml``: the compensator's model keys from it, the rest from config."""
    model = _model_file(tmp_path)
    setup = _launch_setup(monkeypatch, 'closed_loop.launch.py',
                          {'config': DEMO, 'model': model, 'output': str(tmp_path / 'rec')})
    entities = setup()
    compensator, bench = [e for e in entities if isinstance(e, Node)]
    merged, = compensator.parameters
    assert bench.parameters[0] == merged
    got = launch_support.params_file.load_config(merged)
    demo = launch_support.params_file.load_config(DEMO)
    expected = dict(demo['compensator'], density=str(tmp_path / 'density.npy'), mesh=40,
                    mode='discrete', reversible=[0.1], input_range=[-2.0, 2.0],
                    output_range=[-0.8, 1.2])     # command_limits is the loop's: config's
    assert got['compensator'] == expected
    for node in ('plant_simulator', 'reference_generator'):
        assert got[node] == demo[node], node
    with open(bench.parameters[1]) as f:        # what the recording says ran
        recorder = yaml.safe_load(f)['recorder']['ros__parameters']
    assert recorder['experiment'] == merged
    # ... and which files of the user's it was made from: the scratch file goes at the end
    assert recorder['experiment_files'] == [DEMO, model]
    on_shutdown, = [e.event_handler for e in entities
                    if isinstance(e, RegisterEventHandler)
                    and isinstance(e.event_handler, OnShutdown)]
    on_shutdown.on_shutdown(Shutdown(reason='reference complete'), None)
    assert not os.path.exists(merged) and not os.path.exists(bench.parameters[1])


def test_model_per_channel_replaces_the_configs_model(tmp_path):
    config = write_config(tmp_path, **{'/**': {'channels': ['x', 'z']}},
                          compensator={'x': {'density': 'uniform', 'gain': 7000.0}},
                          plant_simulator={'z': {'mesh': 50}})
    (tmp_path / 'm').mkdir()
    model = _model_file(tmp_path / 'm', channels=('x', 'z'))
    doc = launch_support.check_model(model, config)
    section = doc['compensator']['ros__parameters']
    assert 'x.density' not in section and section['x.gain'] == 7000.0
    assert section['mesh'] == 40 and section['density'] == str(tmp_path / 'm' / 'density.npy')
    assert doc['plant_simulator']['ros__parameters']['z.mesh'] == 50


@pytest.mark.parametrize('case, reason', [
    ('missing', 'nope.yaml: no such file'),
    ('channels', "its channels ['q'] are not those of config"),
    ('bad', 'compensator.mesh: must be >= 1'),
])
def test_a_bad_model_starts_nothing(tmp_path, case, reason):
    path = {'missing': lambda: str(tmp_path / 'nope.yaml'),
            'channels': lambda: _model_file(tmp_path, channels=('q',)),
            'bad': lambda: (tmp_path / 'b.yaml').write_text(
                'compensator:\n  ros__parameters:\n    mesh: 0\n') and str(tmp_path / 'b.yaml'),
            }[case]()
    before = set(os.listdir(tempfile.gettempdir()))
    with pytest.raises(LaunchError) as info:
        launch_support.check_closed_loop(DEMO, 'true', str(tmp_path), model=path)
    assert str(info.value).startswith(f'model:={path}') and reason in str(info.value)
    assert len(str(info.value).splitlines()) == 1
    assert not [n for n in set(os.listdir(tempfile.gettempdir())) - before
                if n.startswith('closed_loop_')]


def test_errors_name_the_argument_as_typed(tmp_path, monkeypatch):
    """The line docs/closed_loop.md quotes: the path as the user typed it."""
    monkeypatch.chdir(tmp_path)
    for kwargs, message in (({'config': 'nope.yaml'}, 'config:=nope.yaml: no such file'),
                            ({'config': DEMO, 'model': 'nope.yaml'},
                             'model:=nope.yaml: no such file')):
        with pytest.raises(LaunchError) as info:
            launch_support.check_closed_loop(**kwargs)
        assert str(info.value) == message


# ---------------------------------------------------------------------------- arguments
def test_only_declared_arguments_pass():
    """``ros2 launch`` passes any ``name:=value``; the check refuses the undeclared ones."""
    declared = ['config', 'record']
    given = {'config': 'a.yaml', 'record': 'true'}
    assert launch_support.check_arguments('x.launch.py', given, declared) is given
    with pytest.raises(LaunchError) as info:
        launch_support.check_arguments('x.launch.py', dict(given, confg='nope.yaml',
                                                           recrod='false'), declared)
    assert str(info.value) == ('confg:=nope.yaml recrod:=false: unknown arguments of '
                               'x.launch.py; its arguments are config:=, record:=')


@pytest.mark.parametrize('value', ['true', 'false', 'True', 'FALSE'])
def test_a_flag_is_true_or_false(value):
    assert launch_support.check_flag('record', value) is (value.lower() == 'true')


@pytest.mark.parametrize('value', ['yes', 'no', '1', '0', 'on', '', 'ture'])
def test_a_flag_is_nothing_else(value):
    with pytest.raises(LaunchError) as info:
        launch_support.check_flag('identifier', value)
    assert str(info.value) == f'identifier:={value}: expected true or false'


@pytest.mark.parametrize('launch_file, arguments, message', [
    ('closed_loop.launch.py', {'confg': 'nope.yaml'},
     'confg:=nope.yaml: unknown argument of closed_loop.launch.py; its arguments are '),
    ('closed_loop.launch.py', {'identifier': 'yes'}, 'identifier:=yes: expected true or false'),
    ('closed_loop.launch.py', {'record': '1'}, 'record:=1: expected true or false'),
    ('identify.launch.py', {'plnat': 'false'},
     'plnat:=false: unknown argument of identify.launch.py; its arguments are '),
    ('identify.launch.py', {'plant': 'no'}, 'plant:=no: expected true or false'),
])
def test_an_unknown_or_malformed_argument_starts_nothing(monkeypatch, tmp_path, launch_file,
                                                         arguments, message):
    """``confg:=nope.yaml`` must not run demo.yaml: the launch fails before any node."""
    declared = list(_declared(_description(monkeypatch, launch_file)))
    before = set(os.listdir(tempfile.gettempdir()))
    setup = _launch_setup(monkeypatch, launch_file, dict(arguments, output=str(tmp_path)),
                          known=False)
    with pytest.raises(LaunchError) as info:
        setup()
    assert str(info.value).startswith(message), str(info.value)
    if 'unknown' in message:      # every known argument named, as declared
        assert str(info.value) == message + ', '.join(f'{n}:=' for n in declared)
    assert not set(os.listdir(tempfile.gettempdir())) - before   # no file written


def _manual_tables():
    """Return ``{launch file: [(argument, default, meaning), ...]}`` of docs/closed_loop.md."""
    with open(os.path.join(REPO, 'docs', 'closed_loop.md')) as f:
        lines = f.read().splitlines()
    tables, rows = {}, None
    for line in lines:
        found = re.match(r'\*\*`(\w+\.launch\.py)` arguments\*\*', line)
        if found:
            rows = tables[found.group(1)] = []
        elif rows is not None and line.startswith('| `'):
            rows.append(tuple(cell.strip() for cell in line.strip('|').split(' | ')))
        elif rows and not line.startswith('|'):
            rows = None                   # the table ended
    return tables


def test_the_manual_lists_every_launch_argument_as_the_launch_file_declares_it(monkeypatch):
    """docs/closed_loop.md's tables: the arguments ``ros2 launch -s`` lists, their defaults."""
    tables = _manual_tables()
    assert sorted(tables) == sorted(n for n in os.listdir(os.path.join(REPO, 'launch'))
                                    if n.endswith('.launch.py'))
    for launch_file, rows in tables.items():
        declared = _declared(_description(monkeypatch, launch_file))
        assert [row[0].split(':=')[0].strip('`') for row in rows] == list(declared), \
            launch_file
        for (argument, default, meaning), (value, _) in zip(rows, declared.values()):
            if value and os.path.isabs(value):        # an installed file
                assert f'share/preisach_ff/config/{os.path.basename(value)}' in default
            elif value:
                assert default == f'`{value}`', (launch_file, argument, default)
                if value in ('true', 'false'):       # a flag: true or false, nothing else
                    assert argument.endswith(':=true\\|false`'), argument
            else:
                assert default == 'none' or 'installed' in default, (argument, default)
