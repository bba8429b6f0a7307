"""Benchmark: batched torch descriptors vs looping OpenCV / mahotas / naive code.

For each descriptor, over all frames of a dataset (paper20 by default, ~8500
readings; ``--synthetic N`` for random blob frames instead):

* batched: ``get_descriptor(name)(frames, baselines)``, preprocessing included;
* loop: per image, numpy preprocessing (baseline, clip, scale, cv2.resize
  bicubic when the descriptor upsamples) + ``cv2.moments`` (raw),
  ``cv2.HuMoments`` (hu), ``mahotas.features.zernike_moments`` (zernike) or
  ``tactile_sift_reference`` (cv2 gradients + numpy histograms; tactile_sift).

Prints times and ratios, the agreement of both, and the codebook fit time.

OpenMP wait policy: on an oversubscribed machine (more runnable processes
than cores) the default *active* wait of the OpenMP runtime lets each idle
intra-op thread spin for a core after every parallel region, which made
2-thread runs several times slower than 1-thread runs here. The script
therefore sets ``OMP_WAIT_POLICY=PASSIVE`` before importing torch unless the
variable is already set or ``--omp-wait-policy default`` is given; the value
in effect and the load average are printed and written to the JSON.

    python experiments/bench_features.py [--dataset DIR] [--synthetic N] [--threads 2]
        [--omp-wait-policy passive|active|default] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import os
import time
import warnings

import numpy as np


def load_frames(args):
    if args.synthetic:
        rng = np.random.default_rng(0)
        yy, xx = np.mgrid[:14, :6].astype(np.float64)
        n = args.synthetic
        cy, cx = rng.uniform(2, 11, n), rng.uniform(1, 4, n)
        a, b, t = rng.uniform(0.6, 2.5, n), rng.uniform(0.6, 2.5, n), rng.uniform(0, np.pi, n)
        u = (xx - cx[:, None, None]) * np.cos(t)[:, None, None] + (yy - cy[:, None, None]) * np.sin(t)[:, None, None]
        v = -(xx - cx[:, None, None]) * np.sin(t)[:, None, None] + (yy - cy[:, None, None]) * np.cos(t)[:, None, None]
        f = rng.uniform(800, 3500, n)[:, None, None] * np.exp(
            -0.5 * ((u / a[:, None, None]) ** 2 + (v / b[:, None, None]) ** 2)
        )
        frames = (f + 12).astype(np.uint16)
        return frames, np.full_like(frames, 12), "synthetic blobs"
    if args.dataset:
        from iclap_torch.data import load_dataset

        ds = load_dataset(args.dataset)
        src = args.dataset
    else:
        from iclap_torch.sim import simulate_dataset

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            ds = simulate_dataset(objects="paper20", explorations=5, seed=0)
        src = "simulated paper20"
    frames = np.concatenate([e.frames for e in ds.explorations])
    base = np.concatenate([np.broadcast_to(e.baseline, e.frames.shape) for e in ds.explorations])
    return frames, base, src


def _pre(frame, base, up):
    import cv2

    img = np.clip(frame.astype(np.float32) - base.astype(np.float32), 0, None) / 4095.0
    if up != 1:
        r, c = img.shape
        img = np.clip(cv2.resize(img, (int(round(c * up)), int(round(r * up))), interpolation=cv2.INTER_CUBIC), 0, None)
    return img


def loop_descriptor(name, desc, frames, base):
    import cv2
    import mahotas

    from iclap_torch.features.sift import tactile_sift_reference

    out = []
    if name == "raw":
        for f, b in zip(frames, base):
            m = cv2.moments(_pre(f, b, desc.upsample_for(*f.shape[-2:])))
            out.append([m["m00"], m["m10"], m["m01"], m["m20"], m["m11"], m["m02"]])
    elif name == "hu":
        for f, b in zip(frames, base):
            out.append(cv2.HuMoments(cv2.moments(_pre(f, b, desc.upsample_for(*f.shape[-2:])))).ravel())
    elif name == "zernike":
        for f, b in zip(frames, base):
            img = _pre(f, b, desc.upsample_for(*f.shape[-2:]))
            m = cv2.moments(img)
            if m["m00"] <= 0:
                out.append(np.zeros(desc.dim))
                continue
            out.append(
                mahotas.features.zernike_moments(
                    img, desc.radius_for(*img.shape), desc.degree, cm=(m["m01"] / m["m00"], m["m10"] / m["m00"])
                )
            )
    elif name == "tactile_sift":
        for f, b in zip(frames, base):
            img = _pre(f, b, desc.upsample_for(*f.shape[-2:]))
            out.append(tactile_sift_reference(img, **desc.params(*img.shape)))
    return np.asarray(out, dtype=np.float64)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--dataset")
    p.add_argument("--synthetic", type=int, default=0, help="use N synthetic blob frames")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--repeats", type=int, default=5, help="batched timing: best of this many")
    p.add_argument("--k", type=int, default=50)
    p.add_argument(
        "--omp-wait-policy",
        default="passive",
        choices=("passive", "active", "default"),
        help="OMP_WAIT_POLICY set before importing torch, unless already set ('default': leave unset)",
    )
    p.add_argument("--json")
    a = p.parse_args(argv)
    from iclap_torch.runtime import configure_threads

    threads = configure_threads(a.threads, wait_policy=None if a.omp_wait_policy == "default" else a.omp_wait_policy)
    late = (
        threads["wait_policy"] is not None and not threads["wait_policy_in_effect"]
    )  # torch was imported earlier: the variable no longer takes effect
    import torch

    globals()["torch"] = torch
    import cv2

    cv2.setNumThreads(a.threads)
    from iclap_torch.codebook import Codebook
    from iclap_torch.features import get_descriptor

    frames, base, src = load_frames(a)
    policy = os.environ.get("OMP_WAIT_POLICY", "unset") + (" (torch imported earlier: not in effect)" if late else "")
    load0 = os.getloadavg()
    print(
        f"{len(frames)} frames ({src}), torch threads {torch.get_num_threads()}, OMP_WAIT_POLICY {policy}, "
        f"{os.cpu_count()} CPUs, load average {load0[0]:.2f}"
    )
    res = {
        "frames": int(len(frames)),
        "source": src,
        "threads": a.threads,
        "omp_wait_policy": policy,
        "cpus": os.cpu_count(),
        "loadavg_start": load0,
        "descriptors": {},
    }
    print(
        f"{'descriptor':>13} {'D':>3} {'batched s':>10} {'(median)':>9} {'loop s':>8} {'speed-up':>9}  loop reference"
    )
    for name in ("raw", "hu", "zernike", "tactile_sift"):
        desc = get_descriptor(name)
        desc(frames[:64], base[:64])  # warm-up
        times = []
        for _ in range(a.repeats):
            t = time.perf_counter()
            X = desc(frames, base)
            times.append(time.perf_counter() - t)
        tb = min(times)
        tb_med = float(np.median(times))
        t = time.perf_counter()
        L = loop_descriptor(name, desc, frames, base)
        tl = time.perf_counter() - t
        Xn = X.double().numpy()
        err = float(np.max(np.abs(Xn - L)) / max(np.max(np.abs(L)), 1e-300))
        ref = {
            "raw": "cv2.moments",
            "hu": "cv2.HuMoments",
            "zernike": "mahotas",
            "tactile_sift": "cv2 grad + numpy hist",
        }[name]
        print(
            f"{name:>13} {X.shape[1]:>3} {tb:>10.4f} {tb_med:>9.4f} {tl:>8.2f} {tl / tb:>8.1f}x  {ref} (max |diff| / max {err:.1e})",
            flush=True,
        )
        t = time.perf_counter()
        cb = Codebook(k=a.k, seed=0).fit(X)
        tf = time.perf_counter() - t
        t = time.perf_counter()
        cb.predict(X)
        tp = time.perf_counter() - t
        res["descriptors"][name] = {
            "dim": int(X.shape[1]),
            "batched_s": tb,
            "batched_median_s": tb_med,
            "loop_s": tl,
            "speedup": tl / tb,
            "max_rel_diff": err,
            "codebook_fit_s": tf,
            "codebook_predict_s": tp,
        }
    print(
        f"codebook (k={int(a.k)}, n_init=4, standardised) fit / predict s: "
        + ", ".join(
            f"{n} {r['codebook_fit_s']:.2f} / {r['codebook_predict_s']:.3f}" for n, r in res["descriptors"].items()
        )
    )
    res["loadavg_end"] = os.getloadavg()
    print(f"load average at the end {res['loadavg_end'][0]:.2f} (on {os.cpu_count()} CPUs)")
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(res, fh, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
