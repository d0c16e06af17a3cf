"""
The channels of one record fitted on several processes (``preisach-ff identify --jobs``).

:func:`map_channels` calls ``work(name, *arrays, *extra, *common)`` for every
channel and yields ``(name, result)`` in the channels' order, with a progress
bar over the channels (on a terminal).  With one job, or one channel, it runs
in this process; with more, on ``jobs`` worker processes
(``concurrent.futures.ProcessPoolExecutor``, which, unlike
``multiprocessing.Pool``, raises instead of waiting forever when a worker dies,
e.g. killed for memory), each fitting one channel at a time.

Memory: the channels' arrays are written once into one file of a temporary
directory, which every worker maps (``np.memmap``) and from which it copies only
the channel it fits: the record is in memory once (shared page cache), not once
a process, and a task carries only its channel's offsets and ``extra`` (a prior,
notes) over the pipe; a result comes back as ``work`` returns it.

Threads: a worker limits every BLAS and OpenMP pool to one thread
(``threadpoolctl``) and numba to one (``NUMBA_NUM_THREADS``, set before numba
loads): ``jobs`` workers keep ``jobs`` cores busy, not more.

Identical results: a channel's fit is the same computation on the same float64
values on one BLAS thread with any ``jobs``, so its files are byte for byte
those of ``--jobs 1`` (``scripts/benchmark_identify_parallel.py`` compares them).

Start method ``spawn``: a worker starts as a fresh interpreter, never as a fork
of a process that may hold threads (tqdm's monitor, BLAS pools, an rclpy
executor) and their locks; it costs a worker some 1-2 s of imports once, small
against the second or so a channel takes.  ROS-free.
"""

import argparse
import os
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from typing import Any, Callable, Iterator, Mapping, Sequence

import numpy as np

__all__ = ['map_channels', 'jobs_argument', 'default_jobs']

#: The arrays of a channel: ``(offset, shape, dtype)`` in the shared file, or None.
_Spec = tuple[int, tuple[int, ...], str] | None

#: The worker's map of the shared file (set by :func:`_start_worker`).
_RECORD: np.memmap | None = None


def default_jobs() -> int:
    """Return the cores this process may run on (its CPU affinity, else the machine's)."""
    if hasattr(os, 'sched_getaffinity'):
        return max(1, len(os.sched_getaffinity(0)))
    return max(1, os.cpu_count() or 1)


def jobs_argument(text: str) -> int:
    """Parse ``--jobs``: a whole number of processes >= 1 (argparse's ``type``)."""
    try:
        jobs = int(text)
    except ValueError:
        jobs = 0
    if jobs < 1:
        raise argparse.ArgumentTypeError(
            f'needs a whole number of processes >= 1 (e.g. {default_jobs()}, the cores '
            f'here), got {text!r}')
    return jobs


def map_channels(work: Callable[..., Any],
                 arrays: Mapping[str, Sequence[np.ndarray | None]],
                 extra: Mapping[str, Sequence[Any]], common: Sequence[Any] = (),
                 jobs: int | None = None, unit: str = 'channel') -> Iterator[tuple[str, Any]]:
    """
    Yield ``(name, work(name, *arrays[name], *extra[name], *common))`` in channel order.

    ``work`` is a module-level function (the workers import it); ``arrays`` the
    channel's numpy arrays (or None), shared through one mapped file with
    ``jobs`` > 1; ``extra`` and ``common`` picklable values.  ``jobs`` (default
    :func:`default_jobs`) is capped at the number of channels; 1 runs here.
    An exception of ``work`` is raised here, for the first channel in order
    that raised, once the channels already running end (the rest are
    cancelled).
    """
    names = list(arrays)
    jobs = min(default_jobs() if jobs is None else int(jobs), len(names))
    if jobs < 1 and names:
        raise ValueError(f'jobs must be >= 1, got {jobs}')
    if jobs <= 1:
        results = ((name, work(name, *arrays[name], *extra[name], *common)) for name in names)
    else:
        results = _pooled(work, arrays, extra, common, jobs)
    yield from _progress(results, len(names), unit)


def _progress(results, total, unit):
    """Wrap the results in a progress bar over the channels (a terminal's, several only)."""
    if total < 2:
        return results
    from tqdm import tqdm
    return tqdm(results, total=total, unit=unit, mininterval=0.5, disable=None,
                file=sys.stderr)


def _pooled(work, arrays, extra, common, jobs):
    """Yield the results of :func:`map_channels` from ``jobs`` worker processes."""
    import multiprocessing
    with tempfile.TemporaryDirectory(prefix='preisach_ff_channels_') as tmp:
        path = os.path.join(tmp, 'record.bin')
        specs = _write(path, arrays)
        pool = ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context('spawn'),
                                   initializer=_start_worker, initargs=(path,))
        try:
            futures = [pool.submit(_call, work, name, specs[name], tuple(extra[name]),
                                   tuple(common)) for name in arrays]
            for name, future in zip(arrays, futures):
                yield name, future.result()
        finally:
            pool.shutdown(wait=True, cancel_futures=True)


def _write(path: str, arrays) -> dict[str, list[_Spec]]:
    """Write every array into ``path`` (8-byte aligned); return each one's spec by channel."""
    specs: dict[str, list[_Spec]] = {}
    offset = 0
    with open(path, 'wb') as f:
        for name, values in arrays.items():
            specs[name] = []
            for a in values:
                if a is None:
                    specs[name].append(None)
                    continue
                a = np.ascontiguousarray(a)
                f.write(memoryview(a).cast('B'))
                specs[name].append((offset, a.shape, a.dtype.str))
                pad = -a.nbytes % 8
                f.write(b'\0' * pad)
                offset += a.nbytes + pad
        if offset == 0:
            f.write(b'\0' * 8)      # a map needs a byte
    return specs


def _start_worker(path: str) -> None:
    """Limit the worker's thread pools to one thread each and map the shared record."""
    global _RECORD
    os.environ['NUMBA_NUM_THREADS'] = '1'
    if 'numba' in sys.modules:
        sys.modules['numba'].set_num_threads(1)
    from threadpoolctl import threadpool_limits
    threadpool_limits(limits=1)     # kept until the worker ends (no context)
    _RECORD = np.memmap(path, dtype=np.uint8, mode='r')


def _call(work, name, specs, extra, common):
    """In a worker: copy the channel's arrays out of the shared record and run ``work``."""
    assert _RECORD is not None
    arrays = [None if s is None else
              np.frombuffer(_RECORD, dtype=np.dtype(s[2]), count=int(np.prod(s[1])),
                            offset=s[0]).reshape(s[1]).copy() for s in specs]
    return work(name, *arrays, *extra, *common)
