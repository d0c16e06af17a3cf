"""
The checks of the launch files, made before any node starts (ROS-free).

``launch/closed_loop.launch.py`` calls :func:`check_closed_loop` on its
arguments, ``launch/identify.launch.py`` :func:`identify_plan`, and both
:func:`node_exit` on every node's exit; the tests call them
directly (no ``launch`` package is needed here).  A check that fails raises
:class:`LaunchError` with a one-line reason, so the launch fails before any
node runs -- nothing runs on built-in defaults.
"""

import os
from dataclasses import dataclass

from ..experiment import build, params_file, schema
from ..experiment.contract import DIAGNOSTICS, TOPICS

__all__ = ['LaunchError', 'Checked', 'check_config', 'check_output', 'check_flag',
           'check_closed_loop', 'bench_parameters', 'identify_plan', 'node_exit',
           'exit_handler', 'GENERATOR', 'BENCH', 'IDENTIFY_TOPICS']

#: The node whose exit with status 0 completes a closed-loop launch.
GENERATOR = 'reference_generator'
#: The test bench executable (generator, plant, recorder in one process).
BENCH = 'test_bench'
#: Topics an identification run records (relative names, as the nodes publish them).
IDENTIFY_TOPICS = [TOPICS['commands'].name, TOPICS['output'].name, DIAGNOSTICS]


class LaunchError(RuntimeError):
    """A launch argument or node exit that makes the launch fail; the message says why."""


@dataclass(frozen=True)
class Checked:
    """The checked arguments: absolute ``config`` path, its ``params``, ``record``, ``output``."""

    config: str
    params: dict
    record: bool
    output: str


def check_config(path):
    """
    Return the validated parameters of a launch's ``config:=`` file.

    The file must exist and parse; the schema must accept every section
    (:func:`~preisach_ff.experiment.params_file.load_config`), and the builders every
    value only they can judge (a density file, the explicit method's stability
    ``K h A+ < 2``, a CSV reference); the channels of the three nodes must agree.

    Raises
    ------
    LaunchError
        Naming the argument, the file and the reason.

    """
    where = f'config:={path}'
    if not path:
        raise LaunchError(f'{where}: no parameters file given')
    if not os.path.isfile(path):
        raise LaunchError(f'{where}: no such file' if not os.path.exists(path)
                          else f'{where}: not a file')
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


def check_flag(name, value):
    """Return the bool of a ``true``/``false`` launch argument (LaunchError otherwise)."""
    text = str(value).strip().lower()
    if text in ('true', '1', 'yes', 'on'):
        return True
    if text in ('false', '0', 'no', 'off'):
        return False
    raise LaunchError(f'{name}:={value}: expected true or false')


def check_closed_loop(config, record='true', output='.'):
    """
    Check the arguments of ``closed_loop.launch.py``; return :class:`Checked`.

    ``config`` defaults to the packaged ``config/demo.yaml`` when empty; the
    output is checked (and its directory created) only when ``record`` is true.
    """
    config = os.path.abspath(config) if config else params_file.packaged_config('demo.yaml')
    params = check_config(config)
    record = check_flag('record', record)
    return Checked(config, params, record, check_output(output) if record else '')


def bench_parameters(checked):
    """
    Return the parameters files of the test bench of a closed-loop launch.

    The config, and with ``record`` a file (in the system's temporary directory)
    of the recorder's own section: its ``output`` and ``experiment``.  A node
    section, not a launch dict: a dict is a ``/**`` entry, which every node of
    the bench would get.
    """
    if not checked.record:
        return [checked.config]
    import tempfile
    with tempfile.NamedTemporaryFile('w', prefix='closed_loop_bench_', suffix='.yaml',
                                     delete=False) as f:
        params_file.dump_file({'recorder': {'ros__parameters': {
            'output': checked.output, 'experiment': checked.config}}}, f)
    return [checked.config, f.name]


def identify_plan(config, plant='true', output='.'):
    """
    Check the arguments of ``launch/identify.launch.py``; return the nodes to start.

    Returns ``[(executable, parameters), ...]`` in start order: the plant
    simulator (unless ``plant`` is false: a real actuator driver answers), the
    recorder of :data:`IDENTIFY_TOPICS` and the reference generator, whose exit
    ends the launch.  The parameters file must pass :func:`check_config` and
    have ``publish_as: command``; raises :class:`LaunchError` with the reason
    otherwise.  Density and CSV paths relative to the parameters file are passed
    as absolute paths in a second parameters file (in the system's temporary
    directory).
    """
    path = os.path.abspath(config) if config else config
    params = check_config(path)
    if params[GENERATOR]['publish_as'] != 'command':
        raise LaunchError(f'config:={config}: {GENERATOR}.publish_as must be command for an '
                          'identification run (the signal drives the actuator open loop)')
    with_plant = check_flag('plant', plant)
    recorder = {'output': check_output(output), 'experiment': path,
                'topics': list(IDENTIFY_TOPICS)}

    def files(node):
        # File paths as load_config resolved them (relative to the parameters file), in a
        # second parameters file of the node's own section (a -p override or a launch
        # dict is a /** entry, which the node's section of the first file beats).
        found = {k: v for k, v in params[node].items() if k.rpartition('.')[2] in
                 ('density', 'csv_path') and isinstance(v, str) and os.path.isabs(v)}
        if not found:
            return [path]
        import tempfile
        with tempfile.NamedTemporaryFile('w', prefix=f'identify_{node}_', suffix='.yaml',
                                         delete=False) as f:
            params_file.dump_file({node: {'ros__parameters': found}}, f)
        return [path, f.name]
    return ([('plant_simulator', files('plant_simulator'))] if with_plant else []) + [
        ('recorder', [recorder]), (GENERATOR, files(GENERATOR))]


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
