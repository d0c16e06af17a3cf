"""
Sphinx directives that generate reference pages from the package itself.

``.. preisach-parameters:: NODE`` renders every parameter of a node (type, range or
choices, default, read-only flag, description) from its single source, the schema
:data:`preisach_ff.experiment.schema.SCHEMAS`.  ``.. preisach-topics::`` renders the run
contract's topics (:data:`preisach_ff.experiment.contract.TOPICS`),
``.. preisach-channel-keys::`` the per-channel keys
(:data:`preisach_ff.experiment.schema.CHANNEL_KEYS`),
``.. preisach-exports::`` the names of :mod:`preisach_ff`.  ``.. preisach-api::`` emits an
``automodule`` for every module of the package, so a new module is documented
without touching the docs.
"""

import importlib
import math
import os
import pkgutil

from docutils import nodes
from docutils.statemachine import StringList
from sphinx.util.docutils import SphinxDirective
from sphinx.util.nodes import make_refnode

_KINDS = {'double': 'double', 'integer': 'integer', 'string': 'string', 'bool': 'bool',
          'double_array': 'double[]', 'string_array': 'string[]'}


def _number(value):
    return f'{value:g}' if isinstance(value, float) else str(value)


def _literal(value):
    """Return a parameter value as it is written in a parameters file."""
    if isinstance(value, (list, tuple)):
        return '[' + ', '.join(_literal(v) for v in value) + ']'
    if isinstance(value, str):
        return repr(value) if value == '' else value
    if isinstance(value, bool):
        return 'true' if value else 'false'
    return _number(value) if not isinstance(value, float) else repr(value)


def schema_rows(node):
    """Return ``(name, type, allowed, default, read_only, description)`` from the schema."""
    from preisach_ff.experiment import schema
    rows = []
    for p in schema.SCHEMAS[node]:
        allowed = []
        if p.length is not None:
            allowed.append(f'{p.length} values')
        if p.choices is not None:
            allowed.append(', '.join(f'``{c}``' for c in p.choices))
        if p.low is not None or p.high is not None:
            low = -math.inf if p.low is None else p.low
            high = math.inf if p.high is None else p.high
            each = 'each ' if p.kind.endswith('_array') else ''
            allowed.append(f'{each}[{_number(low)}, {_number(high)}]')
        rows.append((p.name, _KINDS.get(p.kind, p.kind), '; '.join(allowed) or 'any',
                     _literal(p.default), p.read_only, p.description))
    return rows


def parameter_rows(node):
    """Return the parameter rows of ``node`` from its single source (see the module doc)."""
    from preisach_ff.experiment import schema
    if node in schema.SCHEMAS:
        return schema_rows(node)
    raise ValueError(f'no parameters known for node {node!r}')


def _table(directive, header, rows, widths):
    """Parse a list-table of ``rows`` (reST cell texts) into nodes."""
    lines = ['.. list-table::', '   :header-rows: 1', f'   :widths: {widths}', '']
    for row in [header] + rows:
        lines.append(f'   * - {row[0]}')
        lines.extend(f'     - {cell}' for cell in row[1:])
    container = nodes.container()
    directive.state.nested_parse(StringList(lines, 'preisach_docs'), 0, container)
    return container.children


class ParametersDirective(SphinxDirective):
    """``.. preisach-parameters:: NODE``: the node's parameter table."""

    required_arguments = 1

    def run(self):
        """Return the table nodes."""
        rows = [(f'``{name}``', kind, allowed, f'``{default}``', 'yes' if read_only else 'no',
                 description.replace('*', r'\*'))
                for name, kind, allowed, default, read_only, description
                in parameter_rows(self.arguments[0])]
        return _table(self, ('parameter', 'type', 'range / choices', 'default', 'read-only',
                             'description'), rows, '14 8 18 12 6 42')


class TopicsDirective(SphinxDirective):
    """``.. preisach-topics::``: the run contract's topics."""

    def run(self):
        """Return the table nodes."""
        from preisach_ff.experiment import contract
        rows = [(t.role, f'``{t.name}``', f'``{t.recorded}``', f'``{t.type_name}``')
                for t in contract.TOPICS.values()]
        rows.append(('diagnostics', f'``{contract.DIAGNOSTICS}``', f'``{contract.DIAGNOSTICS}``',
                     '``diagnostic_msgs/msg/DiagnosticArray``'))
        return _table(self, ('role', 'node-relative name', 'recorded as', 'type'), rows,
                      '15 25 30 30')


class ChannelKeysDirective(SphinxDirective):
    """``.. preisach-channel-keys::``: the keys a channel may override, per node."""

    def run(self):
        """Return the table nodes."""
        from preisach_ff.experiment import schema
        rows = [(f'``{node}``', ', '.join(f'``{key}``' for key in keys))
                for node, keys in schema.CHANNEL_KEYS.items() if keys]
        return _table(self, ('node', 'keys a channel may override'), rows, '25 75')


class ExportsDirective(SphinxDirective):
    """``.. preisach-exports::``: the names of the Python face and what each one is."""

    def run(self):
        """Return the table nodes."""
        import preisach_ff
        rows = []
        for name, (module, attribute) in preisach_ff._EXPORTS.items():
            full = 'preisach_ff' + module + ('.' + attribute if attribute else '')
            role = 'mod' if attribute is None else (
                'class' if isinstance(getattr(preisach_ff, name), type) else 'func')
            rows.append((f'``preisach_ff.{name}``', f':{role}:`{full}`'))
        return _table(self, ('name', 'is'), rows, '40 60')


class ApiDirective(SphinxDirective):
    """``.. preisach-api::``: an ``automodule`` for every module of the package."""

    def run(self):
        """Return the parsed automodule directives."""
        import preisach_ff
        found = sorted((m.name, m.ispkg) for m in pkgutil.walk_packages(preisach_ff.__path__,
                                                                        'preisach_ff.'))
        lines = []
        for name, package in found:    # a package's names are documented in its modules
            lines += [name, '-' * len(name), '', f'.. automodule:: {name}']
            lines += ['   :no-members:' if package else '   :members:', '']
        container = nodes.section()
        container.document = self.state.document
        self.state.nested_parse(StringList(lines, 'preisach_docs'), 0, container,
                                match_titles=True)
        return container.children


def _napoleon_skips_attributes():
    """
    Keep napoleon off data, attribute and property docstrings.

    Napoleon reads ``#: Reasons a sample is lost: ...`` as ``type: description``;
    these docstrings are plain text.  Called before napoleon's own ``setup``
    connects its handler.
    """
    from sphinx.ext import napoleon
    process = napoleon._process_docstring
    if getattr(process, 'skips_attributes', False):
        return

    def wrapped(app, what, name, obj, options, lines):
        if what not in ('data', 'attribute', 'property'):
            process(app, what, name, obj, options, lines)

    wrapped.skips_attributes = True
    napoleon._process_docstring = wrapped


def resolve_suffix(app, env, node, contnode):
    """
    Resolve a Python reference written relative to an imported name (``schema.validate``).

    Sphinx looks a name up in the current module and class only; docstrings here also
    name objects through their module's imports.  The target resolves to the documented
    object whose full name ends with it, the one nearest the current module when several
    do; a name that no documented object ends with (a stale ``preisach_ff.`` name) stays
    unresolved, and the nitpicky build fails on it.
    """
    if node.get('refdomain') != 'py':
        return None
    target = node['reftarget'].lstrip('.~')
    domain = env.get_domain('py')
    found = [name for name in domain.objects if name == target or name.endswith('.' + target)]
    if not found:
        return _resolve_undocumented(app, domain, node, target, contnode)
    context = (node.get('py:class') and f"{node.get('py:module')}.{node.get('py:class')}"
               or node.get('py:module') or '')

    def shared(name):
        return len(os.path.commonprefix([name, context]))

    best = max(shared(name) for name in found)
    nearest = [name for name in found if shared(name) == best]
    if len(nearest) != 1:
        return None
    obj = domain.objects[nearest[0]]
    return make_refnode(app.builder, node['refdoc'], obj.docname, obj.node_id, contnode,
                        nearest[0])


def _resolve_undocumented(app, domain, node, target, contnode):
    """
    Link a name that exists but has no entry of its own to its module's page.

    E.g. a constant without a doc comment or a helper outside ``__all__``.  The
    name is looked up for real: relative to the current module, else as written.
    """
    module = node.get('py:module') or ''
    for full in ([f'{module}.{target}'] if module else []) + [target]:
        parts = full.split('.')
        for cut in range(len(parts) - 1, 0, -1):
            modname = '.'.join(parts[:cut])
            if modname not in domain.modules:
                continue
            try:
                obj = importlib.import_module(modname)
                for attr in parts[cut:]:
                    obj = getattr(obj, attr)
            except (ImportError, AttributeError):
                break
            home = f"{getattr(obj, '__module__', '')}.{getattr(obj, '__qualname__', '')}"
            if home in domain.objects:      # a name re-exported by a package: its own entry
                entry = domain.objects[home]
                return make_refnode(app.builder, node['refdoc'], entry.docname, entry.node_id,
                                    contnode, full)
            entry = domain.modules[modname]
            return make_refnode(app.builder, node['refdoc'], entry.docname, entry.node_id,
                                contnode, full)
    return None


def setup(app):
    """Register the directives and the reference resolver."""
    _napoleon_skips_attributes()
    app.connect('missing-reference', resolve_suffix)
    app.add_directive('preisach-parameters', ParametersDirective)
    app.add_directive('preisach-topics', TopicsDirective)
    app.add_directive('preisach-channel-keys', ChannelKeysDirective)
    app.add_directive('preisach-exports', ExportsDirective)
    app.add_directive('preisach-api', ApiDirective)
    return {'parallel_read_safe': True, 'parallel_write_safe': True}
