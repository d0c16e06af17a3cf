#!/usr/bin/env python3
"""
Run the closed loop split over four processes, started in any order, N times in a row.

Each run starts the compensator, the plant simulator, the recorder and the
reference generator as separate processes (``python -m preisach_ff.ros.<node>``
with the parameters file, default ``config/demo.yaml``) in a random order with no
pause between them; the generator waits for the whole loop (``wait_for:
['/reference', '/commands', '/compensator/state', '/output']``, ``wait_timeout``
120 s).  Once the recorder's ``/diagnostics`` count every sample of ``/output``
and ``/compensator/state`` (or nothing more came for 5 s), every process is
stopped with SIGINT and the recording is paired by stamp as ``preisach-ff
analyze`` pairs it: the samples missing (references, commands, outputs) per run,
and how many samples of the grid (from the first stamp the generator logs) came
before the first complete one -- what a loop that starts unconnected loses.

``--netns`` (root) runs it across two network namespaces as two hosts, as in
issue 26: ``pff26a`` (the compensator, 10.226.0.1) and ``pff26b`` (plant,
recorder, generator, 10.226.0.2), joined by a veth pair with a multicast route,
``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET`` and ``FASTDDS_BUILTIN_TRANSPORTS=UDPv4``
(no shared memory: every sample between the "hosts" crosses the veth link); the
namespaces are removed afterwards.  Without it all four run on localhost.  Exit
status 0 when no run missed a sample.  ``--no-wait`` is the control: the generator
waits only for ``min_subscribers`` on ``/reference``, as before issue 26.  Stopped by
SIGINT, SIGTERM or SIGHUP it stops the run's processes and exits with ``128 + signal``;
killed, they stop by themselves (:mod:`preisach_ff.app.processes`).

Example::

    .venv/bin/python scripts/split_loop.py 10 --netns
"""

import argparse
import json
import os
import random
import re
import subprocess
import sys
import tempfile
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)

from preisach_ff.app import processes  # noqa: E402
from preisach_ff.experiment import build, params_file  # noqa: E402
from preisach_ff.experiment.contract import DIAGNOSTICS, TOPICS  # noqa: E402
from preisach_ff.io import recording as recordings  # noqa: E402

LOOP = [TOPICS[role].recorded for role in ('reference', 'commands', 'state', 'output')]
#: Where each node runs with --netns: host A the compensator, host B the rest.
HOSTS = {'compensator': 'a', 'plant_simulator': 'b', 'recorder': 'b',
         'reference_generator': 'b'}
NETNS = {'a': ('pff26a', 'pff26va', '10.226.0.1'), 'b': ('pff26b', 'pff26vb', '10.226.0.2')}
_FIRST_STAMP = re.compile(r'first stamp (\d+) ns')
#: Seconds without a new recorded sample that end a run's wait.
QUIET_S = 5.0


def parse_args(argv=None):
    """Return the parsed command line."""
    p = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    p.add_argument('runs', type=int, nargs='?', default=10, help='number of runs (default 10)')
    p.add_argument('--netns', action='store_true',
                   help='two network namespaces as two hosts (needs root)')
    p.add_argument('--config', default=os.path.join(REPO, 'config', 'demo.yaml'),
                   help='parameters file (default config/demo.yaml)')
    p.add_argument('--out', default=None, help='directory of the recordings and logs')
    p.add_argument('--seed', type=int, default=None, help='seed of the start orders')
    p.add_argument('--no-wait', action='store_true',
                   help="the control: the generator waits for no topic (wait_for: [''])")
    p.add_argument('--watch', type=int, metavar='N', help=argparse.SUPPRESS)
    return p.parse_args(argv)


def _ip(*args):
    subprocess.run(['ip', *args], check=True)


def netns_up():
    """Create the two namespaces joined by a veth pair (addresses only inside them)."""
    netns_down()
    (a, va, _), (b, vb, _) = NETNS['a'], NETNS['b']
    _ip('netns', 'add', a)
    _ip('netns', 'add', b)
    _ip('link', 'add', va, 'type', 'veth', 'peer', 'name', vb)
    for ns, dev, address in NETNS.values():
        _ip('link', 'set', dev, 'netns', ns)
        _ip('-n', ns, 'addr', 'add', f'{address}/24', 'dev', dev)
        _ip('-n', ns, 'link', 'set', dev, 'up')
        _ip('-n', ns, 'link', 'set', 'lo', 'up')
        _ip('-n', ns, 'route', 'add', '224.0.0.0/4', 'dev', dev)


def netns_down():
    """Remove the namespaces (the veth pair goes with them)."""
    for ns, _, _ in NETNS.values():
        subprocess.run(['ip', 'netns', 'del', ns], stderr=subprocess.DEVNULL)


def link_bytes():
    """Return the bytes host A's end of the veth pair sent and received so far."""
    ns, dev, _ = NETNS['a']
    doc = json.loads(subprocess.run(['ip', '-j', '-s', '-n', ns, 'link', 'show', 'dev', dev],
                                    check=True, capture_output=True, text=True).stdout)
    stats = doc[0]['stats64']
    return stats['tx']['bytes'], stats['rx']['bytes']


def watch(samples, timeout=600.0):
    """
    Wait (in the domain of the environment) until the recorder counts ``samples``.

    Of ``/output`` and ``/compensator/state``, recorded or lost; or no change for
    :data:`QUIET_S` once something was recorded.  Exit status 0, 1 on timeout.
    """
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    rclpy.init()
    node = rclpy.create_node('split_loop_watch')
    counts = {}

    def on_report(msg):
        for status in msg.status:
            if status.hardware_id == '/recorder':
                values = {kv.key: kv.value for kv in status.values}
                counts.update({t: int(values.get(f'recorded.{t}', 0))
                               + int(values.get(f'lost.{t}', 0)) for t in LOOP[2:]})
    node.create_subscription(DiagnosticArray, DIAGNOSTICS, on_report, 10)
    start = changed = time.monotonic()
    last = None
    while time.monotonic() - start < timeout:
        rclpy.spin_once(node, timeout_sec=0.2)
        now = dict(counts)
        if now != last:
            last, changed = now, time.monotonic()
        if now and min(now.values()) >= samples:
            return 0
        if now and max(now.values()) > 0 and time.monotonic() - changed > QUIET_S:
            return 0
    return 1


def one_run(k, args, order, out, samples):
    """Start the four nodes in ``order``; wait; stop; return the loss counts."""
    domain = processes.pick_domain_id()
    env = processes.ros_environment(domain, os.path.join(out, f'ros_home{k}'))
    if args.netns:
        env.update(ROS_AUTOMATIC_DISCOVERY_RANGE='SUBNET', FASTDDS_BUILTIN_TRANSPORTS='UDPv4')
    recording = os.path.join(out, f'run{k}.mcap')
    overrides = os.path.join(out, f'overrides{k}.yaml')
    with open(overrides, 'w') as f:
        params_file.dump_file({
            'reference_generator': {'ros__parameters': {
                'wait_for': [''] if args.no_wait else LOOP, 'wait_timeout': 120.0}},
            'recorder': {'ros__parameters': {'output': recording,
                                             'experiment': os.path.abspath(args.config)}}},
            f)

    def command(argv, node):
        return ['ip', 'netns', 'exec', NETNS[HOSTS[node]][0], *argv] if args.netns else argv
    procs = {}
    try:
        procs['watch'] = processes.start(command([sys.executable, os.path.abspath(__file__),
                                                  '--watch', str(samples)], 'recorder'), env,
                                         os.path.join(out, f'watch{k}.log'))
        for node in order:          # no pause between the starts
            procs[node] = processes.start(command(
                [sys.executable, '-m', f'preisach_ff.ros.{node}_node', '--ros-args',
                 '--params-file', args.config, '--params-file', overrides], node),
                env, os.path.join(out, f'{node}{k}.log'))
        generator = procs['reference_generator'].wait(timeout=600)
        watched = procs['watch'].wait(timeout=900)
    finally:    # a stop (processes.Stopped) or a timeout stops them all, the recorder last
        codes = {node: processes.stop(procs[node]) for node in
                 ('watch', 'reference_generator', 'compensator', 'plant_simulator',
                  'recorder') if node in procs}
    codes['reference_generator'], codes['watch'] = generator, watched
    try:
        run = recordings.read_run(recording)
    except recordings.RecordingError as err:     # e.g. not one output recorded
        print(f'run {k + 1}: {err}')
        return None, codes, samples
    return run.losses, codes, _start_misses(run, os.path.join(
        out, f'reference_generator{k}.log'), args.rate)


def _start_misses(run, generator_log, rate):
    """Return the grid samples before the first complete one (the generator logs ``t0``)."""
    with open(generator_log) as f:
        found = _FIRST_STAMP.search(f.read())
    if found is None or not len(run.t):
        return None
    return round((run.stamp0_ns - int(found.group(1))) * rate / 1e9)


def main(argv=None):
    """Run the loop ``runs`` times; print one line per run; exit 0 when none missed a sample."""
    args = parse_args(argv)
    if args.watch is not None:
        return watch(args.watch)
    generator = params_file.load_config(args.config)['reference_generator']
    samples, args.rate = build.sample_count(generator), generator['rate']
    out = args.out or tempfile.mkdtemp(prefix='split_loop_')
    os.makedirs(out, exist_ok=True)
    rng = random.Random(args.seed)
    if args.netns:
        netns_up()
    where = ('two network namespaces (compensator | plant, recorder, generator), UDPv4, '
             'SUBNET' if args.netns else 'localhost')
    print(f'{args.runs} runs of {samples} samples on {where}; logs and recordings in {out}')
    failed = late_start = 0
    try:
        with processes.supervising():
            failed, late_start = _runs(args, rng, out, samples)
    except processes.Stopped as stop:
        print(f'split_loop: {stop}; logs and recordings in {out}', file=sys.stderr)
        return stop.status
    finally:
        if args.netns:
            netns_down()
    print(f'{args.runs - failed} of {args.runs} runs without a missing sample; '
          f'{args.runs - late_start} of {args.runs} complete from the first sample')
    return 1 if failed else 0


def _runs(args, rng, out, samples):
    """Run the loop ``args.runs`` times; print a line per run; return (failed, late starts)."""
    failed = late_start = 0
    for k in range(args.runs):
        order = rng.sample(sorted(HOSTS), len(HOSTS))
        started = time.monotonic()
        before = link_bytes() if args.netns else None
        pairing, codes, start = one_run(k, args, order, out, samples)
        link = '' if before is None else ('; link A->B {:.0f} kB, B->A {:.0f} kB'.format(
            *((b - a) / 1e3 for a, b in zip(before, link_bytes()))))
        bad = pairing is None or pairing.missing or any(codes.values()) \
            or pairing.references != samples
        failed += bool(bad)
        late_start += bool(start)
        counts = 'nothing paired' if pairing is None else (
            f'{pairing.references} references; missing {pairing.missing_references} '
            f'references, {pairing.missing_commands} commands, '
            f'{pairing.missing_outputs} outputs')
        print(f'run {k + 1}: {" ".join(order)}: {counts}; {start} before the first '
              f'complete sample; exit {codes}; '
              f'{time.monotonic() - started:.1f} s{link}' + ('  FAILED' if bad else ''),
              flush=True)
    return failed, late_start


if __name__ == '__main__':
    raise SystemExit(main())
