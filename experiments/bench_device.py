"""The torch engine on a device against the compiled CPU engine, side by side (issue 18, item 6).

``batched_icp`` runs the compiled C kernel for CPU tensors and its torch engine for anything else (a CUDA
tensor, a dtype or dimension the kernel lacks). This script is the prepared check for a machine with an
accelerator: on the same synthetic workloads as ``experiments/benchmark.py`` (the paper's 20 models of ~340
points with test sets of 1..20 touches; 20..1000 models; 300..30,000 points per model) it times

* ``compiled``: the compiled kernel on the CPU, all of this machine's cores (``--threads``), and
* ``device``: the torch engine on ``--device`` (``cuda`` where PyTorch sees one, else ``cpu``),

in one process, prints the ratio of the two (time per pair and ``compiled / device``; above 1: the device is
faster) and how far the results agree: the share of pairs with the same iteration count, the share of test sets
with the same best model (the recognizer's answer), the largest relative difference of the errors, and the share
of pairs with the same final correspondences (``--correspondences``). On the CPU the two engines give the same
results (tested); on a GPU the distances are summed in another order, so a near tie can fall the other way.

Usage (from an install, or from a checkout with ``PYTHONPATH=.`` as ``experiments/device_check.sh`` runs it)::

    python experiments/bench_device.py [--device cuda] [--quick] [--dtype float64] [--out results/bench_device.json]

``--quick`` runs one test set in ten (and M up to 300, P up to 10,000). The device's peak memory is
``torch.cuda.max_memory_allocated`` on CUDA, the process's added peak RSS on the CPU. Timings: best of
``--repeats`` calls after one warm-up call (CUDA: synchronised before and after). Nothing here is a test of speed:
the script prints what it measured; its functions are exercised on small sizes by ``tests/test_devices.py``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

from iclap_torch.registration import _fused_nn
from iclap_torch.registration.icp import ICPResult, batched_icp
from iclap_torch.runtime import load_script

_bench = load_script(Path(__file__).resolve().with_name("benchmark.py"), "benchmark")
make_models, make_test_sets, pad = _bench.make_models, _bench.make_test_sets, _bench.pad

#: (name, dimension, models, points per model, test sets, touches per test set) of the default run
WORKLOADS = (
    ("paper ICP (3D se3)", 3, 20, 340, 20_000, tuple(range(1, 21))),
    ("paper iCLAP (4D se3)", 4, 20, 340, 20_000, tuple(range(1, 21))),
    ("scale iCLAP M=100", 4, 100, 340, 200, (20,)),
    ("scale iCLAP M=300", 4, 300, 340, 200, (20,)),
    ("scale iCLAP M=1000", 4, 1000, 340, 200, (20,)),
    ("points ICP P=3000", 3, 20, 3000, 200, (20,)),
    ("points ICP P=10000", 3, 20, 10_000, 200, (20,)),
    ("points ICP P=30000", 3, 20, 30_000, 200, (20,)),
)


def default_device() -> str:
    """``"cuda"`` where PyTorch sees a CUDA device, else ``"cpu"``."""
    return "cuda" if torch.cuda.is_available() else "cpu"


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def time_engine(
    src: torch.Tensor,
    tgt: torch.Tensor,
    slen: torch.Tensor,
    tlen: torch.Tensor,
    *,
    engine: str,
    device: str | torch.device,
    budget_mb: float,
    repeats: int = 3,
    correspondences: bool = False,
) -> tuple[float, ICPResult, float | None]:
    """Best of ``repeats`` timed ``batched_icp`` calls (s) on ``device`` after one warm-up call.

    Args:
        src, tgt: (B, N, D) / (M, P, D) padded clouds (mm; CPU tensors, moved to ``device`` before timing).
        slen, tlen: (B,) / (M,) valid points per cloud (counts).
        engine: ``batched_icp``'s ``engine`` ("compiled", "torch" or "auto").
        budget_mb: ``memory_budget_mb`` of the calls (MB).

    Returns:
        (seconds, the last call's result moved to the CPU, peak memory in MB: the device's allocations on CUDA,
        the added peak RSS on the CPU, None where unknown).
    """
    if repeats < 1:
        raise ValueError(f"repeats: expected an integer >= 1, got {repeats!r}")
    dev = torch.device(device)
    s, t, sl, tl = (x.to(dev) for x in (src, tgt, slen, tlen))

    def call() -> ICPResult:
        return batched_icp(
            s, t, sl, tl, engine=engine, memory_budget_mb=budget_mb, return_correspondences=correspondences
        )

    call()  # warm-up: kernel build / CUDA context, caches
    _sync(dev)
    if dev.type == "cuda":
        torch.cuda.reset_peak_memory_stats(dev)
        base = torch.cuda.memory_allocated(dev)
    else:
        reset = _bench._reset_peak_rss()
        base = _bench._proc_status_mb("VmRSS") if reset else None
    best, res = float("inf"), None
    for _ in range(repeats):
        _sync(dev)
        t0 = time.perf_counter()
        res = call()
        _sync(dev)
        best = min(best, time.perf_counter() - t0)
    if dev.type == "cuda":
        peak: float | None = (torch.cuda.max_memory_allocated(dev) - base) / 2**20
    else:
        hwm = _bench._proc_status_mb("VmHWM")
        peak = hwm - base if base is not None and hwm is not None else None
    assert res is not None
    out = ICPResult(*(None if f is None else f.cpu() for f in res))
    return best, out, peak


def agreement(a: ICPResult, b: ICPResult) -> dict:
    """How far two results of the same (B, M) pairs agree.

    Returns a dict: ``same_iterations`` (share of pairs), ``same_winner`` (share of the B test sets whose
    smallest-error model is the same), ``max_rel_error_diff`` (largest |e_a - e_b| / max(|e_b|, 1e-12)),
    ``same_correspondences`` (share of pairs with identical final correspondences; None unless both have them).
    """
    if a.error.shape != b.error.shape:
        raise ValueError(f"a, b: results of different shapes {tuple(a.error.shape)} and {tuple(b.error.shape)}")
    ea, eb = a.error.double(), b.error.double()
    rel = (ea - eb).abs() / eb.abs().clamp_min(1e-12)
    same_corr = None
    if a.correspondences is not None and b.correspondences is not None:
        same_corr = float((a.correspondences == b.correspondences).all(-1).double().mean())
    return {
        "same_iterations": float((a.iterations == b.iterations).double().mean()),
        "same_winner": float((ea.argmin(1) == eb.argmin(1)).double().mean()),
        "max_rel_error_diff": float(rel.max()) if rel.numel() else 0.0,
        "same_correspondences": same_corr,
    }


def run_workload(
    name: str,
    dim: int,
    n_models: int,
    points: int,
    n_sets: int,
    touches,
    *,
    device: str,
    budget_mb: float,
    device_budget_mb: float,
    repeats: int = 3,
    correspondences: bool = False,
    dtype: torch.dtype = torch.float32,
    seed: int = 0,
) -> dict:
    """One workload, compiled CPU engine and torch engine on ``device``: a row of times, ratio and agreement.

    ``n_sets`` test sets of ``touches`` (cycled) readings from ``n_models`` synthetic models of ~``points``
    points (mm, labels 1..50 in the 4th column; ``dim`` 3: ICP, 4: iCLAP), in ``dtype``.
    """
    models = make_models(n_models, points, seed=seed + 1)
    sets = make_test_sets(models, n_sets, list(touches), seed=seed + 2)
    src, slen = pad(sets, dim, dtype)
    tgt, tlen = pad(models, dim, dtype)
    n_pairs = n_sets * n_models
    row: dict = {"workload": name, "pairs": n_pairs, "device": str(device), "dtype": str(dtype).replace("torch.", "")}
    ref = None
    if _fused_nn.available():
        t_c, ref, mem_c = time_engine(
            src, tgt, slen, tlen, engine="compiled", device="cpu", budget_mb=budget_mb, repeats=repeats,
            correspondences=correspondences,
        )  # fmt: skip
        row.update(compiled_s=t_c, compiled_us_per_pair=t_c / n_pairs * 1e6, compiled_peak_mb=mem_c)
    t_d, res, mem_d = time_engine(
        src, tgt, slen, tlen, engine="torch", device=device, budget_mb=device_budget_mb, repeats=repeats,
        correspondences=correspondences,
    )  # fmt: skip
    row.update(device_s=t_d, device_us_per_pair=t_d / n_pairs * 1e6, device_peak_mb=mem_d)
    row["mean_iterations"] = float(res.iterations.double().mean())
    if ref is not None:
        row["compiled_over_device"] = row["compiled_s"] / t_d
        row.update(agreement(res, ref))
    return row


def _fmt(v, spec: str) -> str:
    return "-" if v is None else format(v, spec)


def format_row(r: dict) -> str:
    return (
        f"{r['workload']:<22} {r['pairs']:>8} {_fmt(r.get('compiled_s'), '10.3f')} {r['device_s']:>10.3f} "
        f"{_fmt(r.get('compiled_over_device'), '8.2f')} {_fmt(r.get('compiled_us_per_pair'), '9.2f')} "
        f"{r['device_us_per_pair']:>9.2f} {_fmt(r.get('same_iterations'), '7.4f')} "
        f"{_fmt(r.get('same_winner'), '7.4f')} "
        f"{_fmt(r.get('max_rel_error_diff'), '9.1e')} {_fmt(r.get('same_correspondences'), '7.4f')} "
        f"{_fmt(r.get('device_peak_mb'), '8.0f')}"
    )


HEADER = (
    f"{'workload':<22} {'pairs':>8} {'cpu C s':>10} {'device s':>10} {'C/dev':>8} {'C us/pr':>9} {'dev us/pr':>9} "
    f"{'same it':>7} {'same w':>7} {'rel err':>9} {'same j':>7} {'dev MB':>8}"
)


def describe_device(device: str) -> str:
    dev = torch.device(device)
    if dev.type == "cuda":
        p = torch.cuda.get_device_properties(dev)
        return f"{p.name} ({p.total_memory / 2**30:.0f} GiB, {p.multi_processor_count} SMs), torch {torch.__version__}"
    return f"CPU ({torch.get_num_threads()} torch threads), torch {torch.__version__}"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--device", default=None, help="torch device of the torch engine (default: cuda if seen)")
    parser.add_argument("--quick", action="store_true", help="1/10 of the test sets, M <= 300, P <= 10,000")
    parser.add_argument("--out", default="results/bench_device.json", help="JSON output file (directories created)")
    parser.add_argument("--threads", type=int, default=0, help="torch threads of the CPU engines (0: the default)")
    parser.add_argument("--repeats", type=int, default=3, help="timed calls per engine and workload (best taken)")
    parser.add_argument("--budget-mb", type=float, default=512.0, help="memory_budget_mb of the compiled engine")
    parser.add_argument(
        "--device-budget-mb", type=float, default=None, help="memory_budget_mb of the torch engine (CUDA: 8192)"
    )
    parser.add_argument("--correspondences", action="store_true", help="also compare the final correspondences")
    parser.add_argument("--dtype", choices=("float32", "float64"), default="float32", help="dtype of the clouds")
    parser.add_argument("--only", default=None, help="run only the workloads whose name contains this text")
    args = parser.parse_args(argv)
    device = args.device or default_device()
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError) as exc:
        parser.error(f"--device: not a torch device ({device!r}): {exc}")
    if dev.type == "cuda" and not torch.cuda.is_available():
        parser.error(f"--device: {device!r} requested but PyTorch sees no CUDA device")
    if args.repeats < 1:
        parser.error(f"--repeats: expected an integer >= 1, got {args.repeats}")
    if args.threads:
        torch.set_num_threads(args.threads)
    device_budget = args.device_budget_mb or (8192.0 if dev.type == "cuda" else args.budget_mb)
    print(f"device: {describe_device(device)}; {args.dtype}; compiled CPU engine: {_fused_nn.available()}", flush=True)
    if not _fused_nn.available():
        print(f"  (compiled kernel unavailable: {_fused_nn.unavailable_reason()}; device times only)")
    rows = []
    print(HEADER, flush=True)
    for name, dim, m, p, n_sets, touches in WORKLOADS:
        if args.only and args.only not in name:
            continue
        if args.quick and (m > 300 or p > 10_000):
            continue
        n = max(1, n_sets // (10 if args.quick else 1))
        row = run_workload(
            name, dim, m, p, n, touches, device=device, budget_mb=args.budget_mb, device_budget_mb=device_budget,
            repeats=args.repeats, correspondences=args.correspondences, dtype=getattr(torch, args.dtype),
        )  # fmt: skip
        rows.append(row)
        print(format_row(row), flush=True)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"device": describe_device(device), "rows": rows}, indent=2))
    print(f"written: {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
