"""
The YAML dialect of ROS 2 parameters files: plain scalars typed as ROS 2 types them.

ROS 2's parser (``rcl_yaml_param_parser``) reads ``y``/``n``/``on``/``off`` and their
spellings as booleans and every mapping key as a name; PyYAML would read ``y`` as a
string and ``y:`` as a boolean key.  :func:`load` reads and :func:`dump` writes a
document the way ROS 2 reads it.
"""

import re
from typing import Any, IO

import yaml

__all__ = ['ROS_BOOLEANS', 'YAMLError', 'load', 'dump']

#: The error :func:`load` raises for text that is not YAML.
YAMLError = yaml.YAMLError

#: Plain scalars that ROS 2's parameters-file parser (rcl_yaml_param_parser) reads as
#: booleans; PyYAML reads ``y``/``n`` as strings, so both loaders are taught the same.
ROS_BOOLEANS = {v: True for v in (
    'y', 'Y', 'yes', 'Yes', 'YES', 'true', 'True', 'TRUE', 'on', 'On', 'ON')}
ROS_BOOLEANS.update((v, False) for v in ('n', 'N', 'no', 'No', 'NO', 'false', 'False',
                                         'FALSE', 'off', 'Off', 'OFF'))


class _RosLoader(yaml.SafeLoader):
    """A YAML loader that types plain scalars as ROS 2 does (``y`` is a boolean)."""

    def construct_yaml_bool(self, node):
        """Return the boolean of a plain scalar in :data:`ROS_BOOLEANS`."""
        return ROS_BOOLEANS[self.construct_scalar(node)]

    def construct_mapping(self, node, deep=False):
        """Return a mapping whose keys are names, as ROS 2 reads them (``y:`` is ``'y'``)."""
        self.flatten_mapping(node)
        return {key.value if isinstance(key, yaml.ScalarNode)
                else self.construct_object(key, deep=deep):
                self.construct_object(value, deep=deep) for key, value in node.value}


_RosLoader.add_constructor('tag:yaml.org,2002:bool', _RosLoader.construct_yaml_bool)
_RosLoader.add_implicit_resolver(
    'tag:yaml.org,2002:bool', re.compile('^(?:' + '|'.join(ROS_BOOLEANS) + ')$'),
    list('yYnNtTfFoO'))


class _RosDumper(yaml.SafeDumper):
    """A YAML dumper that quotes every string ROS 2 would read as a boolean."""

    def represent_str(self, data):
        """Represent ``data``, single-quoted when it is one of :data:`ROS_BOOLEANS`."""
        style = "'" if data in ROS_BOOLEANS else None
        return self.represent_scalar('tag:yaml.org,2002:str', data, style=style)


_RosDumper.add_representer(str, _RosDumper.represent_str)


def load(stream: str | IO[str]) -> Any:
    """Return the document of ``stream`` (text or file) as ROS 2 types it; :data:`YAMLError`."""
    return yaml.load(stream, Loader=_RosLoader)


def dump(doc: Any, stream: IO[str]) -> None:
    """Write ``doc`` to ``stream`` so that ROS 2 reads it back the same (block style)."""
    yaml.dump(doc, stream, Dumper=_RosDumper, sort_keys=False, default_flow_style=None)
