"""
Selection rules of the sparse campaigns compared offline (issue 25): fold scores cached once.

Per family (``synthetic.FAMILIES``) and seed, the campaign of
:func:`preisach_ff.experiment.synthetic.campaign` is identified once with default options, its
last two runs held out (as ``benchmark_identify.py --parts 6``); every
candidate of the search keeps its fold RMS values and its pooled score, and is
fitted to the fitted runs and scored twice: the RMS on the two held-out runs
(the **oracle** is the lowest of them) and the **true error**, the RMS against
the noise-free plant on 20 fresh runs (another seed's path).  These go to
``build/selection_rules/<family>-<seed>.json`` (computed once; ``--refresh``
recomputes).  Then every rule of :data:`RULES` chooses from the same candidates
and the table prints, per family: how many seeds within 1.2x the oracle, within
1.2x the best true error, and the means of both ratios.  The candidates are
those the search of today's score tried (the search walks by the pooled score).
"""

import argparse
import json
import os

import numpy as np
from tqdm import tqdm

from benchmarks import campaigns
from preisach_ff.core import identification
from preisach_ff.core.identification import selection
from preisach_ff.core.identification.selection import choose_simplest, rms

HERE = os.path.dirname(os.path.abspath(__file__))
CACHE = os.path.join(HERE, '..', 'build', 'selection_rules')


def evaluate(family, seed):
    """Return the candidates of one campaign: fold scores, held-out and true RMS."""
    _, u, y, _, fresh, truth, holdout = campaigns.held_out(seed, family)
    fit = identification.identify(u, y, holdout=holdout)
    m = fit.metrics
    out = [dict(c, holdout_rms=rms(held), true_rms=rms(e)) for c, held, e in
           campaigns.refitted(fit, u, y, fresh, truth, meshes=identification.MESHES)]
    key = (fit.mesh, m['regularization_relative'], 'linear' if m['reversible'] == 'linear'
           else m['reversible_regularization_relative'])
    chosen = [i for i, c in enumerate(out)
              if (c['mesh'], c['regularization_relative'], c['reversible']) == key]
    return {'family': family, 'seed': seed, 'candidates': out, 'chosen': chosen[:1],
            'rule': m['folds']['rule'], 'selection': m['selection']}


def cached(family, seed, refresh=False):
    """Return :func:`evaluate` of one campaign, from the cache when there (written whole)."""
    path = os.path.join(CACHE, f'{family}-{seed}.json')
    if not refresh and os.path.exists(path):
        with open(path) as f:
            return json.load(f)
    result = evaluate(family, seed)
    os.makedirs(CACHE, exist_ok=True)
    with open(path + '.tmp', 'w') as f:
        json.dump(result, f)
    os.replace(path + '.tmp', path)
    return result


def _logged(candidates):
    """Return the candidates scored by the mean over folds of the log fold RMS."""
    return [dict(c, validation_rms=float(np.mean(np.log(c['fold_rms']))),
                 fold_rms=list(np.log(c['fold_rms']))) for c in candidates]


def _on(candidates, scored, errors):
    """Return the index of the simplest within ``errors`` standard errors of ``scored``."""
    if errors is None:
        return int(np.argmin([c['validation_rms'] for c in scored]))
    return scored.index(choose_simplest(scored, errors))


def _mean_rank(candidates):
    """Return the index of the lowest mean rank over the folds (each fold ranks all)."""
    folds = np.array([c['fold_rms'] for c in candidates])
    ranks = folds.argsort(axis=0).argsort(axis=0).mean(axis=1)
    return int(np.argmin(ranks))


#: Rule name: index of the chosen candidate of a seed's list.
RULES = {
    'a quarter standard error, pooled RMS (today)':
        lambda c: _on(c, c, selection.STANDARD_ERRORS),
    'the lowest pooled RMS': lambda c: _on(c, c, None),
    'one standard error, pooled RMS': lambda c: _on(c, c, 1.0),
    'the lowest mean log fold RMS': lambda c: _on(c, _logged(c), None),
    'a quarter standard error, mean log fold RMS': lambda c: _on(c, _logged(c), 0.25),
    'one standard error, mean log fold RMS': lambda c: _on(c, _logged(c), 1.0),
    'the lowest mean rank over the folds': _mean_rank,
}


def table(results):
    """
    Print per rule and family: within 1.2x the oracle / the best true error, mean ratios.

    Then how many seeds the rule's true error is more than 5 % below / above today's
    (the first of :data:`RULES`), seed by seed.
    """
    families = sorted({r['family'] for r in results}, reverse=True)
    today = next(iter(RULES.values()))
    print('| rule | ' + ' | '.join(f'{f}: within 1.2x oracle / fresh, mean ratios, '
                                   f'fresh better / worse than today' for f in families) + ' |')
    print('|---|' + '---|' * len(families))
    for name, rule in RULES.items():
        cells = []
        for family in families:
            held, true, paired = [], [], []
            for r in (r for r in results if r['family'] == family):
                c = r['candidates']
                k = rule(c)
                held.append(c[k]['holdout_rms'] / min(d['holdout_rms'] for d in c))
                true.append(c[k]['true_rms'] / min(d['true_rms'] for d in c))
                paired.append(c[k]['true_rms'] / c[today(c)]['true_rms'])
            held, true, paired = np.array(held), np.array(true), np.array(paired)
            cells.append(f'{np.sum(held <= 1.2)} / {np.sum(true <= 1.2)} of {len(held)}, '
                         f'{held.mean():.2f} / {true.mean():.2f}, '
                         f'{np.sum(paired < 1 / 1.05)} / {np.sum(paired > 1.05)}')
        print(f'| {name} | ' + ' | '.join(cells) + ' |')


def main(argv=None):
    """Compute (or read) the candidates of the seeds, print the rules' table."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--families', nargs='+', default=['magnet', 'actuator'])
    parser.add_argument('--seeds', type=int, nargs=2, default=(0, 40), metavar=('FIRST', 'END'))
    parser.add_argument('--refresh', action='store_true', help='recompute the cached seeds')
    args = parser.parse_args(argv)
    seeds = [(f, s) for f in args.families for s in range(*args.seeds)]
    results = [cached(f, s, args.refresh)    # seconds a seed not yet cached
               for f, s in tqdm(seeds, desc='campaigns', unit='seed')]
    today = next(iter(RULES.values()))
    off = [f'{r["family"]} {r["seed"]}' for r in results
           if r['rule'] == selection.RULE and r['chosen'] != [today(r['candidates'])]]
    if off:     # the cache is of another rule, or the search changed
        print(f'warning: today\'s rule offline is not what identify chose on {", ".join(off)}')
    table(results)


if __name__ == '__main__':
    main()
