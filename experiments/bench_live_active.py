"""Live cost of one contact with a suggesting policy: replay against surface planning, side by side.

    python experiments/bench_live_active.py [--explorations 10] [--touches 10] [--threads 2]
                                              # simulated paper20 world 0, fold 0 held out

Fits iCLAP (Zernike, k = 50, label_scale / temperature / pose_prior_mm "auto") on explorations 1-4,
then for 10 held-out explorations and m = 1..10 readings times what ``iclap recognize --suggest
--posterior policy`` does after each contact: one registration of the readings, the policy's
posterior and the proposal. Prints mean / max seconds per
contact for ``ActiveTouches()`` (replay) and ``ActiveTouches(criterion="surface")`` and their
ratio; the live budget at 5 touches/s is 0.2 s.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np
import torch
from omegaconf import OmegaConf

from iclap_torch.active import ActiveTouches, ObjectSurfaces
from iclap_torch.data.folds import fold_split
from iclap_torch.recognizers import ICLAPRecognizer
from iclap_torch.sim.cache import dataset_from_config

ROOT = Path(__file__).resolve().parents[1]


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--explorations", type=int, default=10, help="held-out explorations timed (default 10)")
    p.add_argument("--touches", type=int, default=10, help="contacts per exploration, m = 1..N (default 10)")
    p.add_argument("--threads", type=int, default=2, help="torch threads (default 2)")
    args = p.parse_args(argv)
    for name in ("explorations", "touches", "threads"):
        if getattr(args, name) < 1:
            p.error(f"--{name}: must be >= 1, got {getattr(args, name)}")
    return args


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    cfg = OmegaConf.to_container(OmegaConf.load(ROOT / "conf" / "dataset" / "paper20.yaml"))
    ds = dataset_from_config(cfg, os.environ.get("ICLAP_DATA_DIR", "~/.cache/iclap_torch"))
    train, test = fold_split(ds.explorations, 0)
    rec = ICLAPRecognizer(descriptor="zernike", k=50, label_scale="auto", temperature="auto", pose_prior_mm="auto").fit(
        train
    )
    print(
        f"fitted: label_scale_ {rec.label_scale_}, temperature_ {rec.temperature_}, pose_prior_mm_ {rec.pose_prior_mm_}"
    )
    surfaces = ObjectSurfaces.from_explorations(train, rec.classes_, ds.sensor)
    policies = {
        "replay": lambda: ActiveTouches(rec, initial=None),
        "surface": lambda: ActiveTouches(rec, initial=None, criterion="surface", surfaces=surfaces),
    }
    times: dict[str, list[float]] = {k: [] for k in policies}
    rng = np.random.default_rng(0)
    for e in test[: args.explorations]:
        n = min(args.touches, len(e))
        idx = rng.choice(len(e), n, replace=False)
        for m in range(1, n + 1):
            readings = e.subset(idx[:m])
            for name, make in policies.items():
                policy = make().reset(0)
                t0 = time.perf_counter()
                res = rec.register([readings])  # as recognize_live(posterior="policy") after each contact
                policy.posterior(readings, result=res)
                policy.propose(readings, result=res)
                times[name].append(time.perf_counter() - t0)
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores; {len(times['replay'])} contacts each")
    for name, v in times.items():
        print(f"{name:8s} mean {np.mean(v) * 1e3:6.1f} ms  max {np.max(v) * 1e3:6.1f} ms per contact (budget 200 ms)")
    print(f"surface / replay: {np.mean(times['surface']) / np.mean(times['replay']):.2f}x")


if __name__ == "__main__":
    main()
