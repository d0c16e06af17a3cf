#!/usr/bin/env python3
"""
Benchmark reading and writing recordings: ``rosbags`` against the ``mcap`` library.

A 60 s, 1 kHz closed-loop run of one channel (240 004 messages: reference,
commands, state, output; zstd chunks of 1 MB, as the recorder writes them) is
written with :func:`preisach_ff.io.recording.write_run`.  Reading: the
three topics ``analyze`` decodes, into the nodes' in-place codec, through
``rosbags`` (what :func:`~preisach_ff.io.recording.read_run` does) and through
``mcap.reader`` (the storage layer before), best of ``--repeat``.  Writing: the
cost per message of :class:`~preisach_ff.io.recording.McapWriter` (the
recorder's writer) and of ``rosbags.rosbag2.Writer`` with mcap storage.
"""

import argparse
import os
import tempfile
import time

import numpy as np
from preisach_ff.experiment.run import Run
from preisach_ff.io import recording
from preisach_ff.io.cdr import JointStateCodec

TOPICS = ('/reference', '/compensator/state', '/output')


def _run(seconds, rate=1000.0):
    t = np.arange(int(seconds * rate) + 1) / rate
    r = np.sin(2 * np.pi * t)[:, None]
    return Run(['actuator'], t, r, 0.9 * r, 0.99 * r, 0.98 * r, None, {})


def _decode_all(items):
    """Decode JointState bytes with the nodes' codec; return the count."""
    codecs, count = {}, 0
    for topic, data in items:
        codec = codecs.get(topic)
        if codec is None:
            names = (['actuator/command', 'actuator/model_output', 'actuator/error']
                     if topic == '/compensator/state' else ['actuator'])
            codec = codecs[topic] = JointStateCodec(names)
        count += codec.decode(data) is not None
    return count


def read_rosbags(path):
    from rosbags.rosbag2 import Reader
    with Reader(path) as reader:
        connections = [c for c in reader.connections if c.topic in TOPICS]
        return _decode_all((c.topic, data) for c, _, data in reader.messages(connections))


def read_mcap(path):
    from mcap.reader import make_reader
    with open(path, 'rb') as f:
        return _decode_all((channel.topic, message.data) for _, channel, message in
                           make_reader(f).iter_messages(topics=list(TOPICS),
                                                        log_time_order=True))


def read_project(path):
    return len(recording.read_run(path).t) * 3


def _best(function, path, repeat):
    times, count = [], None
    for _ in range(repeat):
        start = time.perf_counter()
        count = function(path)
        times.append(time.perf_counter() - start)
    return min(times), count


def write_costs(messages):
    """Return ``{writer: microseconds per message}`` for the same CDR messages."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import get_typestore, Stores
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        with recording.McapWriter(os.path.join(tmp, 'own.mcap')) as writer:
            for topic, type_name, _, _ in messages[:4]:
                writer.add_channel(topic, type_name)
            for topic, _, log_time, data in messages:
                writer.write(topic, data, log_time)
        out['preisach_ff McapWriter'] = (time.perf_counter() - start) / len(messages) * 1e6
        store = get_typestore(Stores.ROS2_JAZZY)
        start = time.perf_counter()
        with Writer(os.path.join(tmp, 'bag'), version=9,
                    storage_plugin=StoragePlugin.MCAP) as writer:
            connections = {topic: writer.add_connection(topic, type_name, typestore=store)
                           for topic, type_name, _, _ in messages[:4]}
            for topic, _, log_time, data in messages:
                writer.write(connections[topic], log_time, data)
        out['rosbags Writer (mcap)'] = (time.perf_counter() - start) / len(messages) * 1e6
    return out


def main(argv=None):
    """Print the two tables."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    parser.add_argument('--seconds', type=float, default=60.0)
    parser.add_argument('--repeat', type=int, default=3, help='best of this many reads')
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        path = recording.write_run(os.path.join(tmp, 'run.mcap'), _run(args.seconds))
        from mcap.reader import make_reader
        with open(path, 'rb') as f:
            summary = make_reader(f).get_summary()
            messages = [(channel.topic, schema.name, message.log_time, message.data)
                        for schema, channel, message in make_reader(f).iter_messages(
                            log_time_order=True)]
        total = summary.statistics.message_count
        print(f'{args.seconds:g} s at 1 kHz: {total} messages, {os.path.getsize(path)} bytes')
        print('\n| reading the 3 analyzed topics | best of '
              f'{args.repeat} (s) | messages decoded |\n|---|---:|---:|')
        for name, function in (('rosbags Reader + codec', read_rosbags),
                               ('mcap make_reader + codec', read_mcap),
                               ('preisach_ff read_run (rosbags, codec, pairing)',
                                read_project)):
            seconds, count = _best(function, path, args.repeat)
            print(f'| {name} | {seconds:.3f} | {count} |')
    print('\n| writing | us per message |\n|---|---:|')
    for name, micros in write_costs(messages).items():
        print(f'| {name} | {micros:.1f} |')


if __name__ == '__main__':
    main()
