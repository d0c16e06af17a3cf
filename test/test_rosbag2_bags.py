"""
Bags that rosbag2 itself wrote (``test/rosbag2_bags``, see its README): every topic reads.

Metadata versions 4 to 8, mcap and sqlite3, split; QoS text in ``metadata.yaml``
that differs from the files'; empty types, service events, types with no
definition, a serialization format that is not CDR.  The oracle of every count
is the storage file itself, read here without ``rosbags`` (the ``mcap``
library's summary, Python's ``sqlite3``), and the bag's ``metadata.yaml``; the
messages' values are checked against ``mcap_ros2``'s decoder.
"""

import math
import os
import shutil
import sqlite3

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
import numpy as np
from preisach_ff.io import recording
import pytest
import yaml

BAGS = os.path.join(os.path.dirname(os.path.abspath(__file__)), 'rosbag2_bags')
NAMES = sorted(n for n in os.listdir(BAGS) if os.path.isdir(os.path.join(BAGS, n)))

NO_DEFINITION = 'not installed and not stored in this sqlite3 bag'
#: The topics each bag cannot give, and a word of the reason (the rest must all read).
REFUSED = {
    'v4_sqlite3_wrong_rmw_test': {'/test_topic': 'wrong_format', '/array_topic': 'wrong_format'},
    'v6_mcap_wrong_rmw_test': {'/test_topic': 'wrong_format', '/array_topic': 'wrong_format'},
    'v5_sqlite3_convert_b': {'c_strings': NO_DEFINITION, 'a_empty': NO_DEFINITION},
    'v8_sqlite3_service_events': {'/test_service1/_service_event': NO_DEFINITION,
                                  '/test_service2/_service_event': NO_DEFINITION},
}


def listed(bag):
    """Return ``{topic: (type, count)}`` and the version of a bag's ``metadata.yaml``."""
    with open(os.path.join(bag, 'metadata.yaml')) as f:
        info = yaml.safe_load(f)['rosbag2_bagfile_information']
    return ({t['topic_metadata']['name']: (t['topic_metadata']['type'], t['message_count'])
             for t in info['topics_with_message_count']}, info['version'])


def stored_counts(bag):
    """Return ``{topic: messages}`` counted in the storage files, without ``rosbags``."""
    counts = {}
    for name in sorted(os.listdir(bag)):
        path = os.path.join(bag, name)
        if name.endswith('.mcap'):
            with open(path, 'rb') as f:
                summary = make_reader(f).get_summary()
            for channel_id, channel in summary.channels.items():
                n = summary.statistics.channel_message_counts.get(channel_id, 0)
                counts[channel.topic] = counts.get(channel.topic, 0) + n
        elif name.endswith('.db3'):
            with sqlite3.connect(f'file:{path}?mode=ro', uri=True) as db:
                for topic, n in db.execute(
                        'SELECT topics.name, COUNT(messages.id) FROM topics LEFT JOIN '
                        'messages ON messages.topic_id = topics.id GROUP BY topics.id'):
                    counts[topic] = counts.get(topic, 0) + n
    return counts


def same(ours, theirs):
    """Return whether a ``rosbags`` message equals an ``mcap_ros2`` one, field by field."""
    fields = getattr(ours, '__dataclass_fields__', None)
    if fields is not None:
        # (rosbags gives a type without fields the member rosidl adds in C)
        names = [n for n in fields if not n.startswith('_') and not n.isupper()
                 and n != 'structure_needs_at_least_one_member']
        return all(same(getattr(ours, n), getattr(theirs, n)) for n in names)
    if isinstance(theirs, (bytes, bytearray)):   # ``byte``: rosbags says int8, mcap_ros2 octets
        ours = [int(v) & 0xFF for v in np.atleast_1d(ours)]
        return ours == list(theirs)
    if isinstance(ours, (list, tuple, np.ndarray)):
        theirs = list(theirs)
        return len(ours) == len(theirs) and all(same(a, b) for a, b in zip(ours, theirs))
    if isinstance(ours, float) or isinstance(theirs, float):
        return ours == theirs or (math.isnan(ours) and math.isnan(theirs))
    return ours == theirs


@pytest.mark.parametrize('name', NAMES)
def test_every_topic_reads_its_count_or_is_refused_naming_its_type(name):
    bag = os.path.join(BAGS, name)
    topics, version = listed(bag)
    stored = stored_counts(bag)
    assert {t: c for t, (_, c) in topics.items()} == stored      # the oracle agrees itself
    read, messages = recording.read_messages(bag, list(topics))  # all at once
    assert read.version == version == int(name[1])
    assert read.storage == name.split('_')[1]
    want = REFUSED.get(name, {})
    assert set(read.refused) == set(want)
    for topic, (type_name, count) in topics.items():
        if topic in want:
            reason = read.refused[topic]
            assert want[topic] in reason and recording.storage.canonical_type(
                type_name) in reason, reason
            assert messages[topic] == []
        else:
            assert len(messages[topic]) == count, topic


@pytest.mark.parametrize('name', [n for n in NAMES if '_mcap_' in n and n not in REFUSED])
def test_the_values_are_those_of_an_independent_decoder(name):
    bag = os.path.join(BAGS, name)
    topics, _ = listed(bag)
    expected: dict[str, list] = {}
    factory = DecoderFactory()
    for file in sorted(f for f in os.listdir(bag) if f.endswith('.mcap')):
        with open(os.path.join(bag, file), 'rb') as f:
            for schema, channel, message in make_reader(f).iter_messages(log_time_order=True):
                if schema.data.strip() and b'\n---' in schema.data:
                    continue      # a service's definition: mcap_ros2 parses only messages
                decoded = factory.decoder_for('cdr', schema)(message.data)
                expected.setdefault(channel.topic, []).append((message.log_time, decoded))
    _, messages = recording.read_messages(bag, list(topics))
    checked = 0
    for topic, theirs in expected.items():
        ours = messages[topic]
        assert [t for t, _ in ours] == [t for t, _ in theirs], topic
        for (_, a), (_, b) in zip(ours, theirs):
            assert same(a, b), (topic, a, b)
            checked += 1
    assert checked == sum(len(v) for v in expected.values()) > 0


def test_service_events_and_empty_types_decode():
    _, messages = recording.read_messages(os.path.join(BAGS, 'v8_mcap_service_events'),
                                          ['/test_service1/_service_event'])
    events = [m for _, m in messages['/test_service1/_service_event']]
    # rosidl's event: info (ServiceEventInfo), at most one request and one response; a
    # request event (REQUEST_SENT 0, REQUEST_RECEIVED 1) carries the request, a response
    # event (RESPONSE_SENT 2, RESPONSE_RECEIVED 3) the response
    assert len(events) == 4 and {e.info.event_type for e in events} <= {0, 1, 2, 3}
    for e in events:
        assert (len(e.request), len(e.response)) == ((1, 0) if e.info.event_type < 2
                                                     else (0, 1))
    assert sorted(e.info.sequence_number for e in events) == [1, 1, 2, 2]
    _, messages = recording.read_messages(os.path.join(BAGS, 'v5_mcap_convert_a'),
                                          ['a_empty'])
    assert len(messages['a_empty']) == 100


def test_a_count_the_bag_lists_and_the_files_do_not_hold_is_an_error(tmp_path):
    bag = shutil.copytree(os.path.join(BAGS, 'v7_mcap_cdr_test'), tmp_path / 'bag')
    meta = bag / 'metadata.yaml'
    meta.write_text(meta.read_text().replace('message_count: 3', 'message_count: 5'))
    with pytest.raises(recording.RecordingError,
                       match=r'/test_topic \(test_msgs/msg/BasicTypes\): the bag lists 5 '
                             r'messages, 3 were read'):
        recording.read_messages(bag, ['/test_topic'])
    _, messages = recording.read_messages(bag, ['/array_topic'])    # the others still read
    assert len(messages['/array_topic']) == 4


def test_qos_text_in_metadata_is_not_identity(tmp_path):
    """A ``metadata.yaml`` whose QoS differs from the files' (here: none) reads the same."""
    for name in ('v7_mcap_cdr_test', 'v7_sqlite3_cdr_test'):
        bag = shutil.copytree(os.path.join(BAGS, name), tmp_path / name)
        meta = bag / 'metadata.yaml'
        doc = yaml.safe_load(meta.read_text())
        for topic in doc['rosbag2_bagfile_information']['topics_with_message_count']:
            topic['topic_metadata']['offered_qos_profiles'] = ''
        meta.write_text(yaml.safe_dump(doc))
        _, messages = recording.read_messages(bag, ['/test_topic', '/array_topic'])
        assert [len(messages[t]) for t in ('/test_topic', '/array_topic')] == [3, 4]
