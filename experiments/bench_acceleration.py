"""Does accelerating the ICP fixed point cut iterations here? Plain against Besl-McKay ICP on the same pairs.

    python experiments/bench_acceleration.py                  # synthetic paper workload + simulated paper20
    python experiments/bench_acceleration.py --sets 50 --no-dataset

Issue 18 (item 2) asks for an initialisation or an acceleration that cuts the iterations without
changing the converged result beyond the tolerances. This measures the classic one, the accelerated
ICP of Besl & McKay (1992, Sec. IV-C): when the registration state ``q_k`` (unit quaternion, then the
translation in mm; 7 numbers) has moved in nearly the same direction for three updates (angles below
``dtheta``), the errors along that path are fitted by a line and a parabola and ``q_k`` jumps along the
direction (at most ``vmax_factor`` times the last update). ``guard`` rejects a jump whose matches have a
higher error than the last step's (one wasted search, but the error sequence stays non-increasing, which
the stopping rule and the exact-argmin bounds rely on).

Both variants run one pair at a time in float64 with cKDTree and the stopping rules of
:func:`iclap_torch.registration.reference_icp`; with ``dtheta_deg=None`` the loop *is* the reference
(same errors and iteration counts, tested). Cost is counted in nearest-neighbour searches per pair (a
search is ~70 % of a pair's time in the compiled engine; an alignment step costs one search). Printed per
setting: searches accelerated / plain, the share of pairs that end on exactly the plain run's matches,
that end lower / higher, the share of test sets whose winning model (argmin of the error) is the same, the
recognition rate and its paired difference to plain ICP (95 % interval, bootstrap over the source of the draws).

The same script measures the classic initialisation, a start with the centroids put together.

Workloads: ``synthetic`` = experiments/benchmark.py's paper workload (20 models of ~340 points, test sets of
1..20 touches; 3-D ICP and 4-D iCLAP with labels 1..50), ``paper20`` = the simulated paper20 world 0,
fold 0 (ICP on the pad positions; the models are ICPRecognizer's reference clouds fitted on the training
explorations), test sets drawn from the held-out explorations.
"""

from __future__ import annotations

import argparse
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from iclap_torch.registration.reference import reference_alignment
from iclap_torch.runtime import load_script

ROOT = Path(__file__).resolve().parents[1]
#: (dtheta_deg, guard, start) of the accelerated runs compared with plain ICP from the identity
SETTINGS = (
    (10.0, True, "identity"),
    (10.0, False, "identity"),
    (30.0, True, "identity"),
    (30.0, False, "identity"),
    (60.0, False, "identity"),
    (None, True, "centroid"),
)


class PairRun(NamedTuple):
    """error (mm^2, mean squared NN distance), matches (N,) target indices, iterations (alignment steps),
    searches (nearest-neighbour searches, the initial one included)."""

    error: float
    matches: np.ndarray
    iterations: int
    searches: int


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    na, nb = float(np.linalg.norm(a)), float(np.linalg.norm(b))
    if na == 0.0 or nb == 0.0:
        return math.pi
    return math.acos(float(np.clip(a @ b / (na * nb), -1.0, 1.0)))


def _jump(qs: list[np.ndarray], ds: list[float], dtheta: float, vmax_factor: float) -> np.ndarray | None:
    """Besl-McKay's extrapolated state from the last states ``qs`` (q_0 .. q_k) and the alignment residuals
    ``ds`` (d_1 .. d_k), or None where the last three updates do not point the same way."""
    if len(qs) < 4:
        return None
    dq_k, dq_k1, dq_k2 = qs[-1] - qs[-2], qs[-2] - qs[-3], qs[-3] - qs[-4]
    if not (_angle(dq_k, dq_k1) < dtheta and _angle(dq_k1, dq_k2) < dtheta):
        return None
    n_k, n_k1 = float(np.linalg.norm(dq_k)), float(np.linalg.norm(dq_k1))
    v = np.array([-n_k - n_k1, -n_k, 0.0])  # arc length along the path, 0 at q_k
    d = np.array(ds[-3:])
    a1, b1 = np.polyfit(v[[0, 2]], d[[0, 2]], 1)
    a2, b2, _ = np.polyfit(v, d, 2)
    v1 = -b1 / a1 if a1 != 0 else math.inf  # zero crossing of the line
    v2 = -b2 / (2 * a2) if a2 != 0 else math.inf  # extremum of the parabola
    vmax = vmax_factor * n_k
    if 0 < v2 < v1 < vmax:
        step = v2
    elif 0 < v1 < v2 < vmax or (v2 < 0 < v1 < vmax):
        step = v1
    elif v1 > vmax and v2 > vmax:
        step = vmax
    else:
        return None
    return qs[-1] + step * dq_k / n_k


def accelerated_icp(
    source: np.ndarray,
    target: np.ndarray,
    *,
    dtheta_deg: float | None = 10.0,
    vmax_factor: float = 25.0,
    guard: bool = True,
    start: str = "identity",
    max_iterations: int = 50,
    tolerance: float = 1e-9,
    relative_tolerance: float = 1e-6,
) -> PairRun:
    """ICP ("se3": rotation and translation of x, y, z; label columns untouched) of one (N, D) source against
    one (P, D) target (mm, D >= 3) with Besl-McKay acceleration (``dtheta_deg``: the angle threshold in
    degrees; None: plain ICP, i.e. :func:`reference_icp`), from the identity (``start="identity"``, the
    library's default) or from the translation that puts the source's x, y, z centroid on the target's
    (``"centroid"``, the classic initialisation)."""
    src = np.asarray(source, dtype=np.float64)
    tgt = np.asarray(target, dtype=np.float64)
    if src.ndim != 2 or src.shape[0] < 1 or src.shape[1] < 3:
        raise ValueError(f"source: expected (N >= 1, D >= 3), got shape {src.shape}")
    if tgt.ndim != 2 or tgt.shape[0] < 1 or tgt.shape[1] != src.shape[1]:
        raise ValueError(f"target: expected (P >= 1, D={src.shape[1]}), got shape {tgt.shape}")
    if dtheta_deg is not None and not 0 < dtheta_deg <= 180:
        raise ValueError(f"dtheta_deg: expected None or in (0, 180], got {dtheta_deg}")
    if start not in ("identity", "centroid"):
        raise ValueError(f"start: expected 'identity' or 'centroid', got {start!r}")
    dim = src.shape[1]
    tree = cKDTree(tgt)

    def correspond(rot, trans):
        x = src @ rot.T + trans
        _, idx = tree.query(x, k=1)
        return idx, float(np.mean(np.sum((x - tgt[idx]) ** 2, axis=1)))

    def state(rot, trans, like):
        q = Rotation.from_matrix(rot[:3, :3]).as_quat()
        if like is not None and q @ like[:4] < 0:  # q and -q are one rotation: keep the path continuous
            q = -q
        return np.concatenate([q, trans[:3]])

    def unstate(s):
        rot, trans = np.eye(dim), np.zeros(dim)
        rot[:3, :3] = Rotation.from_quat(s[:4] / np.linalg.norm(s[:4])).as_matrix()
        trans[:3] = s[4:]
        return rot, trans

    rot, trans = np.eye(dim), np.zeros(dim)
    if start == "centroid":
        trans[:3] = tgt[:, :3].mean(0) - src[:, :3].mean(0)
    idx, err = correspond(rot, trans)
    searches, iterations = 1, 0
    qs, ds = [state(rot, trans, None)], []
    while iterations < max_iterations:
        rot, trans = reference_alignment(src, tgt[idx], "se3")
        qs.append(state(rot, trans, qs[-1]))
        ds.append(float(np.mean(np.sum((src @ rot.T + trans - tgt[idx]) ** 2, axis=1))))
        found = None
        if dtheta_deg is not None:
            q_new = _jump(qs, ds, math.radians(dtheta_deg), vmax_factor)
            if q_new is not None:
                rot_j, trans_j = unstate(q_new)
                idx_j, err_j = correspond(rot_j, trans_j)
                searches += 1
                if not guard or err_j <= err:
                    found, qs[-1] = (idx_j, err_j), q_new
        if found is None:
            found = correspond(rot, trans)
            searches += 1
        idx, new_err = found
        iterations += 1
        converged = new_err < tolerance or (err - new_err) <= relative_tolerance * err
        err = new_err
        if converged:
            break
    return PairRun(err, idx, iterations, searches)


# ----------------------------------------------------------------------------- workloads


class Workload(NamedTuple):
    """Test sets (B of (n_b, D)), models (M of (P_m, D)), truth (B,) index of each set's model, cluster (B,)
    id of the draws that share a source (bootstrap unit: the model drawn from, or the held-out exploration)."""

    sets: list[np.ndarray]
    models: list[np.ndarray]
    truth: np.ndarray
    cluster: np.ndarray


def synthetic(n_sets: int, dim: int, seed: int = 1) -> Workload:
    """experiments/benchmark.py's paper workload, columns :dim."""
    bench = load_script(ROOT / "experiments" / "benchmark.py")
    models = bench.make_models(bench.PAPER_MODELS, bench.PAPER_POINTS, seed=0)
    sets, truth = bench.make_test_sets(models, n_sets, range(1, 21), seed=seed, return_models=True)
    return Workload([s[:, :dim] for s in sets], [m[:, :dim] for m in models], truth, truth)


def paper20(n_sets: int, seed: int = 1) -> Workload:
    """3-D ICP on the simulated paper20 world 0, fold 0 (positions, mm)."""
    from omegaconf import OmegaConf

    from iclap_torch.data.folds import fold_split
    from iclap_torch.recognizers import ICPRecognizer
    from iclap_torch.sim.cache import dataset_from_config

    cfg = OmegaConf.to_container(OmegaConf.load(ROOT / "conf" / "dataset" / "paper20.yaml"))
    ds = dataset_from_config(cfg, os.environ.get("ICLAP_DATA_DIR", "~/.cache/iclap_torch"))
    train, test = fold_split(ds.explorations, 0)
    rec = ICPRecognizer(dtype="float64").fit(train)  # the reference clouds ICP registers against
    ids = rec.classes_.tolist()
    models = [c[:n].numpy() for c, n in zip(rec.reference_clouds_, rec.reference_lengths_.tolist())]
    rng = np.random.default_rng(seed)
    sets, truth, cluster = [], [], []
    for i in range(n_sets):
        j = int(rng.integers(len(test)))
        e = test[j]
        m = min(1 + i % 20, len(e.positions))
        sets.append(np.asarray(e.positions[rng.choice(len(e.positions), size=m, replace=False)], dtype=np.float64))
        truth.append(ids.index(e.object_id))
        cluster.append(j)
    return Workload(sets, models, np.array(truth), np.array(cluster))


def paired_interval(a: np.ndarray, b: np.ndarray, cluster: np.ndarray, n_boot: int = 2000, seed: int = 0):
    """Mean of ``b - a`` (per-test-set 0/1 correct) and its 95 % percentile interval by resampling the
    clusters (whole groups of test sets) with replacement; the same resample for both methods."""
    ids, inv = np.unique(cluster, return_inverse=True)
    diff = np.bincount(inv, weights=b.astype(float) - a.astype(float), minlength=len(ids))
    size = np.bincount(inv, minlength=len(ids)).astype(float)
    pick = np.random.default_rng(seed).integers(len(ids), size=(n_boot, len(ids)))
    reps = diff[pick].sum(1) / size[pick].sum(1)
    lo, hi = np.percentile(reps, [2.5, 97.5])
    return float(diff.sum() / size.sum()), float(lo), float(hi)


def compare(work: Workload, settings=SETTINGS, progress: bool = False) -> list[dict]:
    """Plain ICP and each setting (dtheta_deg, guard, start) on every test set against every model; one row per
    setting (the first: plain). Rates: share of test sets whose argmin model is the true one. ``progress``: a
    tqdm bar over the runs (stderr)."""
    from tqdm.auto import tqdm

    sets, models = work.sets, work.models
    bar = tqdm(total=(1 + len(settings)) * len(sets), unit="test set", disable=not progress, leave=False)

    def run(**kw):
        out = []
        for s in sets:
            out.append([accelerated_icp(s, m, **kw) for m in models])
            bar.update()
        return out

    plain = run(dtheta_deg=None)
    searches = sum(r.searches for row in plain for r in row)
    right0 = np.array([np.argmin([r.error for r in row]) for row in plain]) == work.truth
    rows = [{"setting": "plain", "searches_per_pair": searches / (len(sets) * len(models)), "rate": right0.mean()}]
    for dtheta, guard, start in settings:
        acc = run(dtheta_deg=dtheta, guard=guard, start=start)
        pairs = [(a, b) for ra, rb in zip(plain, acc) for a, b in zip(ra, rb)]
        n = len(pairs)
        right = np.array([np.argmin([r.error for r in row]) for row in acc]) == work.truth
        rows.append(
            {
                "setting": (
                    f"{start} start, no acceleration"
                    if dtheta is None
                    else f"{start} start, dtheta {dtheta:g} deg, guard {'on' if guard else 'off'}"
                ),
                "searches_per_pair": sum(b.searches for _, b in pairs) / n,
                "search_ratio": sum(b.searches for _, b in pairs) / searches,
                "same_matches": sum(np.array_equal(a.matches, b.matches) for a, b in pairs) / n,
                "lower": sum(b.error < a.error * (1 - 1e-9) for a, b in pairs) / n,
                "higher": sum(b.error > a.error * (1 + 1e-9) for a, b in pairs) / n,
                "same_winner": float(
                    np.mean(
                        [
                            np.argmin([r.error for r in ra]) == np.argmin([r.error for r in rb])
                            for ra, rb in zip(plain, acc)
                        ]
                    )
                ),
                "rate": right.mean(),
                "rate_difference": paired_interval(right0, right, work.cluster),
            }
        )
    bar.close()
    return rows


def print_table(name: str, rows: list[dict]) -> None:
    print(f"\n## {name}\n")
    print(
        "| setting | searches / pair | / plain | same final matches | lower error | higher error | same winner "
        "| rate | rate - plain [95 % paired CI] |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        if r["setting"] == "plain":
            print(
                f"| plain ICP, identity start | {r['searches_per_pair']:.2f} | 1 | - | - | - | - | {r['rate']:.1%} | - |"
            )
            continue
        d, lo, hi = r["rate_difference"]
        print(
            f"| {r['setting']} | {r['searches_per_pair']:.2f} | {r['search_ratio']:.3f} | {r['same_matches']:.1%} | "
            f"{r['lower']:.1%} | {r['higher']:.1%} | {r['same_winner']:.1%} | {r['rate']:.1%} | "
            f"{100 * d:+.1f} [{100 * lo:+.1f}, {100 * hi:+.1f}] |"
        )


def main(argv: Sequence[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sets", type=int, default=100, help="test sets per workload (each against every model)")
    ap.add_argument("--no-dataset", action="store_true", help="skip the simulated paper20 workload")
    args = ap.parse_args(argv)
    if args.sets < 1:
        raise SystemExit(f"--sets: expected >= 1, got {args.sets}")
    for dim, name in ((3, "synthetic paper workload, ICP (3-D)"), (4, "synthetic paper workload, iCLAP (4-D)")):
        print_table(f"{name}, {args.sets} test sets x 20 models", compare(synthetic(args.sets, dim), progress=True))
    if not args.no_dataset:
        work = paper20(args.sets)
        print_table(
            f"simulated paper20 world 0 fold 0, ICP (3-D), {args.sets} test sets x {len(work.models)} models "
            "(SIMULATED data)",
            compare(work, progress=True),
        )


if __name__ == "__main__":
    main()
