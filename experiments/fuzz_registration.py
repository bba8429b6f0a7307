"""Fuzz the registration engines against each other and against the one-pair reference.

    python experiments/fuzz_registration.py [--seconds 120 | --cases N] [--seed 0] [--out fuzz.json]

Draws random float64 ICP problems (D = 3, 4, 5; ``se3``, ``translation``, ``paper``; 1-4 sources of 1-24
points x 1-3 targets of 1-400 points with NaN padding; coordinates at scales 1e-2..1e4 mm; ``max_iterations``
0, 1, 3, 50; the k-d tree forced on every target or not, at leaf sizes 1, 7, 128, 256) of three kinds:

* ``continuous``: normal clouds (label columns, for D > 3, integer multiples of 0.1, 1 or 10);
* ``lattice``: the same rounded to integers (exact distance ties);
* ``offset``: continuous sources moved off their target by a random offset (far queries).

and checks, per problem, that

1. ``batched_icp`` runs with the compiled kernel and the torch engine, in float64 and float32, without
   error and with finite errors;
2. the two engines agree in float64: the same iterations and final correspondences (errors to 1e-7
   relative). This is counted, not required: exact ties survive into float64 (the engines sum a distance
   in another order), and where all of a source's matches fall on one or two target points the step's
   cross-covariance is zero or of rank 1 up to rounding, every rotation about them is optimal and each
   engine's solver takes its own;
3. on continuous problems the compiled kernel agrees with :func:`reference_icp` (float64, cKDTree) in
   iterations and errors (1e-6 relative) on every pair (counted apart as ``reference-degenerate`` where a
   source or target has fewer than 3 points: the optimal rotation of a rank-1 cross-covariance is not
   unique, and numpy's SVD may take another than the kernel).

Prints the counts per kind and writes them (with the first disagreements) to ``--out``; exits with 1 when a
check other than the engines' agreement failed. The CI runs a few
dozen problems (tests/test_fuzz_registration.py); the numbers in docs/registration.md come from a long run.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import Counter
from pathlib import Path

if __name__ == "__main__":  # before torch is imported: idle OpenMP threads must not spin on a shared machine
    from iclap_torch.runtime import configure_threads

    configure_threads()

import numpy as np  # noqa: E402
import torch  # noqa: E402

from iclap_torch.registration import batched_icp  # noqa: E402
from iclap_torch.registration.index_tuning import forced_index_min_points, forced_tree_leaf  # noqa: E402
from iclap_torch.registration.reference import reference_icp  # noqa: E402

KINDS = ("continuous", "lattice", "offset")


def draw_problem(rng: np.random.Generator) -> dict:
    """One random problem: (B, N, D) sources and (M, P, D) targets in mm (float64, NaN padding) and options."""
    D = int(rng.choice([3, 4, 5]))
    kind = KINDS[int(rng.integers(0, 3))]
    B, M = int(rng.integers(1, 5)), int(rng.integers(1, 4))
    N, P = int(rng.integers(1, 25)), int(rng.integers(1, 401))
    scale = float(10 ** rng.uniform(-2, 4))
    tgt = rng.normal(size=(M, P, D)) * scale
    if kind == "lattice":
        tgt = np.round(tgt / scale * 3)
    if D > 3:
        tgt[..., 3:] = rng.integers(0, 5, size=tgt[..., 3:].shape) * float(rng.choice([0.1, 1.0, 10.0]))
    src = tgt[rng.integers(0, M, size=B)][:, rng.integers(0, P, size=N)] + rng.normal(size=(B, N, D)) * scale * 0.05
    if kind == "lattice":
        src = np.round(src)
    if kind == "offset":
        src[..., :3] += rng.normal(size=3) * scale * 0.3
    slen, tlen = rng.integers(1, N + 1, size=B), rng.integers(1, P + 1, size=M)
    for b in range(B):
        src[b, slen[b] :] = np.nan
    for m in range(M):
        tgt[m, tlen[m] :] = np.nan
    return {
        "kind": kind,
        "dim": D,
        "transform": str(rng.choice(["se3", "translation", "paper"])),
        "source": src,
        "target": tgt,
        "source_lengths": slen,
        "target_lengths": tlen,
        "max_iterations": int(rng.choice([0, 1, 3, 50])),
        "tree": bool(rng.random() < 0.3),
        "leaf": int(rng.choice([1, 7, 128, 256])),
        "scale": scale,
    }


def check_problem(p: dict) -> list[str]:
    """The failed checks of one problem (names: 'error', 'nonfinite', 'engines', 'reference',
    'reference-degenerate')."""
    s64, t64 = torch.tensor(p["source"]), torch.tensor(p["target"])
    sl, tl = torch.tensor(p["source_lengths"]), torch.tensor(p["target_lengths"])
    kw = dict(transform=p["transform"], max_iterations=p["max_iterations"], return_correspondences=True)
    try:
        with forced_index_min_points(1 if p["tree"] else None), forced_tree_leaf(p["leaf"]):
            rc = batched_icp(s64, t64, sl, tl, engine="compiled", **kw)
            rc32 = batched_icp(s64.float(), t64.float(), sl, tl, engine="compiled", **kw)
        rt = batched_icp(s64, t64, sl, tl, engine="torch", **kw)
        rt32 = batched_icp(s64.float(), t64.float(), sl, tl, engine="torch", **kw)
    except Exception as exc:  # noqa: BLE001 - any exception is a finding
        return [f"error: {type(exc).__name__}: {exc}"[:300]]
    failed = []
    if not all(bool(torch.isfinite(r.error).all()) for r in (rc, rc32, rt, rt32)):
        failed.append("nonfinite")
    B, M = rc.error.shape
    same_matches = all(
        torch.equal(rc.correspondences[b, m, : sl[b]], rt.correspondences[b, m, : sl[b]])
        for b in range(B)
        for m in range(M)
    )
    diff = (rc.error - rt.error).abs()
    close = bool((diff <= 1e-7 * rt.error.abs() + 1e-12 * p["scale"] ** 2).all())
    if not (torch.equal(rc.iterations, rt.iterations) and same_matches and close):
        failed.append("engines")
    if p["kind"] == "continuous":
        for b in range(B):
            for m in range(M):
                ref = reference_icp(
                    p["source"][b, : sl[b]],
                    p["target"][m, : tl[m]],
                    transform=p["transform"],
                    max_iterations=p["max_iterations"],
                )
                e = float(rc.error[b, m])
                if ref.iterations != int(rc.iterations[b, m]) or abs(ref.error - e) > 1e-6 * max(
                    ref.error, 1e-12 * p["scale"] ** 2
                ):
                    # fewer than 3 points on a side: the cross-covariance has rank <= 1, the optimal rotation is
                    # not unique and numpy's SVD and the kernel's solver may take different ones
                    failed.append("reference" if min(int(sl[b]), int(tl[m])) >= 3 else "reference-degenerate")
                    return failed
    return failed


def run(seed: int, seconds: float | None = None, cases: int | None = None, log=None) -> dict:
    """Fuzz for ``seconds`` s or ``cases`` problems; counts per kind and dimension, and the first failures."""
    if (seconds is None) == (cases is None):
        raise ValueError("seconds / cases: give exactly one")
    if seconds is not None and not seconds > 0:
        raise ValueError(f"seconds: must be > 0, got {seconds!r}")
    if cases is not None and not (isinstance(cases, int) and cases >= 1):
        raise ValueError(f"cases: must be an integer >= 1, got {cases!r}")
    rng = np.random.default_rng(seed)
    problems: Counter = Counter()
    failures: Counter = Counter()
    first: list[dict] = []
    start = time.monotonic()
    n = 0
    while (cases is not None and n < cases) or (seconds is not None and time.monotonic() - start < seconds):
        p = draw_problem(rng)
        key = f"{p['kind']} D={p['dim']}"
        problems[key] += 1
        for f in check_problem(p):
            name = f.split(":")[0]
            failures[f"{key}: {name}"] += 1
            if len(first) < 20:
                first.append(
                    {"problem": n, "kind": p["kind"], "dim": p["dim"], "transform": p["transform"], "check": f}
                )
        n += 1
        if log is not None and n % 500 == 0:
            print(f"{n} problems, {sum(failures.values())} failed checks, {time.monotonic() - start:.0f} s", file=log)
    return {
        "seed": seed,
        "problems": n,
        "seconds": time.monotonic() - start,
        "by_kind": dict(sorted(problems.items())),
        "failures": dict(sorted(failures.items())),
        "first_failures": first,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--seconds", type=float, default=None, help="run this long (default 120 s)")
    g.add_argument("--cases", type=int, default=None, help="run this many problems")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=None, help="write the counts as JSON here")
    args = ap.parse_args(argv)
    if args.cases is None and args.seconds is None:
        args.seconds = 120.0
    try:
        res = run(args.seed, args.seconds, args.cases, log=sys.stderr)
    except ValueError as exc:
        ap.error(str(exc))
    print(f"{res['problems']} problems in {res['seconds']:.0f} s (seed {res['seed']})")
    print(f"{'kind':18s} {'problems':>9s}  failed checks")
    for key, count in res["by_kind"].items():
        fails = {k.split(": ")[1]: v for k, v in res["failures"].items() if k.startswith(key + ":")}
        print(f"{key:18s} {count:9d}  {fails or '-'}")
    for f in res["first_failures"][:5]:
        print(f"  e.g. problem {f['problem']} ({f['kind']}, D={f['dim']}, {f['transform']}): {f['check']}")
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(res, indent=1))
    return 1 if hard_failures(res) else 0


def hard_failures(res: dict) -> dict:
    """The failed checks that are errors of the kernel (all but the engines' float64 agreement and the
    reference on degenerate problems)."""
    return {k: v for k, v in res["failures"].items() if not k.endswith((": engines", ": reference-degenerate"))}


if __name__ == "__main__":
    sys.exit(main())
