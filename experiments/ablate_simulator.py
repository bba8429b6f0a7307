"""Ablation of the simulator's choices: how much object identity does one simulated touch carry?

Each variant changes one choice of the default simulator (``iclap_torch.sim``)
and simulates paper20 (``--explorations`` explorations, seed 0). For every
descriptor, leave-one-exploration-out: a k-means codebook fitted on the
training explorations only, per-object word histograms of the training
readings, and every held-out reading classified alone (m = 1, L2 BoW, as
``BoWRecognizer``); plus the mutual information I(word; object) in bits of
the held-out readings (plug-in estimate with the Miller-Madow bias
correction; log2(20) = 4.32 bits would identify the object). Numbers are
pooled over the folds.

    python experiments/ablate_simulator.py                      # full size: 5 explorations, all variants
    python experiments/ablate_simulator.py --explorations 3 --variants default,rigid --objects 6   # small
    python experiments/ablate_simulator.py --json results/ablation.json --markdown results/ablation.md

Everything here is measured on simulated data.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace

import numpy as np
import torch

from iclap_torch.codebook import Codebook
from iclap_torch.features import describe, get_descriptor
from iclap_torch.sim import SensorModel, simulate_dataset
from iclap_torch.sim.objects import paper20_objects
from iclap_torch.sim.simulator import ExplorationConfig

#: variant name -> (what it changes, ExplorationConfig changes, SensorModel changes, object detail)
VARIANTS: dict[str, tuple[str, dict, dict, bool]] = {
    "default": ("compliant foam, force control (the default)", {}, {}, True),
    "rigid": ("rigid pad, indentation control (the earlier model)", {"press": "depth"}, {}, True),
    "rigid_old_objects": (
        "rigid pad and the objects without the issue-12 detail (the earlier simulator)",
        {"press": "depth"},
        {},
        False,
    ),
    "no_spread": ("no foam spread (blur 0)", {}, {"foam_sigma_taxels": 0.0}, True),
    "wide_spread": ("wide foam spread (blur 1.0 taxel)", {}, {"foam_sigma_taxels": 1.0}, True),
    "narrow_force": ("narrow force range (log-std 0.1)", {"force_log_std": 0.1}, {}, True),
    "wide_force": (
        "wide force range (log-std 0.9, 0.5-40 N)",
        {"force_log_std": 0.9, "force_range_n": (0.5, 40.0)},
        {},
        True,
    ),
    "no_rotation": (
        "no in-plane rotation (fixed pad angle)",
        {"rotation_step_deg": 0.0, "side_rotation_std_deg": 0.0, "rotation_start_deg": 0.0},
        {},
        True,
    ),
    "no_noise": (
        "no pressure noise, no idle offsets",
        {},
        {"noise_std": 0.0, "idle_std": 0.0, "idle_drift_std": 0.0},
        True,
    ),
    "high_noise": ("10x read noise (25 counts)", {}, {"noise_std": 25.0}, True),
    "no_detail": ("objects without the issue-12 detail (plier joint, pipe grip)", {}, {}, False),
    "top_only": ("top faces only (no side or edge contacts: normal z > 0.7)", {"min_normal_z": 0.7}, {}, True),
}


def _objects(detail: bool, n: int | None):
    if detail:
        objs = paper20_objects()
    else:
        from iclap_torch.sim import objects as o

        objs = [b(detail=False) if b in (o.plier_1, o.plier_2) else b() for b in o.PAPER20_BUILDERS]
    return objs[:n] if n else objs


def mutual_information_bits(words: np.ndarray, objects: np.ndarray, k: int) -> float:
    """I(word; object) in bits, plug-in with the Miller-Madow correction. words, objects: (N,) ints."""
    _, o = np.unique(objects, return_inverse=True)
    joint = np.zeros((k, o.max() + 1))
    np.add.at(joint, (words, o), 1.0)
    n = joint.sum()

    def h(counts):
        p = counts[counts > 0] / n
        return -(p * np.log2(p)).sum() + (np.count_nonzero(counts) - 1) / (2 * n * np.log(2))

    return float(h(joint.sum(1)) + h(joint.sum(0)) - h(joint.ravel()))


def single_touch(dataset, descriptor: str, k: int = 50, seed: int = 0) -> dict:
    """Single-touch BoW rate and I(word; object), leave-one-exploration-out, pooled over folds."""
    exps = list(dataset.explorations)
    desc = get_descriptor(descriptor)
    feats = [describe(desc, [e], dataset.sensor.full_scale).to(torch.float64) for e in exps]
    correct = total = 0
    words_all, obj_all = [], []
    for fold in sorted({e.index for e in exps}):
        train = [i for i, e in enumerate(exps) if e.index != fold]
        test = [i for i, e in enumerate(exps) if e.index == fold]
        cb = Codebook(k=k, seed=seed).fit(torch.cat([feats[i] for i in train]))
        objects = sorted({exps[i].object_id for i in train})
        H = torch.stack([cb.histogram(torch.cat([feats[i] for i in train if exps[i].object_id == c])) for c in objects])
        # one-hot test histogram e_w vs H: ||e_w - h||^2 = 1 - 2 h[w] + ||h||^2
        score = 2.0 * H.T - (H * H).sum(1)[None, :]  # (k, objects), higher is nearer
        best = np.asarray(objects)[score.argmax(1).numpy()]
        for i in test:
            w = cb.predict(feats[i]).numpy()
            correct += int((best[w] == exps[i].object_id).sum())
            total += len(w)
            words_all.append(w)
            obj_all.append(np.full(len(w), exps[i].object_id))
    mi = mutual_information_bits(np.concatenate(words_all), np.concatenate(obj_all), k)
    return {"rate": correct / total, "mi_bits": mi, "readings": total}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--variants", default=",".join(VARIANTS), help="comma-separated names of VARIANTS")
    ap.add_argument("--descriptors", default="tactile_sift,zernike")
    ap.add_argument("--explorations", type=int, default=5)
    ap.add_argument("--objects", type=int, default=None, help="first N paper20 objects (default all 20)")
    ap.add_argument("--k", type=int, default=50)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None)
    ap.add_argument("--markdown", default=None)
    args = ap.parse_args(argv)
    names = [v for v in args.variants.split(",") if v]
    bad = [v for v in names if v not in VARIANTS]
    if bad:
        raise SystemExit(f"--variants: unknown {bad}; known {list(VARIANTS)}")
    descs = [d for d in args.descriptors.split(",") if d]
    rows = []
    for name in names:
        what, cfg, sm, detail = VARIANTS[name]
        t0 = time.process_time()
        ds = simulate_dataset(
            _objects(detail, args.objects),
            explorations=args.explorations,
            seed=args.seed,
            config=replace(ExplorationConfig(), **cfg),
            sensor_model=replace(SensorModel(), **sm),
        )
        sim_s = time.process_time() - t0
        row = {
            "variant": name,
            "what": what,
            "sim_cpu_s": round(sim_s, 1),
            "readings": sum(len(e) for e in ds.explorations),
        }
        for d in descs:
            r = single_touch(ds, d, k=args.k, seed=args.seed)
            row[f"{d}_rate"], row[f"{d}_mi_bits"] = r["rate"], r["mi_bits"]
        rows.append(row)
        print(json.dumps(row), flush=True)
    head = (
        "| variant | what | " + " | ".join(f"{d} m=1 rate | {d} I(word; object) bits" for d in descs) + " | sim CPU s |"
    )
    sep = "|---|---|" + "---:|---:|" * len(descs) + "---:|"
    lines = [head, sep]
    for r in rows:
        cells = " | ".join(f"{100 * r[f'{d}_rate']:.1f} % | {r[f'{d}_mi_bits']:.3f}" for d in descs)
        lines.append(f"| {r['variant']} | {r['what']} | {cells} | {r['sim_cpu_s']} |")
    md = "\n".join(lines)
    print(md)
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"args": vars(args), "rows": rows}, f, indent=1)
    if args.markdown:
        with open(args.markdown, "w") as f:
            f.write(md + "\n")
    return rows


if __name__ == "__main__":
    main()
