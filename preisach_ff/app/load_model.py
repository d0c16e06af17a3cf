"""
``preisach-ff load-model NODE FILE``: set a running node's model from a file in one request.

``ros2 param load`` sends a file's keys in one ``SetParameters`` request, which rclpy
sets one key at a time and answers key by key: for a file with a good ``mesh`` and a
bad ``density`` it prints ``Set parameter mesh successful`` although the node then sets
``mesh`` back (the whole request is refused,
:mod:`preisach_ff.ros.live_parameters`), and it exits 0 either way.  This command
sends the file's model keys (:data:`~preisach_ff.experiment.schema.LIVE_MODEL_KEYS`,
also ``<channel>.<key>``) in one ``SetParametersAtomically`` request, so the node
takes all of them or none; then it reads them back and waits for the node's swap
announcement on ``<node>/model``, prints what the node did and returns

- 0: the node runs the file's model (swapped, or it already ran it);
- 1: the node refused it (the reason, as the node gave it) or set it back, or no node
  answered;
- 2: the file is unusable (unreadable, not YAML, no model keys, a bad value): nothing
  is sent.
"""

import json
import os
import sys
import time

from ..experiment import params_file, schema

__all__ = ['add_arguments', 'run', 'model_parameters']


def add_arguments(parser):
    """Add ``NODE``, ``FILE``, ``--section`` and ``--timeout`` to a parser."""
    parser.add_argument('node', metavar='NODE', help='the running node, e.g. /compensator')
    parser.add_argument('file', metavar='FILE',
                        help="parameters file with the model, e.g. identify's identified.yaml")
    parser.add_argument('--section', default=None,
                        help='the section of FILE to take (default: the node\'s name, else '
                        'compensator)')
    parser.add_argument('--timeout', type=float, default=10.0,
                        help='seconds to wait for the node and for its swap (default 10)')
    return parser


def model_parameters(path, section=None, node='compensator'):
    """
    Return ``(schema name, {key: value}, ignored keys)`` of the model in a parameters file.

    The section ``section`` (default ``node``'s base name if the file has it, else
    ``compensator``) over the file's ``/**`` entries; the model keys of it, checked
    against the node's schema (``compensator``, or ``plant_simulator`` for that
    section), relative density paths made absolute.  Raises
    :class:`~preisach_ff.experiment.schema.ConfigError` with the reason (a file that
    is not YAML, no such section, no model key, a bad value).
    """
    sections = params_file.read_sections(path)
    base = node.rstrip('/').rpartition('/')[2]
    name = section or (base if base in sections else 'compensator')
    if name not in sections:
        raise schema.ConfigError('file', os.fspath(path), f'no section {name!r} (it has '
                                 f'{", ".join(repr(s) for s in sections) or "none"})')
    kind = 'plant_simulator' if name == 'plant_simulator' else 'compensator'
    values = {k: v for k, v in sections.get('**', {}).items()
              if schema.param(kind, k) is not None}
    values.update(sections[name])
    model, ignored = {}, []
    for key, value in values.items():
        if key.rpartition('.')[2] in schema.LIVE_MODEL_KEYS \
                and schema.param(kind, key) is not None:
            model[key] = schema.param(kind, key).check(kind, value)
        else:
            ignored.append(key)
    if not model:
        raise schema.ConfigError('file', os.fspath(path), f'section {name!r} has no model key '
                                 f'({", ".join(schema.LIVE_MODEL_KEYS)})')
    return kind, model, ignored


def _parameter(kind, name, value):
    """Return the ``rcl_interfaces/Parameter`` of a schema value (typed by the schema)."""
    from rclpy.parameter import Parameter
    types = {'double': Parameter.Type.DOUBLE, 'integer': Parameter.Type.INTEGER,
             'string': Parameter.Type.STRING, 'bool': Parameter.Type.BOOL,
             'double_array': Parameter.Type.DOUBLE_ARRAY,
             'string_array': Parameter.Type.STRING_ARRAY}
    param = schema.param(kind, name)
    if param.kind == 'double_array':
        value = [float(v) for v in value]
    return Parameter(name, types[param.kind], value).to_parameter_msg()


def _call(node, client, request, timeout):
    """Return the response of one service call, or None after ``timeout`` s."""
    import rclpy
    future = client.call_async(request)
    rclpy.spin_until_future_complete(node, future, timeout_sec=timeout)
    return future.result() if future.done() else None


def _announcements(node, topic, received):
    """Subscribe to a node's model announcements (transient local); append each to ``received``."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                     reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
    return node.create_subscription(String, topic, lambda m: received.append(
        json.loads(m.data)), qos)


def _spin_until(node, done, timeout):
    import rclpy
    deadline = time.monotonic() + timeout
    while not done() and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
    return done()


def _load(ros_node, target, kind, model, timeout, out):
    """Send the model in one atomic request; print what the node did; return the status."""
    from rcl_interfaces.srv import GetParameters, SetParametersAtomically
    from rclpy.parameter import parameter_value_to_python
    names = list(model)
    setter = ros_node.create_client(SetParametersAtomically,
                                    f'{target}/set_parameters_atomically')
    getter = ros_node.create_client(GetParameters, f'{target}/get_parameters')
    if not (setter.wait_for_service(timeout_sec=timeout)
            and getter.wait_for_service(timeout_sec=timeout)):
        print(f'preisach-ff load-model: no node {target} answers (its parameter services '
              f'did not appear within {timeout:g} s; ROS_DOMAIN_ID '
              f'{os.environ.get("ROS_DOMAIN_ID", "0")})', file=sys.stderr)
        return 1
    response = _call(ros_node, getter, GetParameters.Request(names=names), timeout)
    before = {} if response is None else {
        name: parameter_value_to_python(v) for name, v in zip(names, response.values)}
    unchanged = all(_plain(before.get(n)) == _plain(model[n]) for n in names)
    announced = []
    announcer = f'{target}/model'
    _announcements(ros_node, announcer, announced)
    has_announcer = _spin_until(ros_node, lambda: ros_node.count_publishers(announcer) > 0,
                                min(timeout, 2.0))
    if has_announcer:     # the history (transient local) up to the latest announcement
        _spin_until(ros_node, lambda: bool(announced), min(timeout, 2.0))
        _spin_until(ros_node, lambda: False, 0.5)
    swaps = max((a.get('swaps', 0) for a in announced), default=0)
    request = SetParametersAtomically.Request(
        parameters=[_parameter(kind, name, model[name]) for name in names])
    response = _call(ros_node, setter, request, timeout)
    if response is None:
        print(f'preisach-ff load-model: {target} did not answer within {timeout:g} s',
              file=sys.stderr)
        return 1
    if not response.result.successful:
        print(f'{target} refused the model, nothing changed: {response.result.reason}',
              file=out)
        return 1
    # the node applies the request after answering it: an applied swap is announced
    swapped = has_announcer and not unchanged and _spin_until(
        ros_node, lambda: any(a.get('swaps', 0) > swaps for a in announced), timeout)
    response = _call(ros_node, getter, GetParameters.Request(names=names), timeout)
    running = {} if response is None else {
        name: parameter_value_to_python(v) for name, v in zip(names, response.values)}
    differ = [n for n in names if _plain(running.get(n)) != _plain(model[n])]
    if differ:
        print(f'{target} accepted the request, then set it back: {", ".join(differ)} '
              'differ from the file (its log says why)', file=out)
        return 1
    given = ', '.join(f'{n} = {model[n]}' for n in names)
    if swapped:
        last = max(announced, key=lambda a: a.get('swaps', 0))
        digests = ', '.join(f'{ch} {m.get("digest", "?")[:12]}'
                            for ch, m in last.get('channels', {}).items())
        print(f'{target} swapped in the model ({given}): swap {last["swaps"]}'
              + (f', digest {digests}' if digests else ''), file=out)
    else:
        print(f'{target} runs the model ({given})'
              + ('; it already ran it: nothing to swap' if unchanged else
                 '; no swap announced' if has_announcer else ''), file=out)
    return 0


def _plain(value):
    """Return a value comparable across rclpy and the schema (arrays as float lists)."""
    if hasattr(value, 'tolist'):
        value = value.tolist()
    if isinstance(value, (list, tuple)):
        return [float(v) if isinstance(v, (int, float)) else v for v in value]
    return value


def run(args):
    """Run ``preisach-ff load-model``; return the exit status."""
    try:
        kind, model, ignored = model_parameters(args.file, args.section, args.node)
    except schema.ConfigError as err:
        text = ' '.join(str(err).split())     # one line, also for YAML errors
        if err.node == 'file':                # the file's own fault: named as given
            text = text[len('file.'):]
        print(f'preisach-ff load-model: {text}', file=sys.stderr)
        return 2
    if ignored:
        print(f'not sent (not model keys): {", ".join(ignored)}')
    import rclpy
    target = args.node if args.node.startswith('/') else '/' + args.node
    rclpy.init(args=['--ros-args', '--disable-external-lib-logs'])
    try:
        ros_node = rclpy.create_node('preisach_ff_load_model')
        try:
            return _load(ros_node, target, kind, model, args.timeout, sys.stdout)
        finally:
            ros_node.destroy_node()
    finally:
        rclpy.try_shutdown()
