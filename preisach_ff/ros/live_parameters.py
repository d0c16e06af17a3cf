"""
Live parameter changes of a node, checked one by one and applied once per request.

``ros2 param load`` and a ``SetParameters`` request of several parameters reach
an rclpy node one parameter at a time (rclpy's parameter service calls
``set_parameters_atomically([p])`` for each, so every callback sees one
parameter); ``set_parameters_atomically`` of several reaches it as one list.
:class:`LiveParameters` takes both the same way:

- each parameter is checked against the *pending* configuration: the running
  one with the parameters already accepted in this request (so a file's mesh
  and density may come in any order: each intermediate configuration is checked,
  none is run);
- the change is applied once, after the request (a one-shot timer that the
  single-threaded executor serves once the service callback returned), by ``apply``;
- if any live parameter of the request was refused (by the check, or by rclpy:
  a wrong type, out of range), the request changes nothing: the parameters it
  had set are set back to the running values, and the node logs why.

Per-channel keys ``<channel>.<key>`` that the node was started without are
declared on demand (with the channel's present value) before rclpy checks them.
"""

from rclpy.parameter import Parameter

from . import params
from ..experiment import schema

__all__ = ['LiveParameters']

#: Seconds after a parameter of a request at which its change is applied (the executor
#: serves that timer only once the request's service callback has returned).
_DEFER_S = 1e-4


class LiveParameters:
    """
    A node's live parameters (see the module docstring).

    Parameters
    ----------
    node : rclpy.node.Node
        The node (declared with :data:`params.NODE_OPTIONS`).
    schema_name : str
        Its schema.
    values : dict
        Its validated running values.
    keys : sequence of str
        The live keys (also as ``<channel>.<key>``).
    check : callable
        ``check(running, proposed, changed)`` raises ``ValueError`` with the
        reason when ``proposed`` cannot run; ``changed`` are the names set.
    apply : callable
        ``apply(running, proposed, changed)`` applies a request's change; it may
        raise ``ValueError`` (then the request is set back as if refused).

    """

    def __init__(self, node, schema_name, values, keys, check, apply):
        self.node, self._schema = node, schema_name
        self.values = values
        self._keys, self._check_fn, self._apply_fn = tuple(keys), check, apply
        self._pending = None
        self._requested, self._accepted = set(), []
        self._refusals = []
        self._quiet = False
        # a one-shot timer, re-armed by each parameter: the executor serves it after the
        # service callback of the request returned (the EventsExecutor has no guard
        # conditions)
        self._timer = node.create_timer(_DEFER_S, self._end_of_request)
        self._timer.cancel()
        params.add_pre_set(node, self._pre_set)
        node.add_on_set_parameters_callback(self._on_set)
        node.add_post_set_parameters_callback(self._post_set)

    def _live(self, name):
        return (name.rpartition('.')[2] in self._keys
                and schema.param(self._schema, name) is not None)

    def _base(self):
        return self.values if self._pending is None else self._pending

    # ------------------------------------------------------------------ rclpy callbacks
    def _pre_set(self, parameters):
        if self._quiet:
            return parameters
        for p in parameters:
            if not self._live(p.name):
                continue
            self._requested.add(p.name)
            channel, _, key = p.name.rpartition('.')
            if channel and not self.node.has_parameter(p.name) \
                    and channel in self.values['channels']:
                value = schema.channel_values(self._base(), channel)[key]
                self._quiet = True
                try:
                    self.node.declare_parameter(
                        p.name, value, params.descriptor(schema.param(self._schema, p.name)))
                finally:
                    self._quiet = False
        self._timer.reset()
        return parameters

    def _on_set(self, parameters):
        if self._quiet:
            return params.accept()
        changed = [p.name for p in parameters if self._live(p.name)]
        try:
            proposed = params.merge(self._schema, self._base(), parameters)
            if changed:
                self._check_fn(self.values, proposed, changed)
        except ValueError as err:
            self.node.get_logger().warning(f'refused parameter change: {err}')
            self._refusals.append(str(err))
            return params.refuse(err)
        return params.accept()

    def _post_set(self, parameters):
        if self._quiet:
            return
        changed = [p.name for p in parameters if self._live(p.name)]
        if not changed:
            return
        self._pending = params.merge(self._schema, self._base(), parameters)
        self._accepted += [n for n in changed if n not in self._accepted]
        self._timer.reset()

    # ------------------------------------------------------------------ once per request
    def _end_of_request(self):
        self._timer.cancel()
        pending, accepted = self._pending, self._accepted
        failed = sorted(self._requested - set(accepted))
        refusals = self._refusals
        self._pending, self._requested, self._accepted, self._refusals = None, set(), [], []
        if pending is None:
            return
        log = self.node.get_logger()
        if not failed:
            try:
                self._apply_fn(self.values, pending, accepted)
                self.values = pending
                return
            except ValueError as err:
                refusals = [str(err)]
        log.error(f'refused the whole request: {", ".join(failed) or "the change"} '
                  f'refused ({"; ".join(refusals) or "by rclpy"}); the running configuration '
                  f'stays, set back: {", ".join(accepted)}')
        self._set_back(accepted)

    def _set_back(self, names):
        """Set ``names`` back to the running values (no checks, no apply)."""
        back = []
        for name in names:
            channel, _, key = name.rpartition('.')
            value = (self.values[name] if name in self.values else
                     schema.channel_values(self.values, channel)[key] if channel
                     else self.values[key])
            back.append(Parameter(name, value=value))
        self._quiet = True
        try:
            self.node.set_parameters(back)
        finally:
            self._quiet = False
