"""
Expected values computed without the code under test.

A run recording is decoded with ``mcap_ros2`` (not :mod:`preisach_ff.io`), samples
are paired by their header stamps, and the metrics are computed as ``metrics.json``
defines them: ``|r - y|`` after the first 10 ms, its maximum and rms, and for a
linear chirp ``f(t) = f0 + (f1 - f0) t / T`` the maximum per band of the
instantaneous frequency (bands ``[lo, hi)``, the last one closed).
"""

import numpy as np

BAND_EDGES_HZ = [0.1, 0.2, 0.5, 1, 2, 5, 10]
SETTLE_S = 0.01


def decode_run(path, channel='actuator'):
    """
    Return ``{topic: {stamp_ns: value}}`` of one channel of a run recording.

    ``/reference`` and ``/output`` give the channel's position, ``/compensator/state``
    the tuple (command, model output).
    """
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    out = {'/reference': {}, '/output': {}, '/compensator/state': {}}
    with open(path, 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        # (keyed by stamp: the file's order is not needed, and mcap's log-time merge is
        # most of the reader's time)
        for _, channel_record, _, msg in reader.iter_decoded_messages(
                topics=list(out), log_time_order=False):
            topic = channel_record.topic
            stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
            names = list(msg.name)
            if topic == '/compensator/state':
                out[topic][stamp] = (msg.position[names.index(f'{channel}/command')],
                                     msg.position[names.index(f'{channel}/model_output')])
            else:
                out[topic][stamp] = msg.position[names.index(channel)]
    return out


def _band_max(err, freq):
    """
    Return the maximum error per band: each sample put in its band by ``np.digitize``.

    Bands are ``[lo, hi)``, the last one closed; a sample outside every band is
    dropped; an empty band is None.
    """
    edges = np.asarray(BAND_EDGES_HZ, dtype=float)
    last = len(edges) - 2
    band = np.digitize(freq, edges) - 1
    band[freq == edges[-1]] = last
    best = [None] * (last + 1)
    for b, e in zip(band.tolist(), np.asarray(err, dtype=float).tolist()):
        if 0 <= b <= last and (best[b] is None or e > best[b]):
            best[b] = e
    return best


def run_metrics(path, chirp=None, channel='actuator'):
    """
    Return the metrics of a recorded run, from its messages.

    ``chirp`` is ``(f0, f1, duration)`` of a linear chirp starting at the first
    reference stamp: adds ``band_max_abs_error`` and ``model_band_max_abs_error``.
    """
    run = decode_run(path, channel)
    stamps = sorted(set(run['/reference']) & set(run['/output']) & set(run['/compensator/state']))
    t = (np.array(stamps) - min(run['/reference'])) * 1e-9
    r = np.array([run['/reference'][s] for s in stamps])
    y = np.array([run['/output'][s] for s in stamps])
    y_model = np.array([run['/compensator/state'][s][1] for s in stamps])
    keep = t - t[0] >= SETTLE_S - 1e-9
    err, model_err = np.abs(r - y)[keep], np.abs(r - y_model)[keep]
    out = {'samples': len(stamps), 'max_abs_error': float(err.max()),
           'rms_error': float(np.sqrt(np.mean(err ** 2))),
           'model_max_abs_error': float(model_err.max()),
           'model_rms_error': float(np.sqrt(np.mean(model_err ** 2)))}
    if chirp is not None:
        f0, f1, duration = chirp
        freq = (f0 + (f1 - f0) * t / duration)[keep]
        out['band_max_abs_error'] = _band_max(err, freq)
        out['model_band_max_abs_error'] = _band_max(model_err, freq)
    return out


def chirp(values, t):
    """Return the linear chirp of Fig. 8 of reference-generator ``values`` at ``t``."""
    a, f0, f1, duration = (values[k] for k in ('amplitude', 'f0', 'f1', 'duration'))
    t = np.asarray(t, dtype=float)
    return values.get('offset', 0.0) + a * np.sin(
        2.0 * np.pi * (f0 * t + (f1 - f0) * t * t / (2.0 * duration)))


def cell_relays(weights, subdivisions=1):
    """
    Return ``(alpha, beta, weight)`` of a discrete model's relays, or a continuous one's.

    One subdivision: the discrete model's relays, one a cell at its centre
    ``c_k = -1 + (k + 1/2) 2 / n`` with the cell's weight (eq. (3)).

    The continuous mode spreads each cell's weight uniformly over the cell's part of
    ``alpha >= beta``; here each cell of the ``n x n`` mesh on ``[-1, 1]`` becomes
    ``subdivisions**2`` relays at the centres of its sub-cells, each with its share
    of the weight (on a diagonal cell: the sub-cells above the diagonal none, those
    on it half).  The discrete sum of them differs from the continuous output by
    the weight of a strip one sub-cell wide along each line of the memory.
    """
    n, s = weights.shape[0], int(subdivisions)
    c = -1.0 + (np.arange(n * s) + 0.5) * (2.0 / (n * s))
    alpha, beta = np.meshgrid(c, c, indexing='ij')
    cell_a, cell_b = np.meshgrid(np.arange(n * s) // s, np.arange(n * s) // s, indexing='ij')
    keep = cell_a >= cell_b
    alpha, beta, cell_a, cell_b = alpha[keep], beta[keep], cell_a[keep], cell_b[keep]
    share = np.where(cell_a > cell_b, 1.0,
                     np.where(alpha > beta, 2.0, np.where(alpha == beta, 1.0, 0.0)))
    return alpha, beta, weights[cell_a, cell_b] * share / s ** 2


def relay_sum(relays, inputs, initial=-1.0):
    """Return the output ``sum w s`` of ``relays`` (up at u >= alpha, down at u <= beta)."""
    alpha, beta, w = relays
    state = np.full(w.shape, float(initial))
    out = np.empty(len(inputs))
    for k, u in enumerate(np.asarray(inputs, dtype=float).tolist()):
        state = np.where(u >= alpha, 1.0, np.where(u <= beta, -1.0, state))
        out[k] = w @ state
    return out


def brute_force(weights, inputs, initial=-1.0):
    """Return the discrete model's output: every relay of ``weights`` switched one by one."""
    return relay_sum(cell_relays(weights), inputs, initial)


def reversible_by_hand(u, pieces, u_range, y_range):
    """R(u) in output units: linear between the m + 1 nodes -rho ... rho (times y_half)."""
    pieces = np.asarray(pieces, dtype=float)
    nodes = -pieces.sum() + 2.0 * np.r_[0.0, np.cumsum(pieces)]
    x = (2.0 * np.asarray(u) - sum(u_range)) / (u_range[1] - u_range[0])
    return 0.5 * (y_range[1] - y_range[0]) * np.interp(x, np.linspace(-1, 1, len(nodes)),
                                                       nodes)
