"""The learned iCLAP rows against ICP and iCLAP-Zernike on one dataset, one fold per process, paired.

    python experiments/learned_study.py run --dataset-seed 7 --fold 0 --out runs/learned_study   # one fold
    python experiments/learned_study.py summarize --out runs/learned_study                       # all folds
    # a training setting against the default on the same draws (only the learned row, then paired):
    python experiments/learned_study.py run --dataset-seed 7 --fold 0 --out runs/learned_fast --only-learned \
        --learned '{"max_reference_readings": 100, "train_max_iterations": 5}'
    python experiments/learned_study.py compare --out runs/learned_fast --baseline runs/learned_study
    # the learned row of experiment=paper_learned (some worlds) against the main job's rows, same draws:
    python experiments/learned_study.py mainjob --run results/paper_learned/results.json --main results/paper/results.json

``run`` evaluates ``icp``, ``iclap/zernike`` (label_scale auto, as the main
job) and ``iclap/learned`` (LearnedICLAPRecognizer, trained in each fold's
fit on that fold's training explorations only) with
``iclap_torch.evaluation.leave_one_out`` on the given fold (the same draws
for every method) and writes ``fold_<f>.json``. Folds are independent, so
they can run as parallel processes. ``summarize`` pools the folds and prints
rates and paired differences (learned - other) with 95 % intervals: a
t-interval over the folds' mean differences and a bootstrap over
(fold, object) cells of the same draws. ``compare`` pairs the learned rows
of two such runs (identical draws, checked by ``check_paired``) with the
hierarchical bootstrap of :func:`iclap_torch.evaluation.stats.paired_difference`
(folds and draws resampled).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time
from pathlib import Path

if __name__ == "__main__":  # before torch is imported: idle OpenMP threads sleep (iclap_torch.runtime)
    from iclap_torch.runtime import configure_threads

    configure_threads()

import numpy as np  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402

from iclap_torch.evaluation import EvaluationResult, leave_one_out  # noqa: E402
from iclap_torch.recognizers import ICLAPRecognizer, ICPRecognizer, LearnedICLAPRecognizer  # noqa: E402
from iclap_torch.runtime import configure_threads  # noqa: E402
from iclap_torch.sim.cache import dataset_from_config as build_dataset  # noqa: E402  (same dataset configs and cache)

CONF = Path(__file__).resolve().parent.parent / "conf"
FIT_CPU_S: list[float] = []


class TimedLearnedICLAPRecognizer(LearnedICLAPRecognizer):
    """Records the process CPU seconds of each fit (on a shared machine, wall seconds measure the load)."""

    def fit(self, explorations, y=None):
        c0 = time.process_time()
        out = super().fit(explorations, y)
        FIT_CPU_S.append(time.process_time() - c0)
        return out


def methods(learned_params: dict, only_learned: bool = False) -> dict:
    if only_learned:
        return {"iclap/learned": TimedLearnedICLAPRecognizer(**learned_params)}
    zer = OmegaConf.to_container(OmegaConf.load(CONF / "descriptor" / "zernike.yaml"), resolve=True)["params"]
    return {
        "icp": ICPRecognizer(),
        "iclap/zernike": ICLAPRecognizer(descriptor="zernike", descriptor_params=dict(zer), k=50, label_scale="auto"),
        "iclap/learned": TimedLearnedICLAPRecognizer(**learned_params),
    }


def run(args) -> None:
    configure_threads(args.threads)
    dcfg = OmegaConf.load(CONF / "dataset" / "paper20.yaml")
    dcfg.seed = args.dataset_seed
    ds = build_dataset(dcfg, os.environ.get("ICLAP_DATA_DIR", str(Path.home() / ".cache" / "iclap_torch")))
    t0 = time.perf_counter()
    res = leave_one_out(
        ds,
        methods(json.loads(args.learned), args.only_learned),
        touches=args.touches,
        repeats=args.repeats,
        folds=[args.fold],
        progress=False,
    )
    res.meta["wall_s"] = time.perf_counter() - t0
    res.meta["load"] = os.getloadavg()
    res.meta["learned_fit_cpu_s"] = FIT_CPU_S
    res.meta["threads"] = args.threads
    res.meta["learned_params"] = json.loads(args.learned)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    res.to_json(out / f"fold_{args.fold}.json")
    print(json.dumps({"fold": args.fold, "timings": res.timings, "rates": res.rates()}, default=str))


def summarize(args) -> None:
    parts = [EvaluationResult.from_json(p) for p in sorted(Path(args.out).glob("fold_*.json"))]
    if not parts:
        raise SystemExit(f"--out: no fold_*.json in {args.out}")
    methods_ = parts[0].methods
    rng = np.random.default_rng(0)
    print(f"folds {[p.folds[0] for p in parts]}")
    for p in parts:
        print(
            f"fold {p.folds[0]}: fit s "
            + ", ".join(f"{m} {np.mean(p.timings[m]['fit_s']):.0f}" for m in methods_)
            + f"; learned fit CPU s {p.meta.get('learned_fit_cpu_s')} ({p.meta.get('threads')} thread(s));"
            f" load {p.meta.get('load')}"
        )
    touches = parts[0].touches
    for m in touches:
        correct = {k: [] for k in methods_}
        cells = []
        for p in parts:
            sel = p.m == m
            for k in methods_:
                correct[k].append((p.predictions[k][sel] == p.object_id[sel]).astype(float))
            cells.append(p.fold[sel] * 1000 + p.object_id[sel])
        cells = np.concatenate(cells)
        c = {k: np.concatenate(v) for k, v in correct.items()}
        line = f"m={m}: " + ", ".join(f"{k} {100 * c[k].mean():.1f}" for k in methods_)
        for other in [k for k in methods_ if k != "iclap/learned"]:
            d = c["iclap/learned"] - c[other]
            per_fold = [float(np.mean(x - y)) for x, y in zip(correct["iclap/learned"], correct[other])]
            ids = np.unique(cells)
            cell_means = np.array([d[cells == i].mean() for i in ids])
            boot = [rng.choice(cell_means, len(cell_means)).mean() for _ in range(2000)]
            lo, hi = np.percentile(boot, [2.5, 97.5])
            line += (
                f" | learned - {other}: {100 * d.mean():+.1f} [{100 * lo:+.1f}, {100 * hi:+.1f}] (bootstrap over "
                f"{len(ids)} fold x object cells; per fold {', '.join(f'{100 * x:+.1f}' for x in per_fold)})"
            )
        print(line)


def _folds(out: str | Path, folds) -> EvaluationResult:
    """The fold_<f>.json of one run as one single-world result (folds pooled)."""
    cat = EvaluationResult.concat([EvaluationResult.from_json(Path(out) / f"fold_{f}.json") for f in folds])
    return dataclasses.replace(cat, world=np.zeros(cat.num_draws, dtype=np.int64))


def compare(args) -> None:
    """Paired difference of the learned rows, this run - the baseline run, on the folds both hold."""
    from iclap_torch.evaluation.stats import check_paired, paired_difference

    have = [{int(p.stem.split("_")[1]) for p in Path(d).glob("fold_*.json")} for d in (args.out, args.baseline)]
    folds = sorted(have[0] & have[1])
    if not folds:
        raise SystemExit(f"no fold_*.json common to {args.out} and {args.baseline}")
    a, b = _folds(args.out, folds), _folds(args.baseline, folds)
    check_paired(a, b)
    name = "iclap/learned"
    hier = paired_difference(a, name, name, other=b, levels=("fold", "draw"))
    rng = np.random.default_rng(0)
    print(f"folds {folds}: {args.out} - {args.baseline} ({name}), same draws (check_paired)")
    for j, m in enumerate(hier.touches):
        sel = a.m == m
        d = (a.predictions[name][sel] == a.object_id[sel]).astype(float) - (
            b.predictions[name][sel] == b.object_id[sel]
        ).astype(float)
        cells = a.fold[sel] * 1000 + a.object_id[sel]
        means = np.array([d[cells == c].mean() for c in np.unique(cells)])
        lo, hi = np.percentile([rng.choice(means, len(means)).mean() for _ in range(4000)], [2.5, 97.5])
        ra, rb = a.correct(name)[sel].mean(), b.correct(name)[sel].mean()
        print(
            f"m={m}: {100 * ra:.1f} vs {100 * rb:.1f}: {100 * d.mean():+.1f} points, 95 % bootstrap over "
            f"{len(means)} (fold, object) cells [{100 * lo:+.1f}, {100 * hi:+.1f}]; hierarchical (folds, draws) "
            f"[{100 * hier.ci_low[j]:+.1f}, {100 * hier.ci_high[j]:+.1f}]"
        )
    for label, r in (("this", a), ("baseline", b)):
        print(label, [(w.get("learned_fit_cpu_s"), w.get("threads"), w.get("load")) for w in r.meta["worlds"]])


def mainjob(args) -> None:
    """The learned row of ``experiment=paper_learned`` runs paired with the main job's rows on the same draws.

    Each ``--run`` results.json holds iclap/learned on some worlds of the main job (e.g. ``dataset.seeds=[0]``,
    or only some methods); every other method comes from the ``--main`` results.json (``experiment=paper``),
    on the same worlds, after checking that the draws are identical and that methods present in both agree.
    """
    from iclap_torch.evaluation.stats import bootstrap_rates, check_paired

    main_res = EvaluationResult.from_json(args.main)
    runs = [EvaluationResult.from_json(p) for p in args.run]
    parts = []
    for r in runs:
        for w in r.worlds:
            rw, mw = r.world_result(w), main_res.world_result(w)
            check_paired(mw, rw)
            for k in set(rw.methods) & set(mw.methods):
                same = float(np.mean(rw.predictions[k] == mw.predictions[k]))
                print(f"world {w}: {k} predictions equal to the main job's on {100 * same:.2f} % of the draws")
            parts.append((w, rw, mw))
    parts.sort(key=lambda x: x[0])
    worlds = [w for w, _, _ in parts]
    main_w = EvaluationResult.concat([mw for _, _, mw in parts], worlds=worlds)
    learned = np.concatenate([rw.correct("iclap/learned") for _, rw, _ in parts])
    others = [m for m in args.against if m in main_w.methods]
    boot = bootstrap_rates(main_w, others + ["iclap/learned"], correct={"iclap/learned": learned}, seed=0)
    touches = [t for t in (1, 5, 10, 20) if t in boot.touches]
    print(f"worlds {worlds} ({main_w.num_draws // len(main_w.touches)} draws per m); 95 % hierarchical bootstrap")
    rate, lo, hi = boot.interval("iclap/learned")
    best = int(np.nanargmax(rate))
    print(
        f"iclap/learned best rate {100 * rate[best]:.1f} % [{100 * lo[best]:.1f}, {100 * hi[best]:.1f}] "
        f"(m={boot.touches[best]}); "
        + ", ".join(
            f"m={t}: {100 * rate[boot.touches.index(t)]:.1f} [{100 * lo[boot.touches.index(t)]:.1f}, "
            f"{100 * hi[boot.touches.index(t)]:.1f}]"
            for t in touches
        )
    )
    print("| comparison | " + " | ".join(f"m={t}" for t in touches) + " |")
    print("|---|" + "---|" * len(touches))
    for other in others:
        d = boot.difference("iclap/learned", other)
        cells = []
        for t in touches:
            x = d.at(t)
            mark = "*" if x["significant"] else ""
            cells.append(f"{100 * x['mean']:+.1f} [{100 * x['ci_low']:+.1f}, {100 * x['ci_high']:+.1f}]{mark}")
        print(f"| iCLAP learned - {other} | " + " | ".join(cells) + " |")
    fit = [x for r in runs for x in r.timings.get("iclap/learned", {}).get("fit_s", [])]
    print(f"learned fit wall s per fold: {[round(x) for x in fit]}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run")
    r.add_argument("--dataset-seed", type=int, default=7)
    r.add_argument("--fold", type=int, required=True)
    r.add_argument("--out", required=True)
    r.add_argument("--threads", type=int, default=1)
    r.add_argument("--repeats", type=int, default=10)
    r.add_argument("--touches", nargs="+", type=int, default=[1, 5, 10, 20])
    r.add_argument("--learned", default="{}", help="LearnedICLAPRecognizer parameters as JSON")
    r.add_argument("--only-learned", action="store_true", help="evaluate only iclap/learned (to pair with a run)")
    s = sub.add_parser("summarize")
    s.add_argument("--out", required=True)
    c = sub.add_parser("compare")
    c.add_argument("--out", required=True)
    c.add_argument("--baseline", required=True)
    j = sub.add_parser("mainjob")
    j.add_argument("--run", nargs="+", required=True, help="results.json of experiment=paper_learned run(s)")
    j.add_argument("--main", required=True, help="results.json of experiment=paper")
    j.add_argument(
        "--against",
        nargs="+",
        default=["icp", "iclap/zernike", "iclap/tactile_sift", "iclap-ordered/zernike", "iclap-pca/tactile_sift"],
    )
    args = ap.parse_args(argv)
    {"run": run, "summarize": summarize, "compare": compare, "mainjob": mainjob}[args.cmd](args)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
