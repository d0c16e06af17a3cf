"""
The checks of the launch files, made before any node starts (ROS-free).

``launch/closed_loop.launch.py`` calls :func:`check_closed_loop` on its
arguments, ``launch/identify.launch.py`` :func:`identify_plan`, and both
:func:`node_exit` on every node's exit; the tests call them
directly (no ``launch`` package is needed here).  A check that fails raises
:class:`LaunchError` with a one-line reason, so the launch fails before any
node runs -- nothing runs on built-in defaults.

The parameters files a launch writes for its nodes (the recorder's section, the
``config`` with the ``model`` of ``model:=``) are :class:`Scratch` files in the
system's temporary directory, removed when the launch shuts down
(:meth:`Scratch.remove`, on launch's ``OnShutdown``): a launch leaves none behind.
"""

import atexit
import os
import tempfile
from dataclasses import dataclass, field

from ..core.options import MODEL_KEYS
from ..experiment import params_file, schema
from ..experiment.contract import DIAGNOSTICS, TOPICS

__all__ = ['LaunchError', 'Checked', 'Scratch', 'check_arguments', 'check_config',
           'check_output', 'check_flag',
           'check_model', 'check_closed_loop', 'bench_parameters', 'identify_plan',
           'node_exit', 'exit_handler', 'GENERATOR', 'BENCH', 'IDENTIFY_TOPICS', 'MODEL_KEYS',
           'loop_topics', 'generator_waits']

#: The node whose exit with status 0 completes a closed-loop launch.
GENERATOR = 'reference_generator'
#: The test bench executable (generator, plant, recorder in one process).
BENCH = 'test_bench'
#: Topics an identification run records (relative names, as the nodes publish them).
IDENTIFY_TOPICS = [TOPICS['commands'].name, TOPICS['output'].name, DIAGNOSTICS]


def loop_topics(record, identify=False):
    """
    Return the topics the generator of a launch waits for (its ``wait_for``).

    Closed loop: ``/reference`` and ``/commands``, with ``record`` also
    ``/compensator/state`` and ``/output`` (the recorder's); an identification run:
    ``/commands`` and ``/output``.  Every link the run's counts depend on, matched at
    both ends before the first sample (:mod:`preisach_ff.ros.reference_generator_node`).
    """
    roles = (('commands', 'output') if identify else
             ('reference', 'commands') + (('state', 'output') if record else ()))
    return [TOPICS[role].recorded for role in roles]


def generator_waits(params, topics):
    """Return the generator's ``wait_for`` for a launch: ``topics``, unless the file sets some."""
    given = [t for t in params[GENERATOR]['wait_for'] if t]
    return {'wait_for': given or list(topics)}


class LaunchError(RuntimeError):
    """A launch argument or node exit that makes the launch fail; the message says why."""


class Scratch:
    """
    The parameters files one launch writes for its nodes, removed at its shutdown.

    :meth:`write` makes one (``<prefix>*.yaml`` in the temporary directory);
    :meth:`remove` deletes every one made (idempotent): the launch files call it on
    ``OnShutdown``, and it also runs when the launch process exits.
    """

    def __init__(self):
        self.paths = []
        atexit.register(self.remove)

    def write(self, prefix, doc):
        """Write the parameters document ``doc`` to a new file; return its path."""
        with tempfile.NamedTemporaryFile('w', prefix=prefix, suffix='.yaml',
                                         delete=False) as f:
            self.paths.append(f.name)
            params_file.dump_file(doc, f)
        return f.name

    def remove(self, *_):
        """Delete the files written (any arguments, e.g. a launch event, are ignored)."""
        while self.paths:
            try:
                os.remove(self.paths.pop())
            except OSError:
                pass


@dataclass(frozen=True)
class Checked:
    """
    The checked arguments: the ``config`` path the nodes get, its ``params``, ``record``, ...

    ``config`` is the absolute path of ``config:=``, or with ``model:=`` the
    scratch file of both; ``scratch`` the files the launch wrote; ``files`` the
    user's files, which the recording names (the scratch file is gone after the launch).
    """

    config: str
    params: dict
    record: bool
    output: str
    model: str = ''
    scratch: Scratch = field(default_factory=Scratch, compare=False)
    #: The user's files (absolute): ``(config,)``, or ``(config, model)`` with ``model:=``.
    files: tuple = ()


def check_config(path, typed=None):
    """
    Return the validated parameters of a launch's ``config:=`` file.

    Errors name the argument as the user typed it (``typed``, default ``path``).

    The file must exist and parse; the schema must accept every section
    (:func:`~preisach_ff.experiment.params_file.load_config`), and the builders every
    value only they can judge (a density file, the explicit method's stability
    ``K h A+ < 2``, a CSV reference); the channels of the three nodes must agree.

    Raises
    ------
    LaunchError
        Naming the argument, the file and the reason.

    """
    where = f'config:={path if typed is None else typed}'
    if not path:
        raise LaunchError(f'{where}: no parameters file given')
    if not os.path.isfile(path):
        raise LaunchError(f'{where}: no such file' if not os.path.exists(path)
                          else f'{where}: not a file')
    from ..experiment import build     # here: the CLI's parser loads no numba
    try:
        params = params_file.load_config(path)
        build.build_bank(params['compensator'])
        build.build_plants(params['plant_simulator'])
        build.build_signal(params['reference_generator'])
    except schema.ConfigError as err:
        text = ' '.join(str(err).split())     # one line, also for YAML errors
        text = text.split(': ', 1)[1] if err.node == 'file' else f'bad parameter {text}'
        raise LaunchError(f'{where}: {text}') from None
    channels = params['compensator']['channels']
    for node in ('plant_simulator', 'reference_generator'):
        if params[node]['channels'] != channels:
            raise LaunchError(f'{where}: bad parameter {node}.channels: must equal the '
                              f'compensator channels {channels} (got {params[node]["channels"]})')
    return params


def check_output(output):
    """
    Return the recorder output for ``output:=``: a directory (created) or a ``.mcap`` path.

    A directory -- existing, or a new path without a suffix, which is created --
    gets a new ``run-<UTC time>.mcap`` from the recorder; a path ending ``.mcap``
    is the file (its directory is created).  Anything else (an existing file
    that is not ``.mcap``, another suffix such as ``.db3``) is refused.

    Raises
    ------
    LaunchError
        Naming the argument and the reason.

    """
    where = f'output:={output}'
    if not output:
        raise LaunchError(f'{where}: empty; give a directory or a path ending .mcap')
    path = os.path.abspath(os.path.expanduser(output))
    if path.endswith('.mcap') and not os.path.isdir(path):
        directory = os.path.dirname(path)
    elif os.path.isdir(path):
        directory = path
    elif os.path.exists(path):
        raise LaunchError(f'{where}: an existing file that is not .mcap; give a directory '
                          'or a path ending .mcap')
    elif os.path.splitext(path)[1]:
        raise LaunchError(f'{where}: neither a directory nor a path ending .mcap (the '
                          'recorder writes MCAP only)')
    else:
        directory = path
    try:
        os.makedirs(directory, exist_ok=True)
    except OSError as err:
        raise LaunchError(f'{where}: cannot create {directory}: {err.strerror or err}') from None
    if not os.access(directory, os.W_OK | os.X_OK):
        raise LaunchError(f'{where}: {directory} is not writable')
    return path


def check_arguments(launch_file, given, declared):
    """
    Check that a launch was given only the arguments its file declares; return ``given``.

    ``given`` maps names to values: the launch context's ``launch_configurations``
    (``ros2 launch`` sets one for every ``name:=value`` typed, declared or not, and
    passes the undeclared ones silently); ``declared`` are the names of the file's
    ``DeclareLaunchArgument`` actions, every known one.  A misspelt ``confg:=`` would
    otherwise run the defaults.

    Raises
    ------
    LaunchError
        Naming each unknown argument as typed, the launch file and the known ones.

    """
    unknown = [name for name in given if name not in declared]
    if unknown:
        typed = ' '.join(f'{name}:={given[name]}' for name in unknown)
        raise LaunchError(f'{typed}: unknown argument{"s" if len(unknown) > 1 else ""} of '
                          f'{launch_file}; its arguments are '
                          f'{", ".join(f"{name}:=" for name in declared)}')
    return given


def check_flag(name, value):
    """Return the bool of a ``true``/``false`` launch argument (LaunchError otherwise)."""
    text = str(value).strip().lower()
    if text in ('true', 'false'):
        return text == 'true'
    raise LaunchError(f'{name}:={value}: expected true or false')


def check_model(model, config):
    """
    Return the parameters document of ``config`` with the compensator's model from ``model``.

    ``model`` is a parameters file such as ``identify``'s ``identified.yaml``: its
    compensator's :data:`MODEL_KEYS` (also ``<channel>.<key>``) replace those of
    ``config`` (also ``config``'s per-channel ones); everything else -- the loop,
    the plant, the reference -- stays ``config``'s.  The model's channels must be
    the config's.  File paths are absolute in the result.

    Raises
    ------
    LaunchError
        Naming ``model:=`` and the reason.

    """
    where = f'model:={model}'
    if not os.path.isfile(model):
        raise LaunchError(f'{where}: no such file' if not os.path.exists(model)
                          else f'{where}: not a file')
    try:
        found = params_file.load_config(model)['compensator']
        channels = params_file.load_config(config)['compensator']['channels']
        doc = params_file.merge_files([config])
    except schema.ConfigError as err:
        raise LaunchError(f'{where}: {" ".join(str(err).split())}') from None
    if found['channels'] != channels:
        raise LaunchError(f'{where}: its channels {found["channels"]} are not those of '
                          f'config:={config} ({channels})')
    # A node's own section beats /** (rcl): the model goes into the compensator's section;
    # the config's per-channel model keys of /** stay the plant's only.
    shared = doc.get('/**', {}).get('ros__parameters', {})
    plant = doc.setdefault('plant_simulator', {'ros__parameters': {}})['ros__parameters']
    for name in [n for n in shared if '.' in n and n.rpartition('.')[2] in MODEL_KEYS]:
        plant.setdefault(name, shared.pop(name))
    section = doc.setdefault('compensator', {'ros__parameters': {}})['ros__parameters']
    for name in [n for n in section if n.rpartition('.')[2] in MODEL_KEYS]:
        del section[name]
    section.update((name, value) for name, value in found.items()
                   if name.rpartition('.')[2] in MODEL_KEYS)
    return doc


def check_closed_loop(config, record='true', output='.', model=''):
    """
    Check the arguments of ``closed_loop.launch.py``; return :class:`Checked`.

    ``config`` defaults to the packaged ``config/demo.yaml`` when empty; with
    ``model`` (:func:`check_model`) the nodes get one scratch file of both; the
    output is checked (and its directory created) only when ``record`` is true.
    """
    record = check_flag('record', record)      # first: it reads no file
    typed = config or None
    config = os.path.abspath(config) if config else params_file.packaged_config('demo.yaml')
    params = check_config(config, typed)
    scratch = Scratch()
    files = (config,)
    if model:
        files = (config, os.path.abspath(model))
        path = scratch.write('closed_loop_model_', check_model(model, config))
        model = os.path.abspath(model)
        try:
            params = check_config(path, f'{typed or config} model:={model}')
        except LaunchError:
            scratch.remove()
            raise
        config = path
    try:
        output = check_output(output) if record else ''
    except LaunchError:
        scratch.remove()
        raise
    return Checked(config, params, record, output, model, scratch, files)


def bench_parameters(checked):
    """
    Return the parameters files of the test bench of a closed-loop launch.

    The config, and a scratch file of the generator's ``wait_for`` (:func:`loop_topics`,
    unless the config sets it) and, with ``record``, of the recorder's own section: its
    ``output``, ``experiment`` and ``experiment_files`` (the user's files the metadata
    names: with ``model:=`` the config and the model, not the scratch file of both).
    Node sections, not a launch dict: a dict is a ``/**`` entry, which every node of
    the bench would get.
    """
    waits = generator_waits(checked.params, loop_topics(checked.record))
    sections = {GENERATOR: {'ros__parameters': waits}}
    if checked.record:
        sections['recorder'] = {'ros__parameters': {
            'output': checked.output, 'experiment': checked.config,
            'experiment_files': list(checked.files or [checked.config])}}
    return [checked.config, checked.scratch.write('closed_loop_bench_', sections)]


def identify_plan(config, plant='true', output='.', scratch=None):
    """
    Check the arguments of ``launch/identify.launch.py``; return the nodes to start.

    Returns ``[(executable, parameters), ...]`` in start order: the plant
    simulator (unless ``plant`` is false: a real actuator driver answers), the
    recorder of :data:`IDENTIFY_TOPICS` and the reference generator, whose exit
    ends the launch.  The parameters file must pass :func:`check_config` and
    have ``publish_as: command``; raises :class:`LaunchError` with the reason
    otherwise.  The nodes take the file itself (relative density and CSV paths
    resolve against it in the nodes too, :mod:`preisach_ff.ros.params`); the
    recorder's section and the generator's ``wait_for`` (:func:`loop_topics`, unless
    the file sets it) are files of ``scratch`` (a :class:`Scratch`, default a new one).
    """
    with_plant = check_flag('plant', plant)    # first: it reads no file
    path = os.path.abspath(config) if config else config
    params = check_config(path, config)
    if params[GENERATOR]['publish_as'] != 'command':
        raise LaunchError(f'config:={config}: {GENERATOR}.publish_as must be command for an '
                          'identification run (the signal drives the actuator open loop)')
    recorder = {'output': check_output(output), 'experiment': path,
                'topics': list(IDENTIFY_TOPICS)}
    scratch = Scratch() if scratch is None else scratch
    recorder_file = scratch.write('identify_recorder_', {'recorder': {
        'ros__parameters': recorder}})
    generator_file = scratch.write('identify_generator_', {GENERATOR: {
        'ros__parameters': generator_waits(params, loop_topics(True, identify=True))}})
    return ([('plant_simulator', [path])] if with_plant else []) + [
        ('recorder', [recorder_file]), (GENERATOR, [path, generator_file])]


def node_exit(name, returncode, shutting_down):
    """
    Judge a node's exit during a closed-loop launch; return the shutdown reason or None.

    The reference generator's (or the test bench's) exit with status 0 completes
    the run (the reason ``reference complete``); any node's exit with status 0
    during the shutdown is the expected one (None).

    Raises
    ------
    LaunchError
        When a node exits with a non-zero status, or any other node than the
        reference generator exits before the shutdown: the launch fails.

    """
    if returncode != 0:
        raise LaunchError(f'{name} exited with status {returncode}')
    if shutting_down:
        return None
    if name in (GENERATOR, BENCH):
        return 'reference complete'
    raise LaunchError(f'{name} exited before the reference was complete')


def exit_handler(name, shutdown):
    """
    Return the ``OnProcessExit`` callback of node ``name`` for a launch file.

    ``shutdown(reason)`` returns the launch actions that end the launch (an
    ``EmitEvent(Shutdown)``); a failed node raises :class:`LaunchError` through
    :func:`node_exit`, which makes the launch fail.
    """
    def on_exit(event, context):
        reason = node_exit(name, event.returncode, context.is_shutdown)
        return shutdown(reason) if reason else []
    return on_exit
