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
