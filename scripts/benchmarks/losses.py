"""
The samples a recording lacks, counted per topic against what the loop published.

The strict pairing of ``read_run`` expects a state per reference; a run with
``state_decimation`` publishes the state with every ``decimation``-th sample only
(docs/channels.md), so its losses are the recorded counts against these.
"""

import math

from preisach_ff.experiment.contract import TOPICS


def due(expected, decimation=1):
    """Return ``{role: messages}`` the loop publishes for ``expected`` references."""
    return {'reference': expected, 'commands': expected, 'output': expected,
            'state': math.ceil(expected / decimation)}


def missing(expected, decimation, counts):
    """Return ``{role: messages not recorded}`` from ``counts`` (``{topic: messages}``)."""
    return {role: n - counts.get(TOPICS[role].recorded, 0)
            for role, n in due(expected, decimation).items()}
