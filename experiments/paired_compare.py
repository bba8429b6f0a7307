"""Paired comparison of methods in one evaluation run (same draws, folds, seeds).

For methods A and B at m touches: the difference of their recognition rates
over the same test draws, with a 95 % paired bootstrap interval that resamples
whole held-out explorations ((world, fold, object) cells, all their draws
together, so that draws of one exploration are not treated as independent; in
a result of several worlds, e.g. ``dataset.seeds`` or experiment=paper, the
same fold and object of two worlds are two explorations).

    python experiments/paired_compare.py RUN/results.json --baseline icp --m 10
    python experiments/paired_compare.py RUN/results.json --baseline icp --methods iclap/zernike,iclap-pca/zernike

A difference is a finding only where its interval excludes 0.
"""

from __future__ import annotations

import argparse
import json
from typing import cast

import numpy as np

from iclap_torch.evaluation.result import EvaluationResult

__all__ = ["paired_bootstrap"]


def paired_bootstrap(result: EvaluationResult, a: str, b: str, m: int, n_boot: int = 4000, seed: int = 0) -> dict:
    """Rate(a) - rate(b) at m touches with a 95 % cluster-bootstrap interval.

    Returns:
        dict with rate_a, rate_b, diff (fractions in [-1, 1]), lo, hi (2.5 / 97.5
        percentiles), clusters (held-out explorations: distinct (world, fold,
        object) cells), worlds and draws.
    """
    for name in (a, b):
        if name not in result.methods:
            raise ValueError(f"method: {name!r} not in the result's methods {result.methods}")
    sel = result.m == int(m)
    if not sel.any():
        raise ValueError(f"m: no draws with m = {m}; touches {result.touches}")
    truth = result.object_id[sel]
    ca = (result.predictions[a][sel] == truth).astype(np.float64)
    cb = (result.predictions[b][sel] == truth).astype(np.float64)
    world = cast(np.ndarray, result.world)[sel]  # set by EvaluationResult.__post_init__ (all 0: one world)
    cells = np.stack([world, result.fold[sel], result.object_id[sel]], axis=1)
    _, cid = np.unique(cells, axis=0, return_inverse=True)
    cid = cid.reshape(-1)  # (some numpy versions return the inverse of axis=0 with an extra axis)
    C = cid.max() + 1
    sa, sb, n = np.bincount(cid, ca, C), np.bincount(cid, cb, C), np.bincount(cid, minlength=C).astype(np.float64)
    rng = np.random.default_rng(seed)
    pick = rng.integers(0, C, size=(n_boot, C))
    w = np.stack([np.bincount(p, minlength=C) for p in pick])  # (n_boot, C) multiplicities
    diffs = (w @ (sa - sb)) / (w @ n)
    lo, hi = np.percentile(diffs, [2.5, 97.5])
    return {
        "a": a,
        "b": b,
        "m": int(m),
        "rate_a": float(ca.mean()),
        "rate_b": float(cb.mean()),
        "diff": float(ca.mean() - cb.mean()),
        "lo": float(lo),
        "hi": float(hi),
        "clusters": int(C),
        "worlds": len(np.unique(world)),
        "draws": int(sel.sum()),
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("results", help="results.json of experiments/recognize.py")
    ap.add_argument("--baseline", default="icp")
    ap.add_argument("--methods", default=None, help="comma-separated (default: all others)")
    ap.add_argument("--m", type=int, nargs="+", default=[10])
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    res = EvaluationResult.from_json(args.results)
    methods = args.methods.split(",") if args.methods else [x for x in res.methods if x != args.baseline]
    rows = [paired_bootstrap(res, x, args.baseline, m) for m in args.m for x in methods]
    print(f"| method | m | rate | {args.baseline} | difference [95 % paired CI] | finding |")
    print("|---|---:|---:|---:|---|---|")
    for r in rows:
        finding = "yes" if r["lo"] > 0 or r["hi"] < 0 else "no (CI includes 0)"
        print(
            f"| {r['a']} | {r['m']} | {100 * r['rate_a']:.1f} % | {100 * r['rate_b']:.1f} % | "
            f"{100 * r['diff']:+.1f} [{100 * r['lo']:+.1f}, {100 * r['hi']:+.1f}] pts | {finding} |"
        )
    for r in {r["m"]: r for r in rows}.values():  # the clusters and draws are those of m, whatever the pair
        m = r["m"]
        print(
            f"m = {m}: {r['draws']} draws in {r['clusters']} held-out explorations "
            f"((world, fold, object) clusters) of {r['worlds']} world(s)"
        )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)
    return rows


if __name__ == "__main__":
    main()
