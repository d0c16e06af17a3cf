"""
rosbag2 bags written by ``rosbags``: the independent oracle of the project's readers.

A recording's messages are read with the ``mcap`` library (not
:mod:`preisach_ff.io`) and written again by ``rosbags.rosbag2.Writer`` as a bag of
each kind a user may have: mcap or sqlite3 storage, plain, split into two files,
with file compression or with message compression (zstd).  ``rosbags`` writes one
file per bag; a split bag is two bags of half the messages each, their storage
files moved into one directory and their ``metadata.yaml`` joined as rosbag2
joins the files of a split bag (files in order, counts summed).
"""

import os
import shutil

import yaml

#: Storage plugins and layouts of :func:`write_bag`.
STORAGES = ('mcap', 'sqlite3')
LAYOUTS = ('plain', 'split', 'file', 'message')


def messages_of(path):
    """Return ``[(topic, type, log_time_ns, cdr bytes)]`` of an MCAP file, in log-time order."""
    from mcap.reader import make_reader
    with open(path, 'rb') as f:
        return [(channel.topic, schema.name, message.log_time, message.data)
                for schema, channel, message in make_reader(f).iter_messages(
                    log_time_order=True)]


def _write(dest, messages, topics, storage, layout):
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
    from rosbags.typesys import get_typestore, Stores
    store = get_typestore(Stores.ROS2_JAZZY)
    writer = Writer(dest, version=9, storage_plugin=StoragePlugin[storage.upper()])
    if layout in ('file', 'message'):
        writer.set_compression(CompressionMode[layout.upper()], CompressionFormat.ZSTD)
    with writer:
        connections = {topic: writer.add_connection(topic, type_name, typestore=store)
                       for topic, type_name in topics.items()}
        for topic, _, log_time, data in messages:
            writer.write(connections[topic], log_time, data)


def write_bag(dest, messages, storage='mcap', layout='plain'):
    """Write ``messages`` (see :func:`messages_of`) as a bag directory ``dest``; return it."""
    dest = os.fspath(dest)
    topics = {topic: type_name for topic, type_name, _, _ in messages}
    if layout != 'split':
        _write(dest, messages, topics, storage, layout)
        return dest
    half = len(messages) // 2
    second = dest + '_second'
    _write(dest, messages[:half], topics, storage, 'plain')
    _write(second, messages[half:], topics, storage, 'plain')
    docs = []
    for bag in (dest, second):
        with open(os.path.join(bag, 'metadata.yaml')) as f:
            docs.append(yaml.safe_load(f)['rosbag2_bagfile_information'])
    first, other = docs
    for name in other['relative_file_paths']:
        shutil.move(os.path.join(second, name), os.path.join(dest, name))
    shutil.rmtree(second)
    counts = {t['topic_metadata']['name']: t for t in first['topics_with_message_count']}
    for entry in other['topics_with_message_count']:
        counts[entry['topic_metadata']['name']]['message_count'] += entry['message_count']
    start = min(d['starting_time']['nanoseconds_since_epoch'] for d in docs)
    end = max(d['starting_time']['nanoseconds_since_epoch'] + d['duration']['nanoseconds']
              for d in docs)
    first.update(relative_file_paths=first['relative_file_paths'] + other['relative_file_paths'],
                 files=first['files'] + other['files'],
                 message_count=first['message_count'] + other['message_count'],
                 starting_time={'nanoseconds_since_epoch': start},
                 duration={'nanoseconds': end - start})
    with open(os.path.join(dest, 'metadata.yaml'), 'w') as f:
        yaml.safe_dump({'rosbag2_bagfile_information': first}, f)
    return dest


#: The offered QoS of a topic as rosbag2 wrote it before metadata version 9 (rmw enum
#: values, infinite durations), e.g. in rosbag2's own test bags of version 8.
OLD_QOS = ('- history: 3\n  depth: 0\n  reliability: 1\n  durability: 2\n  deadline:\n'
           '    sec: 9223372036\n    nsec: 854775807\n  lifespan:\n    sec: 9223372036\n'
           '    nsec: 854775807\n  liveliness: 1\n  liveliness_lease_duration:\n'
           '    sec: 9223372036\n    nsec: 854775807\n  avoid_ros_namespace_conventions: false')

#: The keys each metadata version added (rosbag2's ``rosbag2_storage/yaml.hpp``).
_ADDED = {5: ('files',), 6: ('custom_data',), 8: ('ros_distro',)}


def as_release(bag, version, qos=None):
    """
    Rewrite a bag's ``metadata.yaml`` as rosbag2 of metadata ``version`` (4 to 9) wrote it.

    Keys a later version added are dropped (``type_description_hash`` before 7); the
    topics' ``offered_qos_profiles`` become ``qos`` (default: :data:`OLD_QOS` before
    version 9, ``''`` for 9), which differs from the QoS text the storage files keep.
    """
    path = os.path.join(os.fspath(bag), 'metadata.yaml')
    with open(path) as f:
        doc = yaml.safe_load(f)
    info = doc['rosbag2_bagfile_information']
    info['version'] = version
    for since, keys in _ADDED.items():
        if version < since:
            for key in keys:
                info.pop(key, None)
    for topic in info['topics_with_message_count']:
        meta = topic['topic_metadata']
        meta['offered_qos_profiles'] = qos if qos is not None else (
            OLD_QOS if version < 9 else '')
        if version < 7:
            meta.pop('type_description_hash', None)
    with open(path, 'w') as f:
        yaml.safe_dump(doc, f)
    return bag
