"""Ablation of the simulator's choices: how much object identity does one simulated touch carry?

Each variant changes one choice of the default simulator (``iclap_torch.sim``)
and simulates paper20 (``--explorations`` explorations, seed 0). For every
descriptor, leave-one-exploration-out: a k-means codebook fitted on the
training explorations only, per-object word histograms of the training
readings, and every held-out reading classified alone (m = 1, L2 BoW, as
``BoWRecognizer``); plus the mutual information I(word; object) in bits of
the held-out readings (plug-in estimate with the Miller-Madow bias
correction; log2(20) = 4.32 bits would identify the object). Numbers are
pooled over the folds. The 95 % interval of the rate resamples whole
held-out explorations within each object (a cluster bootstrap stratified by
object, as in ``iclap_torch.evaluation.stats``: the object set is the
design, the readings of one exploration are not independent). The
information has no interval: its plug-in estimate on a resample that
repeats whole explorations is biased upwards, so a bootstrap of it misleads.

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

NO_DETAIL = {"detail": False}  # the pliers without the issue-12 joint detail
NO_RELIEF = {"detail": False, "relief": False}  # every object without its fine surface relief

#: variant name -> (what it changes, ExplorationConfig changes, SensorModel changes,
#: paper20_objects switches {detail, relief})
VARIANTS: dict[str, tuple[str, dict, dict, dict]] = {
    "default": ("compliant foam, force control (the default)", {}, {}, {}),
    "rigid": ("rigid pad, indentation control (the earlier model)", {"press": "depth"}, {}, {}),
    "rigid_old_objects": (
        "rigid pad and the objects without the issue-12 detail (the earlier simulator)",
        {"press": "depth"},
        {},
        NO_DETAIL,
    ),
    "no_spread": ("no foam spread (blur 0)", {}, {"foam_sigma_taxels": 0.0}, {}),
    "wide_spread": ("wide foam spread (blur 1.0 taxel)", {}, {"foam_sigma_taxels": 1.0}, {}),
    "narrow_force": ("narrow force range (log-std 0.1: 5-7 N)", {"force_log_std": 0.1}, {}, {}),
    "wide_force": (
        "wide force range (log-std 0.9, 0.5-40 N)",
        {"force_log_std": 0.9, "force_range_n": (0.5, 40.0)},
        {},
        {},
    ),
    "no_rotation": (
        "no in-plane rotation (fixed pad angle)",
        {"rotation_step_deg": 0.0, "side_rotation_std_deg": 0.0, "rotation_start_deg": 0.0},
        {},
        {},
    ),
    "no_noise": (
        "no pressure noise, no idle offsets",
        {},
        {"noise_std": 0.0, "idle_std": 0.0, "idle_drift_std": 0.0},
        {},
    ),
    "high_noise": ("10x read noise (25 counts)", {}, {"noise_std": 25.0}, {}),
    "no_detail": ("objects without the issue-12 detail (plier joint, pipe grip)", {}, {}, NO_DETAIL),
    "no_relief": (
        "objects without any fine surface relief (serrations, slots, overlap lines, grip rings, flutes, "
        "the key groove; and the issue-12 detail)",
        {},
        {},
        NO_RELIEF,
    ),
    "top_only": ("top faces only (no side or edge contacts: normal z > 0.7)", {"min_normal_z": 0.7}, {}, {}),
    "centred": (
        "no partial contacts (compression centroid within 3.4 mm of the pad centre)",
        {"max_contact_offset_mm": 3.4},
        {},
        {},
    ),
    "centred_top": (
        "neither partial nor side/edge contacts (centred and normal z > 0.7)",
        {"max_contact_offset_mm": 3.4, "min_normal_z": 0.7},
        {},
        {},
    ),
}


def _objects(switches: dict, n: int | None):
    objs = paper20_objects(**switches)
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


def single_touch(dataset, descriptor: str, k: int = 50, seed: int = 0, n_boot: int = 1000) -> dict:
    """Single-touch BoW rate and I(word; object), leave-one-exploration-out, pooled over folds.

    Returns:
        {rate, rate_lo, rate_hi (fractions), mi_bits (bits), readings, clusters}: the 95 %
        interval is the percentile interval of ``n_boot`` replicates that resample, per
        object, its held-out explorations with replacement.
    """
    exps = list(dataset.explorations)
    desc = get_descriptor(descriptor)
    feats = [describe(desc, [e], dataset.sensor.full_scale).to(torch.float64) for e in exps]
    correct = total = 0
    words_all, obj_all = [], []
    cluster_correct, cluster_n, cluster_obj = [], [], []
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
            cluster_correct.append(int((best[w] == exps[i].object_id).sum()))
            cluster_n.append(len(w))
            cluster_obj.append(exps[i].object_id)
            words_all.append(w)
            obj_all.append(np.full(len(w), exps[i].object_id))
    mi = mutual_information_bits(np.concatenate(words_all), np.concatenate(obj_all), k)
    # cluster bootstrap stratified by object: each replicate draws, for every object, as many of its
    # held-out explorations as it has, with replacement
    rng = np.random.default_rng(seed)
    cc, cn = np.asarray(cluster_correct, dtype=np.float64), np.asarray(cluster_n, dtype=np.float64)
    co = np.asarray(cluster_obj)
    pick = np.concatenate(
        [rng.choice(np.flatnonzero(co == o), size=(n_boot, int((co == o).sum()))) for o in np.unique(co)], axis=1
    )  # (n_boot, clusters) indices
    rates = cc[pick].sum(1) / cn[pick].sum(1)
    rlo, rhi = np.percentile(rates, [2.5, 97.5])
    return {
        "rate": correct / total,
        "rate_lo": float(rlo),
        "rate_hi": float(rhi),
        "mi_bits": mi,
        "readings": total,
        "clusters": len(cn),
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--variants", default=",".join(VARIANTS), help="comma-separated names of VARIANTS")
    ap.add_argument("--descriptors", default="tactile_sift,zernike")
    ap.add_argument("--explorations", type=int, default=5)
    ap.add_argument("--objects", type=int, default=None, help="first N paper20 objects (default all 20)")
    ap.add_argument("--k", type=int, default=50)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--n-boot", type=int, default=1000, help="cluster-bootstrap replicates of the 95 %% intervals")
    ap.add_argument("--json", default=None)
    ap.add_argument("--markdown", default=None)
    ap.add_argument("--plot", default=None, help="PNG: rates and information per variant with their intervals")
    args = ap.parse_args(argv)
    names = [v for v in args.variants.split(",") if v]
    bad = [v for v in names if v not in VARIANTS]
    if bad:
        raise SystemExit(f"--variants: unknown {bad}; known {list(VARIANTS)}")
    descs = [d for d in args.descriptors.split(",") if d]
    rows = []
    for name in names:
        what, cfg, sm, switches = VARIANTS[name]
        t0 = time.process_time()
        ds = simulate_dataset(
            _objects(switches, args.objects),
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
            r = single_touch(ds, d, k=args.k, seed=args.seed, n_boot=args.n_boot)
            for key in ("rate", "rate_lo", "rate_hi", "mi_bits"):
                row[f"{d}_{key}"] = r[key]
        rows.append(row)
        print(json.dumps(row), flush=True)
    head = (
        "| variant | what | "
        + " | ".join(f"{d} m=1 rate % [95 % CI] | {d} I(word; object) bits" for d in descs)
        + " | sim CPU s |"
    )
    sep = "|---|---|" + "---:|---:|" * len(descs) + "---:|"
    lines = [head, sep]
    for r in rows:
        cells = " | ".join(
            f"{100 * r[f'{d}_rate']:.1f} [{100 * r[f'{d}_rate_lo']:.1f}, {100 * r[f'{d}_rate_hi']:.1f}] | "
            f"{r[f'{d}_mi_bits']:.3f}"
            for d in descs
        )
        lines.append(f"| {r['variant']} | {r['what']} | {cells} | {r['sim_cpu_s']} |")
    md = "\n".join(lines)
    print(md)
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"args": vars(args), "rows": rows}, f, indent=1)
    if args.markdown:
        with open(args.markdown, "w") as f:
            f.write(md + "\n")
    if args.plot:
        plot_ablation(rows, descs, args.plot)
    return rows


def plot_ablation(rows: list[dict], descriptors: list[str], path: str) -> None:
    """Horizontal bars per variant: single-touch rate (%, 95 % interval) and I(word; object) (bits)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [r["variant"] for r in rows]
    y = np.arange(len(rows))
    h = 0.8 / max(len(descriptors), 1)
    fig, axes = plt.subplots(1, 2, figsize=(10, 0.45 * len(rows) + 1.5), sharey=True)
    for j, d in enumerate(descriptors):
        off = y - 0.4 + h * (j + 0.5)
        v = np.array([100.0 * r[f"{d}_rate"] for r in rows])
        lo = np.array([100.0 * r[f"{d}_rate_lo"] for r in rows])
        hi = np.array([100.0 * r[f"{d}_rate_hi"] for r in rows])
        axes[0].barh(off, v, height=h, xerr=np.clip(np.stack([v - lo, hi - v]), 0.0, None), capsize=2, label=d)
        axes[1].barh(off, [r[f"{d}_mi_bits"] for r in rows], height=h, label=d)
    axes[0].axvline(100.0 / 20, color="k", lw=0.8, ls=":", label="chance (20 objects)")
    axes[0].set_xlabel("single-touch BoW rate (%)")
    axes[1].set_xlabel("I(word; object) (bits)")
    axes[0].set_yticks(y, names)
    axes[0].invert_yaxis()
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=8)
    fig.suptitle("Simulator ablation (simulated paper20; rates with 95 % cluster-bootstrap intervals)")
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main()
