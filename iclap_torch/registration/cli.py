"""``iclap build-kernel``: compile the registration's C kernel now (set-up time) instead of at first use."""

from __future__ import annotations

import argparse
import time


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "build-kernel",
        help="compile the C kernel of the batched registration into the cache (about a minute, once per version)",
        description=(
            "Compile (or find) the C nearest-neighbour / ICP kernel of iclap_torch.registration in "
            "$ICLAP_TORCH_CACHE or ~/.cache/iclap_torch, and measure from how many target points its k-d tree "
            "beats the brute force on this machine (about a second; kept next to the library). Without this step "
            "the first registration does both. Exit code 1 when it cannot be built (the torch engine is used then)."
        ),
    )
    p.add_argument(
        "--recalibrate",
        action="store_true",
        help="measure the k-d tree threshold again (e.g. after an idle-machine re-run; the results never change)",
    )
    p.set_defaults(func=_build)


def _build(args: argparse.Namespace) -> int:
    from . import _fused_nn

    t0 = time.perf_counter()
    ok = _fused_nn.available()
    if not ok:
        print(f"iclap build-kernel: not available ({_fused_nn.unavailable_reason()}); the torch engine is used")
        return 1
    print(f"iclap build-kernel: {_fused_nn.library_path()} ready in {time.perf_counter() - t0:.1f} s")
    from .index_tuning import calibration

    t0 = time.perf_counter()
    cal = calibration(refresh=args.recalibrate)
    how = "measured" if cal.source == "measured" else f"read from {cal.source}"
    print(f"iclap build-kernel: {cal.summary()}; {how} in {time.perf_counter() - t0:.1f} s")
    return 0
