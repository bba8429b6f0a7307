"""Descriptor geometry on other simulated arrays: the sensor rule and ``"auto"`` vs fixed values.

For each simulated array (default 28 x 50 at 1 mm and 16 x 16 at 4.7 mm,
uSkin-like) the paper's protocol (leave one exploration out, m touches, 10
draws per held-out exploration and m, k = 50) runs BoW with

* Zernike, ``radius_scale`` fixed at 0.2, 0.3, 0.4 and 0.5 (0.5 is the
  sensor rule: half the upsampled long side) and ``descriptor_params="auto"``
  (chosen per fold on the training explorations only);
* Tactile-SIFT, ``n_patches`` fixed at 2, 3 (the rule) and 4, and ``"auto"``.

It prints the rates and, for the rule and for auto, the paired difference
to the best fixed value at each m (chosen after the fact, so the best fixed
value is optimistic) with a 95 % interval from a bootstrap over the held-out
explorations (same draws for every method). Results land in
``results/sensor_params/<sensor>.json`` and ``summary.md``.

    python experiments/sensor_params.py                         # both arrays (about 20-30 min on 2 cores)
    python experiments/sensor_params.py --sensors 16x16@4.7 --num-objects 6 --max-readings 20   # quick

All numbers are measured on simulated data (``iclap_torch.sim``).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from iclap_torch.data import SensorSpec  # noqa: E402
from iclap_torch.evaluation import leave_one_out  # noqa: E402
from iclap_torch.recognizers import BoWRecognizer  # noqa: E402

ZERNIKE = (0.2, 0.3, 0.4, 0.5)
ZERNIKE_RULE = 0.5
SIFT = (2, 3, 4)
SIFT_RULE = 3


def methods(k: int) -> dict:
    out = {}
    for f in ZERNIKE:
        out[f"bow/zernike r={f}"] = BoWRecognizer("zernike", {"radius_scale": f}, k=k)
    out["bow/zernike auto"] = BoWRecognizer("zernike", "auto", k=k)
    for n in SIFT:
        out[f"bow/tactile_sift n={n}"] = BoWRecognizer("tactile_sift", {"n_patches": n}, k=k)
    out["bow/tactile_sift auto"] = BoWRecognizer("tactile_sift", "auto", k=k)
    return out


def paired_interval(result, a: str, b: str, m: int, n_boot: int = 2000, seed: int = 0) -> tuple[float, float, float]:
    """Rate(a) - rate(b) at m, points, with a 95 % bootstrap interval over held-out explorations."""
    sel = result.m == m
    d = result.correct(a)[sel].astype(float) - result.correct(b)[sel].astype(float)
    clusters = result.fold[sel] * 100000 + result.object_id[sel]
    keys, inv = np.unique(clusters, return_inverse=True)
    sums = np.bincount(inv, d, len(keys))
    counts = np.bincount(inv, None, len(keys))
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(keys), (n_boot, len(keys)))
    boot = sums[idx].sum(1) / counts[idx].sum(1)
    return 100 * d.mean(), 100 * np.percentile(boot, 2.5), 100 * np.percentile(boot, 97.5)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sensors", nargs="+", default=["28x50@1.0", "16x16@4.7"])
    ap.add_argument("--num-objects", type=int, default=None, help="first N of paper20 (default all 20)")
    ap.add_argument("--explorations", type=int, default=5)
    ap.add_argument("--max-readings", type=int, default=30, help="readings per exploration at most (simulation time)")
    ap.add_argument("--touches", type=int, nargs="+", default=[1, 3, 5, 10])
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--k", type=int, default=50)
    ap.add_argument("--data-dir", default=str(Path.home() / ".cache" / "iclap_torch"))
    ap.add_argument("--out", default="results/sensor_params")
    args = ap.parse_args(argv)
    from iclap_torch.sim.cache import cached_simulation

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    lines = [
        f"# Descriptor geometry on other simulated arrays (BoW, k = {int(args.k)}; measured on simulated data)",
        "",
    ]
    for text in args.sensors:
        spec = SensorSpec.parse(text)
        settings = {
            "sensor": spec.to_json(),
            "objects": "paper20",
            "explorations": args.explorations,
            "seed": 0,
            "num_objects": args.num_objects,
            "pose_jitter_mm": 3.0,
            "pose_jitter_deg": 5.0,
            "exploration": {"max_readings": args.max_readings, "min_readings": min(20, args.max_readings)},
        }
        t0 = time.perf_counter()
        ds = cached_simulation(settings, args.data_dir)
        print(ds.summary(), f"\n(dataset ready in {time.perf_counter() - t0:.0f} s)", flush=True)
        t0 = time.perf_counter()
        res = leave_one_out(ds, methods(args.k), touches=args.touches, repeats=args.repeats, seed=0, progress=False)
        wall = time.perf_counter() - t0
        res.meta["sensor"] = spec.to_json()
        res.to_json(out / f"{spec.rows}x{spec.cols}.json")
        rates = res.rates()
        lines += [
            f"## {spec.rows} x {spec.cols} taxels, pitch {spec.pitch_mm[0]:g} mm (pad {spec.size_mm[0]:g} x {spec.size_mm[1]:g} mm); "
            f"{len(ds.objects)} objects, {ds.num_readings} readings, {wall:.0f} s",
            "",
        ]
        lines.append("| method | " + " | ".join(f"m={m}" for m in args.touches) + " |")
        lines.append("|---|" + "---|" * len(args.touches))
        for name in res.methods:
            lines.append(f"| {name} | " + " | ".join(f"{100 * rates[name][m]:.1f}" for m in args.touches) + " |")
        lines.append("")
        lines.append(
            "Paired difference to the best fixed value at each m (points, 95 % bootstrap interval over held-out explorations):"
        )
        lines.append("")
        lines.append("| comparison | " + " | ".join(f"m={m}" for m in args.touches) + " |")
        lines.append("|---|" + "---|" * len(args.touches))
        for desc, fixed, rule in (
            ("zernike", [f"bow/zernike r={f}" for f in ZERNIKE], f"bow/zernike r={ZERNIKE_RULE}"),
            ("tactile_sift", [f"bow/tactile_sift n={n}" for n in SIFT], f"bow/tactile_sift n={SIFT_RULE}"),
        ):
            for label, name in (("rule", rule), ("auto", f"bow/{desc} auto")):
                cells = []
                for m in args.touches:
                    best = max(fixed, key=lambda f: rates[f][m])
                    d, lo, hi = paired_interval(res, name, best, m)
                    cells.append(f"{d:+.1f} [{lo:+.1f}, {hi:+.1f}] vs {best.split()[-1]}")
                lines.append(f"| {desc} {label} - best fixed | " + " | ".join(cells) + " |")
        lines.append("")
        print("\n".join(lines), flush=True)
        (out / "summary.md").write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
