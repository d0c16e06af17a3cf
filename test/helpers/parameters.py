"""
Parameters of the nodes under test: a parameters file after ``config/demo.yaml``, live changes.

Shared by the node tests (``test_nodes``, ``test_channels``, ``test_live_swap``, ...).
"""

import os

from helpers.ros_harness import REPO_ROOT
from rcl_interfaces.msg import Parameter as ParameterMsg, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
import yaml

DEMO = os.path.join(REPO_ROOT, 'config', 'demo.yaml')


def write_params(path, shared=None, **sections):
    """
    Write a parameters file derived from config/demo.yaml.

    Mesh 100 to be quick; a reference queue of 1000 so that a busy machine
    delays references instead of dropping them.
    """
    with open(DEMO) as f:
        doc = yaml.safe_load(f)
    doc['/**']['ros__parameters'].update({'mesh': 100, **(shared or {})})
    doc['compensator']['ros__parameters']['reference_depth'] = 1000
    for node, values in sections.items():
        doc.setdefault(node, {'ros__parameters': {}})['ros__parameters'].update(values)
    with open(path, 'w') as f:
        yaml.safe_dump(doc, f)
    return path


def parameter(name, value):
    """Return the ``rcl_interfaces/Parameter`` setting ``name`` to ``value`` (typed by it)."""
    if isinstance(value, str):
        pv = ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=value)
    elif isinstance(value, int):
        pv = ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=value)
    elif isinstance(value, list):
        pv = ParameterValue(type=ParameterType.PARAMETER_DOUBLE_ARRAY, double_array_value=value)
    else:
        pv = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value)
    return ParameterMsg(name=name, value=pv)


def set_params(harness, *pairs):
    """Set ``(name, value)`` pairs on the running compensator; return the results."""
    results = harness.call(SetParameters, '/compensator/set_parameters',
                           SetParameters.Request(parameters=[parameter(*p) for p in pairs]))
    assert results is not None
    return results.results
