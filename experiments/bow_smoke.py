"""BoW smoke check of the paper's descriptor ordering (Sec. V.A, Fig. 6).

Self-contained: descriptors -> k-means codebook (fit on the training folds
only) -> per-object normalised word histograms of all training readings;
a test set is ``touches`` random readings of one held-out exploration, its
normalised word histogram is matched to the nearest object histogram (L2).
Leave-one-exploration-out over the exploration indices, ``repeats`` random
draws per test exploration.

    python experiments/bow_smoke.py [--dataset DIR] [--k 50] [--touches 20] [--repeats 10] [--params JSON] [--json PATH]

Without ``--dataset`` it simulates paper20 (5 explorations, seed 0, ~2 min).
"""

from __future__ import annotations

import argparse
import json
import time
import warnings

import numpy as np
import torch

from iclap_torch.codebook import Codebook
from iclap_torch.features import describe, get_descriptor

DESCRIPTOR_NAMES = ("tactile_sift", "zernike", "hu", "raw")


def bow_rates(dataset, names=DESCRIPTOR_NAMES, k=50, touches=20, repeats=10, seed=0, params=None) -> dict:
    exps = list(dataset.explorations)
    folds = sorted({e.index for e in exps})
    out = {}
    for name in names:
        t0 = time.perf_counter()
        desc = get_descriptor(name, **(params or {}).get(name, {}))
        feats = [describe(desc, [e], dataset.sensor.full_scale).to(torch.float64) for e in exps]
        correct, total = 0, 0
        per_fold = []
        for fold in folds:
            train = [i for i, e in enumerate(exps) if e.index != fold]
            test = [i for i, e in enumerate(exps) if e.index == fold]
            cb = Codebook(k=k, seed=seed).fit(torch.cat([feats[i] for i in train]))
            objects = sorted({exps[i].object_id for i in train})
            models = []
            for oid in objects:
                f = torch.cat([feats[i] for i in train if exps[i].object_id == oid])
                models.append(cb.histogram(f))
            models = torch.stack(models)  # (n_objects, k)
            rng = np.random.default_rng([seed, fold])
            c_fold = 0
            for i in test:
                labels = cb.predict(feats[i])
                for _ in range(repeats):
                    pick = rng.choice(len(labels), size=min(touches, len(labels)), replace=False)
                    h = torch.bincount(labels[pick], minlength=k).to(torch.float64) / len(pick)
                    guess = objects[int(torch.cdist(h[None], models)[0].argmin())]
                    c_fold += int(guess == exps[i].object_id)
            correct += c_fold
            total += len(test) * repeats
            per_fold.append(c_fold / (len(test) * repeats))
        out[name] = {
            "rate": correct / total,
            "per_fold": per_fold,
            "seconds": time.perf_counter() - t0,
            "dim": desc.dim,
        }
        print(
            f"{name:>13}: BoW rate {correct / total:6.2%}  per fold {[round(r, 3) for r in per_fold]}  ({out[name]['seconds']:.1f} s)",
            flush=True,
        )
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--dataset", help="dataset directory (iclap-tactile format); default: simulate paper20")
    p.add_argument("--k", type=int, default=50)
    p.add_argument("--touches", type=int, default=20)
    p.add_argument("--repeats", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--descriptors", nargs="+", default=list(DESCRIPTOR_NAMES))
    p.add_argument(
        "--params",
        default="{}",
        help='descriptor parameters as JSON, e.g. \'{"tactile_sift": {"rotate_to_dominant": true}}\'',
    )
    p.add_argument("--json", help="write the rates as JSON here")
    a = p.parse_args(argv)
    torch.set_num_threads(2)
    if a.dataset:
        from iclap_torch.data import load_dataset

        ds = load_dataset(a.dataset)
    else:
        from iclap_torch.sim import simulate_dataset

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            ds = simulate_dataset(objects="paper20", explorations=5, seed=0)
    print(ds.summary().splitlines()[0])
    print(
        f"leave-one-exploration-out, k={a.k}, {a.touches} touches, {a.repeats} repeats, chance {1 / len(ds.objects):.1%}"
    )
    params = json.loads(a.params)
    res = bow_rates(ds, a.descriptors, a.k, a.touches, a.repeats, a.seed, params)
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(
                {"k": a.k, "touches": a.touches, "repeats": a.repeats, "params": params, "results": res}, fh, indent=2
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
