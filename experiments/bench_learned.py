"""Benchmark of LearnedICLAPRecognizer.fit: time and rate of training settings, side by side.

    python experiments/bench_learned.py                        # paper20, fold 0, the default + variants
    python experiments/bench_learned.py --variants default previous --folds 0 --threads 2
    python experiments/bench_learned.py --profile default      # cProfile of one fit (top functions)

For each variant, ``fit`` runs on the training explorations of each fold
(index != fold: 4 explorations per object on paper20, the validation split is
one of them) and the rate is measured on the held-out exploration (touches
1, 5, 10, 20; ``--repeats`` draws each, the protocol's draws). Prints fit
seconds (wall and process CPU: on a loaded machine the CPU seconds / threads
approximate the wall time of an idle one), the ratio to the first variant,
rates, and the machine's load average (``os.getloadavg``) before and after
each fit: absolute times on a shared machine are noisy, the ratios of one
run are the comparison.
Not a test: nothing here asserts a time.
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

from iclap_torch.data.folds import draw_rng, draw_test_sets, fold_split  # noqa: E402
from iclap_torch.recognizers import LearnedICLAPRecognizer  # noqa: E402
from iclap_torch.runtime import configure_threads  # noqa: E402
from iclap_torch.sim.cache import dataset_from_config as build_dataset  # noqa: E402  (same dataset configs and cache)

CONF = Path(__file__).resolve().parent.parent / "conf"

#: variants: LearnedICLAPRecognizer parameters over the defaults
VARIANTS = {
    "default": {},
    # the defaults before issue 17's fit-time study (references of 150 readings, 10 ICP iterations in the loss)
    "previous": {"max_reference_readings": 150, "train_max_iterations": 10},
    "steps500": {"steps": 500},
    "steps150": {"steps": 150},
    "icp5": {"train_max_iterations": 5},
    "ref100": {"max_reference_readings": 100},
    "nn": {"objective": "nn", "queries_per_object": 8, "max_reference_readings": 300},
    "patience2": {"patience": 2},
    "short": {"steps": 60, "validate_every": 30},
    "fast": {"max_reference_readings": 100, "train_max_iterations": 5},  # = the default since issue 17
}


def rates(rec, test, touches, repeats, seed=0, fold=0) -> dict[int, float]:
    """{m: rate} on draws of the held-out explorations (the protocol's draws for this fold)."""
    out = {}
    for m in touches:
        sets, truth = [], []
        for e in test:
            if len(e) < m:
                continue
            for idx in draw_test_sets(len(e), m, repeats, draw_rng(seed, fold, e.object_id, m)):
                sets.append(e.subset(idx))
                truth.append(e.object_id)
        out[m] = float(np.mean(rec.predict(sets) == np.asarray(truth)))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--variants", nargs="+", default=["default"], help=f"of {sorted(VARIANTS)}")
    ap.add_argument("--folds", nargs="+", type=int, default=[0])
    ap.add_argument("--dataset", default="paper20", help="conf/dataset/<name>.yaml")
    ap.add_argument("--dataset-seed", type=int, default=None)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--touches", nargs="+", type=int, default=[1, 5, 10, 20])
    ap.add_argument("--profile", default=None, help="cProfile one fit of this variant and print the top functions")
    ap.add_argument("--json", default=None, help="write the results here")
    args = ap.parse_args(argv)
    configure_threads(args.threads)
    dcfg = OmegaConf.load(CONF / "dataset" / f"{args.dataset}.yaml")
    if args.dataset_seed is not None:
        dcfg.seed = args.dataset_seed
    data_dir = os.environ.get("ICLAP_DATA_DIR", str(Path.home() / ".cache" / "iclap_torch"))
    ds = build_dataset(dcfg, data_dir)
    print(ds.summary().splitlines()[0])
    if args.profile:
        import cProfile
        import pstats

        train, _ = fold_split(ds.explorations, args.folds[0])
        prof = cProfile.Profile()
        t0, c0 = time.perf_counter(), time.process_time()
        prof.runcall(LearnedICLAPRecognizer(**VARIANTS[args.profile]).fit, train)
        print(
            f"fit {time.perf_counter() - t0:.1f} s wall, {time.process_time() - c0:.1f} s CPU, load {os.getloadavg()}"
        )
        pstats.Stats(prof).sort_stats("cumulative").print_stats(30)
        return 0
    results = []
    for name in args.variants:
        if name not in VARIANTS:
            raise SystemExit(f"--variants: unknown {name!r}, expected of {sorted(VARIANTS)}")
        for f in args.folds:
            train, test = fold_split(ds.explorations, f)
            load0 = os.getloadavg()[0]
            t0, c0 = time.perf_counter(), time.process_time()
            rec = LearnedICLAPRecognizer(**VARIANTS[name]).fit(train)
            fit_s, cpu_s = time.perf_counter() - t0, time.process_time() - c0
            load1 = os.getloadavg()[0]
            r = rates(rec, test, args.touches, args.repeats, fold=f)
            results.append(
                {
                    "variant": name,
                    "fold": f,
                    "fit_s": fit_s,
                    "cpu_s": cpu_s,
                    "load": [load0, load1],
                    "steps": rec.steps_,
                    "label_scale": rec.label_scale_,
                    "rates": r,
                }
            )
            base = next(x["fit_s"] for x in results if x["fold"] == f)
            base_cpu = next(x["cpu_s"] for x in results if x["fold"] == f)
            print(
                f"{name:>10} fold {f}: fit {fit_s:6.1f} s wall, {cpu_s:6.1f} s CPU (x{cpu_s / base_cpu:.2f} of "
                f"{args.variants[0]} in CPU, x{fit_s / base:.2f} wall), "
                f"load {load0:.1f}->{load1:.1f}, step kept {rec.steps_}, label_scale {rec.label_scale_:g}, "
                + ", ".join(f"m={m}: {v:.3f}" for m, v in r.items()),
                flush=True,
            )
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
