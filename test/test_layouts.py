"""
The viewer layouts name only topics and fields that a recording of the package has.

Every series of ``config/plotjuggler/*.xml`` and every message path of
``config/foxglove/*.json`` (plots, user scripts' inputs and the fields they read) is
looked up in a recording the package writes, decoded by the independent ``mcap_ros2``
reader: ``preisach-ff demo``'s (all of it, ``/diagnostics`` included) and, without ROS
processes, ``preisach-ff simulate``'s (everything but ``/diagnostics``, which only live
nodes publish).  PlotJuggler's series names are those of its ROS 2 parsers: a
JointState gives ``<topic>/<name>/position``, a DiagnosticArray
``<topic>/<hardware_id>/<status name>/<key>`` (numeric values only).
"""

import glob
import json
import os
import re
import subprocess
import sys
import xml.etree.ElementTree as ET

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
import pytest
import yaml

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PLOTJUGGLER = sorted(glob.glob(os.path.join(REPO, 'config', 'plotjuggler', '*.xml')))
FOXGLOVE = sorted(glob.glob(os.path.join(REPO, 'config', 'foxglove', '*.json')))
LIVE_ONLY = '/diagnostics'


def read_recording(path):
    """Return ``{topic: [decoded messages]}`` of an MCAP file."""
    out = {}
    with open(path, 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, _, msg in reader.iter_decoded_messages():
            out.setdefault(channel.topic, []).append(msg)
    return out


def plotjuggler_series(messages):
    """Return the numeric series names PlotJuggler's ROS 2 parsers make of a recording."""
    series = set()
    for topic, msgs in messages.items():
        for msg in msgs:
            if hasattr(msg, 'position') and hasattr(msg, 'effort'):        # JointState
                for field in ('position', 'velocity', 'effort'):
                    series.update(f'{topic}/{name}/{field}'
                                  for name, _ in zip(msg.name, getattr(msg, field)))
            elif hasattr(msg, 'status'):                                     # DiagnosticArray
                for status in msg.status:
                    prefix = (f'{topic}/{status.hardware_id}/{status.name}'
                              if status.hardware_id else f'{topic}/{status.name}')
                    series.add(f'{prefix}/level')
                    for kv in status.values:
                        try:
                            float(kv.value)
                        except ValueError:
                            continue
                        series.add(f'{prefix}/{kv.key}')
    return series


def plotjuggler_paths(path):
    """Return the recorded series a PlotJuggler layout names (derived ones resolved)."""
    root = ET.parse(path).getroot()
    snippets = {s.get('name'): s for s in root.iter('snippet')}
    named = []
    for curve in root.iter('curve'):
        named += [curve.get(key) for key in ('curve_x', 'curve_y') if curve.get(key)]
        if curve.get('curve_x') is None:
            named.append(curve.get('name'))
    out = set()
    for name in named:
        if name in snippets:
            snippet = snippets[name]
            out.add(snippet.findtext('linked_source'))
            out.update(v.text for v in snippet.find('additional_sources'))
        else:
            out.add(name)
    return out


def field(msg, path):
    """Return ``msg``'s value at a message path like ``position[1]`` or ``header.stamp``."""
    value = msg
    for part in path.split('.'):
        name, _, index = part.partition('[')
        value = getattr(value, name)
        if index:
            value = value[int(index.rstrip(']'))]
    return value


def split_path(value, topics):
    """Split a Foxglove message path into (topic, field path) on the longest known topic."""
    topic = max((t for t in topics if value.startswith(t + '.')), key=len, default=None)
    assert topic is not None, f'{value}: no such topic (known: {sorted(topics)})'
    return topic, value[len(topic) + 1:]


def check_foxglove(path, messages, skip=()):
    """Assert every topic and field of a Foxglove layout against ``messages``."""
    doc = json.load(open(path))
    assert isinstance(doc['layout'], (str, dict)) and doc['configById']
    scripts = {}
    for script in doc['userNodes'].values():
        source = script['sourceCode']
        inputs = json.loads(re.search(r'export const inputs = (\[.*?\]);', source).group(1))
        output = re.search(r'export const output = "([^"]+)";', source).group(1)
        fields = re.search(r'type Output = \{(.*?)\};', source, re.S).group(1)
        scripts[output] = set(re.findall(r'(\w+)\??:', fields))
        for topic in inputs:
            if topic in skip:
                continue
            assert topic in messages, f'{path}: script input {topic} is not recorded'
            msg = messages[topic][0]
            for used in set(re.findall(r'\bmsg\.([\w.]+(?:\[\d+\])?)', source)):
                field(msg, used)
            if hasattr(msg, 'status'):
                for used in set(re.findall(r'\bstatus\.(\w+)', source)):
                    getattr(msg.status[0], used)
                keys = {kv.key for m in messages[topic] for s in m.status for kv in s.values}
                for key in re.findall(r'kv\.key === "([\w.]+)"', source):
                    assert key in keys, f'{path}: no diagnostics value {key}'
    topics = set(messages) | set(scripts) | set(skip)
    checked = 0
    for panel_id, config in doc['configById'].items():
        if panel_id.startswith('DiagnosticSummary!'):
            assert config['topicToRender'] in topics
        paths = list(config.get('paths', []))
        if config.get('xAxisVal') == 'custom':
            paths.append(config['xAxisPath'])
        for item in paths:
            topic, rest = split_path(item['value'], topics)
            if topic in skip:
                continue
            if topic in scripts:
                assert rest in scripts[topic], f'{item["value"]}: the script makes no {rest}'
            else:
                msg = messages[topic][0]
                assert isinstance(field(msg, rest), float), item['value']
                named = re.search(r'\(([^)]+)\)', item.get('label', ''))
                index = re.fullmatch(r'position\[(\d+)\]', rest)
                if named and index:        # the label says which JointState entry it plots
                    assert msg.name[int(index.group(1))] == named.group(1), item
            checked += 1
    return checked


def check_all(messages, skip=()):
    assert PLOTJUGGLER and FOXGLOVE
    series = plotjuggler_series(messages)
    for path in PLOTJUGGLER:
        wanted = {p for p in plotjuggler_paths(path)
                  if not any(p.startswith(s + '/') for s in skip)}
        assert len(wanted) >= 5
        missing = sorted(wanted - series)
        assert not missing, f'{path}: not in the recording: {missing}; it has {sorted(series)}'
    for path in FOXGLOVE:
        assert check_foxglove(path, messages, skip) >= 5


def test_plotjuggler_series_names_follow_its_parsers():
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from sensor_msgs.msg import JointState
    diag = DiagnosticArray(status=[DiagnosticStatus(name='n: messages', hardware_id='/n',
                                                    values=[KeyValue(key='lost', value='3'),
                                                            KeyValue(key='s', value='x')])])
    series = plotjuggler_series({'/js': [JointState(name=['a'], position=[1.0])],
                                 '/diagnostics': [diag]})
    assert series == {'/js/a/position', '/diagnostics//n/n: messages/level',
                      '/diagnostics//n/n: messages/lost'}


def test_layouts_match_an_offline_recording(tmp_path):
    with open(os.path.join(REPO, 'config', 'demo.yaml')) as f:
        doc = yaml.safe_load(f)
    doc['reference_generator']['ros__parameters']['duration'] = 0.2
    config = tmp_path / 'short.yaml'
    config.write_text(yaml.safe_dump(doc))
    proc = subprocess.run([sys.executable, '-m', 'preisach_ff.app.cli', 'simulate',
                           str(config), '--out', str(tmp_path / 'run'), '--quiet',
                           '--figures', 'none'],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    messages = read_recording(tmp_path / 'run' / 'run.mcap')
    assert LIVE_ONLY not in messages
    check_all(messages, skip=(LIVE_ONLY,))


@pytest.mark.ros
def test_layouts_match_a_demo_recording(demo_run):
    proc = demo_run.proc              # conftest: the demo run test_demo.py accounts for
    assert proc.returncode == 0, proc.stdout + proc.stderr      # nothing lost, nothing cut
    messages = read_recording(demo_run.out / 'demo.mcap')
    assert LIVE_ONLY in messages
    check_all(messages)


def test_layouts_are_installed_to_share():
    import setuptools  # noqa: F401  (first: distutils is then setuptools' own)
    from distutils.core import run_setup
    cwd = os.getcwd()
    os.chdir(REPO)
    try:
        dist = run_setup('setup.py', stop_after='init')
    finally:
        os.chdir(cwd)
    installed = {os.path.join(target, os.path.basename(f))
                 for target, files in dist.data_files for f in files}
    for path in PLOTJUGGLER + FOXGLOVE:
        rel = os.path.relpath(path, REPO)
        assert os.path.join('share', 'preisach_ff', rel) in installed, rel
