"""Side by side: the main job's evaluation with and without the issue-18 speed-ups, identical results.

    python experiments/bench_main_job.py                      # fold 0 of experiment=paper, world 0, 2 rounds
    python experiments/bench_main_job.py --folds 0 1 2 3 4 --rounds 1
    python experiments/bench_main_job.py --before original    # against the engine before issue 18

Runs :func:`iclap_torch.evaluation.leave_one_out` on the main job's methods (``experiment=paper``, composed with
Hydra; the dataset from the simulator cache) alternately in two settings, in one process. ``--before`` picks
the baseline:

* ``original``: features and codebooks recomputed by every method (``share_fits=False``), the compiled kernel
  limited to D <= 4 (so the iCLAP-PCA rows, D = 5, run in the torch engine, as before issue 18), full
  registration in the ``label_scale="auto"`` search, one C step per ICP iteration;
* ``step-loop`` (default): shared features and codebooks, the kernel for D = 5, the exact-argmin pruning loop,
  one C step per ICP iteration with the rotation solved in torch between steps (the engine of the 16 Dec
  evening round);

against **after**: the current defaults (the whole ICP iteration in C, ``icp.WHOLE_LOOP``; full registration
instead of the Python pruning loop, which the C loop outruns).

It prints, per method, how many draws are predicted differently in the two settings (0 expected where only
sharing changes; the engines agree to float32 rounding, so a near-tie of two models may flip), the CPU and
wall seconds of each setting (min over the rounds), their ratio, the stage profile of the last "after" round
and the load; it exits with 1 when more than 0.1 % of a method's draws differ.
The simulation (cached) and the outputs (figures, TensorBoard) are not part of this benchmark.
"""

from __future__ import annotations

if __name__ == "__main__":
    from iclap_torch.runtime import configure_threads

    configure_threads(1)

import argparse
import importlib.util
import os
import time
from pathlib import Path

import numpy as np

from iclap_torch.evaluation import leave_one_out
from iclap_torch.profiling import profile
from iclap_torch.recognizers.registration import _RegistrationRecognizer
from iclap_torch.registration import _fused_nn
from iclap_torch.registration import icp as icp_module

ROOT = Path(__file__).resolve().parents[1]


def _recognize_module():
    spec = importlib.util.spec_from_file_location("recognize", ROOT / "experiments" / "recognize.py")
    mod = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    spec.loader.exec_module(mod)
    return mod


BASELINES = ("original", "step-loop")


def _setting(name: str) -> bool:
    """Apply a setting ("original", "step-loop" or "after"); returns whether methods share fits."""
    _fused_nn.MAX_DIM = 4 if name == "original" else 5
    _RegistrationRecognizer.argmin_fast_path = name != "original"
    icp_module.WHOLE_LOOP = name == "after"
    return name != "original"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--folds", type=int, nargs="+", default=[0], help="held-out exploration indices (default 0)")
    ap.add_argument("--rounds", type=int, default=2, help="alternating before/after rounds (default 2)")
    ap.add_argument("--world", type=int, default=0, help="dataset seed (default 0)")
    ap.add_argument("--before", choices=BASELINES, default="step-loop", help="the baseline (default step-loop)")
    ap.add_argument("overrides", nargs="*", help="extra Hydra overrides, e.g. eval.repeats=2")
    args = ap.parse_args(argv)
    from hydra import compose, initialize_config_dir

    rec = _recognize_module()
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("config", overrides=["experiment=paper", *args.overrides])
    dataset = rec.build_dataset(cfg.dataset, cfg.data_dir, seed=args.world)
    ev = cfg.eval
    times: dict[str, list[tuple[float, float]]] = {"before": [], "after": []}
    preds: dict[str, dict] = {}
    prof = None
    for r in range(args.rounds):
        for name in ("before", "after"):
            share = _setting(args.before if name == "before" else "after")
            recognizers = rec.build_recognizers(cfg.methods)
            t0, c0 = time.perf_counter(), time.process_time()
            with profile() as p:
                res = leave_one_out(
                    dataset,
                    recognizers,
                    touches=list(ev.touches),
                    repeats=int(ev.repeats),
                    seed=int(ev.seed),
                    folds=args.folds,
                    progress=False,
                    share_fits=share,
                )
            times[name].append((time.process_time() - c0, time.perf_counter() - t0))
            print(f"round {r} {name}: CPU {times[name][-1][0]:.1f} s, wall {times[name][-1][1]:.1f} s", flush=True)
            if name == "after":
                prof = p
            if name in preds:
                continue
            preds[name] = res.predictions
    _setting("after")
    same = all(np.array_equal(preds["before"][k], preds["after"][k]) for k in preds["before"])
    close = True
    for k in preds["before"]:
        diff = int(np.sum(preds["before"][k] != preds["after"][k]))
        close &= diff <= 0.001 * len(preds["before"][k])
        print(f"  {k:30s} draws predicted differently: {diff} of {len(preds['before'][k])}")
    cb, wb = min(t[0] for t in times["before"]), min(t[1] for t in times["before"])
    ca, wa = min(t[0] for t in times["after"]), min(t[1] for t in times["after"])
    print(f"methods: {len(preds['before'])}, folds {args.folds}, world {args.world}, {args.rounds} round(s)")
    print(f"before ({args.before}): CPU {cb:.1f} s, wall {wb:.1f} s;  after: CPU {ca:.1f} s, wall {wa:.1f} s")
    print(f"ratio before/after: CPU {cb / ca:.2f}x, wall {wb / wa:.2f}x;  all predictions identical: {same}")
    print("load average (1, 5, 15 min):", " ".join(f"{x:.2f}" for x in os.getloadavg()))
    if prof is not None:
        print("\nstage profile of the last 'after' round:\n" + prof.markdown(skip=1, min_share=0.005))
    return 0 if close else 1


if __name__ == "__main__":
    raise SystemExit(main())
