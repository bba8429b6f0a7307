"""The learned iCLAP rows against ICP and iCLAP-Zernike on one dataset, one fold per process, paired.

    python experiments/learned_study.py run --dataset-seed 7 --fold 0 --out runs/learned_study   # one fold
    python experiments/learned_study.py summarize --out runs/learned_study                       # all folds

``run`` evaluates ``icp``, ``iclap/zernike`` (label_scale auto, as the main
job) and ``iclap/learned`` (LearnedICLAPRecognizer, trained in each fold's
fit on that fold's training explorations only) with
``iclap_torch.evaluation.leave_one_out`` on the given fold (the same draws
for every method) and writes ``fold_<f>.json``. Folds are independent, so
they can run as parallel processes. ``summarize`` pools the folds and prints
rates and paired differences (learned - other) with 95 % intervals: a
t-interval over the folds' mean differences and a bootstrap over
(fold, object) cells of the same draws.
"""

from __future__ import annotations

import argparse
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


def methods(learned_params: dict) -> dict:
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
        methods(json.loads(args.learned)),
        touches=args.touches,
        repeats=args.repeats,
        folds=[args.fold],
        progress=False,
    )
    res.meta["wall_s"] = time.perf_counter() - t0
    res.meta["load"] = os.getloadavg()
    res.meta["learned_fit_cpu_s"] = FIT_CPU_S
    res.meta["threads"] = args.threads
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
    s = sub.add_parser("summarize")
    s.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    (run if args.cmd == "run" else summarize)(args)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
