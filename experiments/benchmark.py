"""Benchmark of the batched registration engine (issue 7).

Workloads are fixed in code so every run measures the same thing:

* ``paper``: the paper protocol's registration load: 20,000 test sets
  (touches 1..20, 1000 each = 5 folds x 20 objects x 10 repeats) against
  M = 20 reference models of ~340 points, for ICP (3D, "se3") and iCLAP
  (4D, "se3" with the label column untouched).
* ``scale``: test sets of 20 touches against M = 20, 100, 300, 1000 models.
* ``live``: one call per touch (test sets of 1..20 readings, iCLAP) against the paper's 20 models, 1000
  (300 with ``--quick``) models of ~485 points and 20 models of 30,000 points, with the engine's target cache
  (``icp.PACKED_CACHE_SIZE``) off and on, results compared.
* ``threads``: the paper workloads with 1 thread and with every core (``os.cpu_count()``), side by side,
  results compared (the per-pair ratios above are at ``--threads``; the targets are read at 1 thread).
* ``points``: test sets of 20 touches against M = 20 models of P = 300 ..
  30,000 points (iCLAP 4D against the reference, ICP 3D also against Open3D),
  each also with the compiled kernel's k-d tree forced on and with the index
  off (``_fused_nn.INDEX_MIN_POINTS``), in the same run, results compared; the engine's default there is the
  threshold calibrated for this machine (``index_tuning``, printed first).

For each scaling series the exponent ``a`` of ``time per pair ~ size^a`` is
fitted by least squares on the log-log points (0: flat, 1: linear).

The clouds are synthetic, of the protocol's sizes (points on random
ellipsoid-like surfaces, mm; labels 1..50): the registration cost depends on
the sizes and on the iteration counts, not on where the points came from.

Baselines, timed in the same process: the per-pair reference
(``reference_icp``: numpy + cKDTree) and Open3D ``registration_icp``
(point-to-point, 3D only) when ``open3d`` is installed. Both run one pair at a
time on a random sample of pairs; their time is extrapolated to the full
workload (printed as such).

Usage::

    python experiments/benchmark.py [--quick] [--out results/benchmark.json] [--threads N]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import sys
import time

if __name__ == "__main__":  # before torch is imported: idle OpenMP threads must not spin on a shared machine
    from iclap_torch.runtime import configure_threads

    configure_threads()

import numpy as np  # noqa: E402
import torch  # noqa: E402

from iclap_torch.registration import _fused_nn, batched_icp, reference_icp  # noqa: E402
from iclap_torch.registration.index_tuning import calibration, index_min_points  # noqa: E402
from iclap_torch.registration.knn import nearest_indices, prepare_target  # noqa: E402
from iclap_torch.runtime import configure_threads  # noqa: E402

N_LABELS = 50
PAPER_MODELS = 20
PAPER_POINTS = 340
PAPER_TEST_SETS = 20_000
SCALE_MODELS = (20, 100, 300, 1000)
SCALE_TEST_SETS = 200
POINTS_PER_MODEL = (300, 1000, 3000, 10_000, 30_000)
POINTS_MODELS = 20
SAMPLE_PAIRS = 2000


# ----------------------------------------------------------------------------- synthetic workloads


def make_models(n_models: int, points: int, seed: int) -> list[np.ndarray]:
    """Reference clouds: (P_m, 4) points on random ellipsoid-like surfaces (mm) plus a label 1..50."""
    rng = np.random.default_rng(seed)
    models = []
    for _ in range(n_models):
        p = int(rng.integers(int(points * 0.85), int(points * 1.15) + 1))
        axes = rng.uniform(20.0, 80.0, size=3)
        d = rng.normal(size=(p, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        bump = 1.0 + 0.15 * np.sin(3 * d[:, :1] + rng.uniform(0, 6)) * np.cos(2 * d[:, 1:2])
        xyz = d * axes * bump
        labels = rng.integers(1, N_LABELS + 1, size=(p, 1)).astype(np.float64)
        models.append(np.concatenate([xyz, labels], 1))
    return models


def make_test_sets(models: list[np.ndarray], n_sets: int, touches, seed: int, return_models: bool = False):
    """Partial test clouds: T readings of one model with 2 mm noise, 70% correct labels; with ``return_models``
    also the (n_sets,) index of the model each set was drawn from."""
    rng = np.random.default_rng(seed)
    sets, drawn = [], []
    for i in range(n_sets):
        k = int(rng.integers(len(models)))
        model = models[k]
        t = int(touches[i % len(touches)])
        pick = rng.choice(model.shape[0], size=t, replace=False)
        x = model[pick].copy()
        x[:, :3] += rng.normal(scale=2.0, size=(t, 3))
        wrong = rng.random(t) > 0.7
        x[wrong, 3] = rng.integers(1, N_LABELS + 1, size=int(wrong.sum()))
        sets.append(x)
        drawn.append(k)
    return (sets, np.array(drawn)) if return_models else sets


def pad(clouds: list[np.ndarray], dim: int, dtype=torch.float32) -> tuple[torch.Tensor, torch.Tensor]:
    n = max(c.shape[0] for c in clouds)
    out = torch.zeros(len(clouds), n, dim, dtype=dtype)
    for i, c in enumerate(clouds):
        out[i, : c.shape[0]] = torch.from_numpy(c[:, :dim])
    return out, torch.tensor([c.shape[0] for c in clouds])


# ----------------------------------------------------------------------------- timing helpers


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _proc_status_mb(field: str) -> float | None:
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith(field + ":"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return None


def _reset_peak_rss() -> bool:
    """Reset the kernel's peak-RSS counter (VmHWM) of this process (Linux); False where unsupported."""
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
        return True
    except OSError:
        return False


def time_batched(sets, models, dim, transform, budget_mb):
    """Time one batched_icp call; also the peak RSS it adds above the padded inputs (MB, None if unknown)."""
    src, slen = pad(sets, dim)
    tgt, tlen = pad(models, dim)
    reset = _reset_peak_rss()
    before = _proc_status_mb("VmRSS")
    t0 = time.perf_counter()
    res = batched_icp(src, tgt, slen, tlen, transform=transform, memory_budget_mb=budget_mb)
    elapsed = time.perf_counter() - t0
    peak = _proc_status_mb("VmHWM")
    extra = peak - before if reset and peak is not None and before is not None else None
    return elapsed, res, extra


def time_reference(sets, models, dim, transform, pairs):
    t0 = time.perf_counter()
    out = [reference_icp(sets[b][:, :dim], models[m][:, :dim], transform=transform) for b, m in pairs]
    return time.perf_counter() - t0, out


def time_open3d(sets, models, pairs):
    """Open3D point-to-point ICP per pair (3D), stopping on the relative RMSE change."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    clouds = {}

    def pcd(x):
        c = o3d.geometry.PointCloud()
        c.points = o3d.utility.Vector3dVector(np.ascontiguousarray(x[:, :3]))
        return c

    targets = {m: pcd(models[m]) for m in {m for _, m in pairs}}
    sources = [pcd(sets[b]) for b, _ in pairs]
    crit = reg.ICPConvergenceCriteria(relative_fitness=1e-6, relative_rmse=1e-6, max_iteration=50)
    est = reg.TransformationEstimationPointToPoint(False)
    eye = np.eye(4)
    t0 = time.perf_counter()
    out = [reg.registration_icp(s, targets[m], 1e9, eye, est, crit) for s, (_, m) in zip(sources, pairs)]
    del clouds
    return time.perf_counter() - t0, out


def matmul_gflops(size: int = 2048, repeats: int = 5) -> float:
    a = torch.randn(size, size)
    b = torch.randn(size, size)
    torch.mm(a, b)
    t0 = time.perf_counter()
    for _ in range(repeats):
        torch.mm(a, b)
    return 2 * size**3 * repeats / (time.perf_counter() - t0) / 1e9


def nn_search_rate(rows: int, points: int, dim: int, budget_mb: float = 512.0, repeats: int = 3):
    """Distance evaluations / s and GFLOP/s (2 D + 1 flops per distance) of the chunked NN search."""
    q = torch.randn(rows, dim) * 50
    prep = prepare_target(torch.randn(points, dim) * 50)
    nearest_indices(q, prep, budget_mb)
    t0 = time.perf_counter()
    for _ in range(repeats):
        nearest_indices(q, prep, budget_mb)
    rate = rows * points * repeats / (time.perf_counter() - t0)
    return rate, rate * (2 * dim + 1) / 1e9


# ----------------------------------------------------------------------------- workloads


def time_with_index(sets, models, dim, transform, budget_mb, min_points):
    """time_batched with the compiled kernel's k-d tree on for targets of >= ``min_points`` points (None: off,
    every target brute-forced; 1: every target indexed)."""
    saved = _fused_nn.INDEX_MIN_POINTS
    _fused_nn.INDEX_MIN_POINTS = min_points
    try:
        return time_batched(sets, models, dim, transform, budget_mb)
    finally:
        _fused_nn.INDEX_MIN_POINTS = saved


def time_threads(sets, models, dim: int, threads: int, rounds: int = 3) -> dict:
    """The same ``batched_icp`` call with 1 thread and with ``threads`` (best of ``rounds``, alternating), the
    ratio and whether the results are identical (the compiled kernel splits the pairs over torch's threads)."""
    src, slen = pad(sets, dim)
    tgt, tlen = pad(models, dim)
    saved = torch.get_num_threads()
    times: dict[int, list[float]] = {1: [], threads: []}
    out = {}
    try:
        batched_icp(src, tgt, slen, tlen, transform="se3")  # warm-up: target cache, thread pool
        for _ in range(rounds):
            for n in (1, threads):
                torch.set_num_threads(n)
                t0 = time.perf_counter()
                out[n] = batched_icp(src, tgt, slen, tlen, transform="se3")
                times[n].append(time.perf_counter() - t0)
    finally:
        torch.set_num_threads(saved)
    identical = all(torch.equal(a, b) for a, b in zip(out[1], out[threads]) if isinstance(a, torch.Tensor))
    return {
        "dim": dim,
        "pairs": len(sets) * len(models),
        "threads": threads,
        "one_thread_s": min(times[1]),
        "threads_s": min(times[threads]),
        "speedup": min(times[1]) / min(times[threads]),
        "identical": identical,
    }


def time_live_calls(models, dim: int, touches=range(1, 21), seed: int = 7) -> dict:
    """A live exploration against ``models``: one ``batched_icp`` call per touch (test sets of 1..20 readings),
    with the engine's target cache off and on, in the same run; per-call ms and the results compared."""
    from iclap_torch.registration import icp as icp_mod

    tgt, tlen = pad(models, dim)
    sets = [pad(make_test_sets(models, 1, [m], seed=seed + m), dim) for m in touches]
    saved = icp_mod.PACKED_CACHE_SIZE
    on = saved if saved > 0 else 4  # the engine's setting, or 4 where it is off
    out = {}
    try:
        for size in (0, on):
            icp_mod.PACKED_CACHE_SIZE = size
            icp_mod._TARGETS.clear()
            batched_icp(sets[0][0], tgt, sets[0][1], tlen, transform="se3")  # warm-up (and the first, cold call)
            t0 = time.perf_counter()
            errs = [batched_icp(src, tgt, slen, tlen, transform="se3").error for src, slen in sets]
            out[size] = ((time.perf_counter() - t0) / len(sets), errs)
    finally:
        icp_mod.PACKED_CACHE_SIZE = saved
        icp_mod._TARGETS.clear()
    (t_off, e_off), (t_on, e_on) = out[0], out[on]
    return {
        "models": len(models),
        "model_points_mean": float(np.mean([m.shape[0] for m in models])),
        "ms_per_call_cache_off": t_off * 1e3,
        "ms_per_call_cache_on": t_on * 1e3,
        "speedup": t_off / t_on,
        "identical": all(torch.equal(a, b) for a, b in zip(e_off, e_on)),
    }


def _index_default(models) -> bool:
    lim = index_min_points(max(m.shape[0] for m in models))
    return lim is not None and min(m.shape[0] for m in models) >= lim


def run_workload(name, sets, models, dim, transform, rng, sample, budget_mb, use_open3d, compare_brute=False):
    n_pairs = len(sets) * len(models)
    t_batch, res, extra_mb = time_batched(sets, models, dim, transform, budget_mb)
    pairs = [(int(rng.integers(len(sets))), int(rng.integers(len(models)))) for _ in range(sample)]
    t_ref, ref = time_reference(sets, models, dim, transform, pairs)
    err_b = np.array([res.error[b, m].item() for b, m in pairs])
    err_r = np.array([r.error for r in ref])
    it_same = float(np.mean([res.iterations[b, m].item() == r.iterations for (b, m), r in zip(pairs, ref)]))
    rel = np.abs(err_b - err_r) / np.maximum(np.abs(err_r), 1e-12)
    row = {
        "workload": name,
        "pairs": n_pairs,
        "batched_s": t_batch,
        "batched_us_per_pair": t_batch / n_pairs * 1e6,
        "batched_peak_mb_above_inputs": extra_mb,
        "reference_s_extrapolated": t_ref / sample * n_pairs,
        "reference_sampled_pairs": sample,
        "speedup_vs_reference": t_ref / sample * n_pairs / t_batch,
        "mean_iterations": float(res.iterations.float().mean()),
        "sample_same_iterations": it_same,
        "sample_error_within_1e-5": float(np.mean(rel <= 1e-5)),
        "model_points_mean": float(np.mean([m.shape[0] for m in models])),
        "models": len(models),
        "sample_error_within_1e-3": float(np.mean(rel <= 1e-3)),
    }
    if use_open3d and dim == 3:
        t_o3d, o3d_out = time_open3d(sets, models, pairs)
        err_o = np.array([r.inlier_rmse**2 for r in o3d_out])
        row["open3d_s_extrapolated"] = t_o3d / sample * n_pairs
        row["speedup_vs_open3d"] = t_o3d / sample * n_pairs / t_batch
        row["open3d_error_within_1e-3"] = float(np.mean(np.abs(err_o - err_r) <= 1e-3 * np.maximum(err_r, 1e-12)))
    if compare_brute:
        # the engine's default (the tree from INDEX_MIN_POINTS points) against both fixed choices, same call
        t_brute, res_brute, _ = time_with_index(sets, models, dim, transform, budget_mb, None)
        t_index, res_index, _ = time_with_index(sets, models, dim, transform, budget_mb, 1)
        row["brute_force_s"] = t_brute
        row["index_s"] = t_index
        row["index_speedup_vs_brute_force"] = t_brute / t_index
        row["default_uses_index"] = bool(_index_default(models))
        row["index_identical_to_brute_force"] = bool(
            all(
                torch.equal(getattr(res_brute, f), getattr(other, f))
                for other in (res, res_index)
                for f in ("error", "rotation", "translation", "iterations")
            )
        )
    row["peak_rss_mb"] = peak_rss_mb()
    return row


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--quick", action="store_true", help="1/10 of the test sets, M up to 300, 1/4 of the points-series test sets"
    )
    parser.add_argument("--out", default="results/benchmark.json", help="JSON output file (directories created)")
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: leave the default)")
    parser.add_argument("--budget-mb", type=float, default=512.0, help="memory_budget_mb for batched_icp")
    parser.add_argument("--no-open3d", action="store_true")
    parser.add_argument("--points-only", action="store_true", help="only the points-per-model series")
    parser.add_argument("--sample", type=int, default=0, help="baseline pairs sampled per workload (0: defaults)")
    parser.add_argument(
        "--no-index", action="store_true", help="do not time the k-d tree index against the brute force"
    )
    args = parser.parse_args(argv)
    if args.threads:
        configure_threads(args.threads)
    # build (or load) the compiled kernel before anything is timed: a first use compiles it (seconds)
    index_cal = None
    if not _fused_nn.available():
        print(f"compiled kernel unavailable ({_fused_nn.unavailable_reason()}): timing the torch engine")
    else:  # the k-d tree threshold of this machine, measured (once per machine) before anything is timed
        index_cal = calibration()
        print(
            f"index: {index_cal.summary()} ({'measured now' if index_cal.source == 'measured' else index_cal.source})"
        )
    try:
        import open3d  # noqa: F401

        use_open3d = not args.no_open3d
    except ImportError:
        use_open3d = False
    rng = np.random.default_rng(0)
    scale = 10 if args.quick else 1
    rows = []
    models = make_models(PAPER_MODELS, PAPER_POINTS, seed=1)
    touches = np.repeat(np.arange(1, 21), 1)
    sets = make_test_sets(models, PAPER_TEST_SETS // scale, touches, seed=2)
    for name, dim in () if args.points_only else (("paper ICP (3D se3)", 3), ("paper iCLAP (4D se3)", 4)):
        rows.append(
            run_workload(
                name,
                sets,
                models,
                dim,
                "se3",
                rng,
                SAMPLE_PAIRS // (2 if args.quick else 1),
                args.budget_mb,
                use_open3d,
            )
        )
        print(json.dumps(rows[-1]), flush=True)
    cores = os.cpu_count() or 1
    threads = [] if args.points_only or cores < 2 else [time_threads(sets, models, d, cores) for d in (3, 4)]
    for r in threads:
        print(json.dumps({"threads": r}), flush=True)
    big = make_models(max(SCALE_MODELS), PAPER_POINTS, seed=3)
    for m in () if args.points_only else SCALE_MODELS:
        if args.quick and m > 300:
            continue
        sub = big[:m]
        sets20 = make_test_sets(sub, SCALE_TEST_SETS // (4 if args.quick else 1), [20], seed=4)
        rows.append(
            run_workload(f"scale iCLAP M={m}", sets20, sub, 4, "se3", rng, SAMPLE_PAIRS // 3, args.budget_mb, False)
        )
        print(json.dumps(rows[-1]), flush=True)
    for p_model in POINTS_PER_MODEL:
        sub = make_models(POINTS_MODELS, p_model, seed=5)
        sample = args.sample or SAMPLE_PAIRS // 3
        sets20 = make_test_sets(sub, SCALE_TEST_SETS // (4 if args.quick else 1), [20], seed=6)
        for name, dim in ((f"points ICP P={p_model}", 3), (f"points iCLAP P={p_model}", 4)):
            rows.append(
                run_workload(
                    name,
                    sets20,
                    sub,
                    dim,
                    "se3",
                    rng,
                    sample,
                    args.budget_mb,
                    use_open3d,
                    compare_brute=not args.no_index,
                )
            )
            print(json.dumps(rows[-1]), flush=True)
    live = [
        time_live_calls(make_models(m, p, seed=1), 4)
        for m, p in ((PAPER_MODELS, PAPER_POINTS), (1000 if not args.quick else 300, 485), (20, 30000))
    ]
    for r in live:
        print(json.dumps({"live": r}), flush=True)
    gflops = matmul_gflops()
    nn = {}
    for dim in (3, 4):
        rate, gf = nn_search_rate(200_000, 340, dim, args.budget_mb)
        nn[dim] = {"distances_per_s": rate, "gflops": gf, "fraction_of_matmul": gf / gflops}
    summary = {
        "machine": {
            "python": sys.version.split()[0],
            "torch": torch.__version__,
            "threads": torch.get_num_threads(),
            "platform": platform.platform(),
        },
        "matmul_gflops_2048": gflops,
        "nn_search": nn,
        "index_calibration": None if index_cal is None else index_cal._asdict(),
        "workloads": rows,
        "live": live,
        "threads_scaling": threads,
        "exponents": scaling_exponents(rows),
        "peak_rss_mb": peak_rss_mb(),
        "memory_budget_mb": args.budget_mb,
        "load_average": [round(x, 2) for x in os.getloadavg()] if hasattr(os, "getloadavg") else None,
        "note": "reference and Open3D timed on a random sample of pairs, one at a time, and extrapolated",
    }
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out, "w") as fh:
        json.dump(summary, fh, indent=2)
    print_table(summary)
    return 0


def _fit_exponent(sizes, times) -> float | None:
    """Least-squares slope of log(time) against log(size); None with fewer than two sizes."""
    if len(sizes) < 2:
        return None
    return float(np.polyfit(np.log(sizes), np.log(times), 1)[0])


def scaling_exponents(rows) -> dict:
    """Exponent a of (time per pair) ~ size^a for each scaling series, for the batched engine and the baselines."""
    out = {}
    series = {
        "iCLAP vs models M": ([r for r in rows if r["workload"].startswith("scale iCLAP")], "models"),
        "iCLAP vs points per model P": (
            [r for r in rows if r["workload"].startswith("points iCLAP")],
            "model_points_mean",
        ),
        "ICP vs points per model P": ([r for r in rows if r["workload"].startswith("points ICP")], "model_points_mean"),
    }
    for name, (sel, key) in series.items():
        sizes = [r[key] for r in sel]
        entry = {
            "sizes": sizes,
            "batched": _fit_exponent(sizes, [r["batched_s"] / r["pairs"] for r in sel]),
            "reference": _fit_exponent(sizes, [r["reference_s_extrapolated"] / r["pairs"] for r in sel]),
            # the batched time per pair = time per alignment step x steps: both parts of the exponent
            "batched_per_step": _fit_exponent(
                sizes, [r["batched_s"] / r["pairs"] / max(r["mean_iterations"], 1e-12) for r in sel]
            ),
            "iterations": _fit_exponent(sizes, [max(r["mean_iterations"], 1e-12) for r in sel]),
        }
        if sel and all("open3d_s_extrapolated" in r for r in sel):
            entry["open3d"] = _fit_exponent(sizes, [r["open3d_s_extrapolated"] / r["pairs"] for r in sel])
        out[name] = entry
    return out


def print_table(summary) -> None:
    print()
    print(
        f"float32 matmul 2048^3: {summary['matmul_gflops_2048']:.1f} GFLOP/s, threads={summary['machine']['threads']}"
    )
    for dim, v in summary["nn_search"].items():
        print(
            f"NN search D={dim} (200k x 340): {v['distances_per_s'] / 1e9:.2f} G dist/s, {v['gflops']:.1f} GFLOP/s "
            f"= {100 * v['fraction_of_matmul']:.0f}% of matmul"
        )
    head = f"{'workload':24s} {'pairs':>8s} {'batched s':>10s} {'ref s*':>10s} {'x ref':>7s} {'o3d s*':>9s} {'x o3d':>7s} {'iters':>6s} {'same it':>7s} {'err 1e-5':>8s} {'us/pair':>7s} {'+MB':>5s} {'RSS MB':>7s}"
    print(head)
    for r in summary["workloads"]:
        o3d_s = f"{r['open3d_s_extrapolated']:9.1f}" if "open3d_s_extrapolated" in r else f"{'-':>9s}"
        o3d_x = f"{r['speedup_vs_open3d']:7.1f}" if "speedup_vs_open3d" in r else f"{'-':>7s}"
        extra = "-" if r["batched_peak_mb_above_inputs"] is None else f"{r['batched_peak_mb_above_inputs']:.0f}"
        print(
            f"{r['workload']:24s} {r['pairs']:8d} {r['batched_s']:10.2f} {r['reference_s_extrapolated']:10.1f} "
            f"{r['speedup_vs_reference']:7.1f} {o3d_s} {o3d_x} {r['mean_iterations']:6.1f} "
            f"{r['sample_same_iterations']:7.2f} {r['sample_error_within_1e-5']:8.4f} {r['batched_us_per_pair']:7.1f} "
            f"{extra:>5s} {r['peak_rss_mb']:7.0f}"
        )
    for r in summary["workloads"]:
        if "index_s" in r:
            print(
                f"{r['workload']:24s} k-d tree {r['index_s']:.2f} s vs brute force {r['brute_force_s']:.2f} s: "
                f"x{r['index_speedup_vs_brute_force']:.2f} (default: {'tree' if r['default_uses_index'] else 'brute'}),"
                f" identical results: {r['index_identical_to_brute_force']}"
            )
    for r in summary.get("threads_scaling", []):
        print(
            f"paper {'ICP' if r['dim'] == 3 else 'iCLAP'} ({r['dim']}D), {r['pairs']} pairs: 1 thread "
            f"{r['one_thread_s']:.2f} s, {r['threads']} threads {r['threads_s']:.2f} s: x{r['speedup']:.2f}, "
            f"identical results: {r['identical']}"
        )
    for r in summary.get("live", []):
        print(
            f"live, one call per touch (1..20), iCLAP, M={r['models']} P~{r['model_points_mean']:.0f}: "
            f"{r['ms_per_call_cache_off']:.1f} ms per call without the target cache, {r['ms_per_call_cache_on']:.1f} "
            f"ms with it: x{r['speedup']:.1f}, identical results: {r['identical']}"
        )
    for name, e in summary.get("exponents", {}).items():
        if e["batched"] is None:
            continue
        parts = [
            f"batched {e['batched']:.2f} (per alignment step {e['batched_per_step']:.2f}, steps {e['iterations']:.2f})",
            f"reference {e['reference']:.2f}",
        ]
        if e.get("open3d") is not None:
            parts.append(f"Open3D {e['open3d']:.2f}")
        print(f"exponent of time per pair, {name} ({min(e['sizes']):.0f}..{max(e['sizes']):.0f}): " + ", ".join(parts))
    print(
        "* extrapolated from a random sample of pairs run one at a time; +MB: peak RSS added by batched_icp "
        f"above its padded inputs (budget {summary['memory_budget_mb']:.0f} MB); load average {summary['load_average']}"
    )


if __name__ == "__main__":
    sys.exit(main())
