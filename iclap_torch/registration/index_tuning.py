"""From how many target points the compiled kernel's k-d tree beats its brute force, measured on this machine.

The exact search of the compiled kernel (:mod:`._fused_nn`) has two paths with identical answers (tested bit
for bit): a SIMD brute force over every target point and a k-d tree (:class:`._fused_nn.Tree`). Which one is
faster depends on the target's size *and on the CPU*: inside ICP (test sets of 20 touches, mostly against
wrong models) the tree overtook the brute force at about 1,500 points on the 2-core AVX2 and AVX-512 machines
of the ninth and tenth sessions, but only at about 6,500 points on an AVX-512 CPU with full-width vector units
(twelfth session: 31 G distances/s per core in the brute force; docs/benchmarks.md). A fixed threshold leaves
up to 1.6x on the table on one of them, so the default, ``INDEX_MIN_POINTS = "auto"``, measures it once per
machine:

* :func:`calibrate` times :func:`~iclap_torch.registration.batched_icp` (compiled engine, ``se3``) on
  synthetic workloads of the benchmark's kind (24 pairs: 6 test sets of 20 noisy touches x 4 bumpy
  ellipsoids of 20-80 mm) at :data:`SIZES` target points, with the tree forced off and on (best of
  ``repeats`` alternating calls, the same calls' results compared), and :func:`choose_threshold` puts the
  threshold where the log time ratio crosses 1 (log-log interpolation between the sizes around the crossing);
* :func:`calibration` keeps the result for the process and in a JSON file next to the compiled library
  (:func:`calibration_path`: keyed, like the library, by its source, flags and machine), so it is measured once
  per machine (about 0.1-1 s), at ``iclap build-kernel`` or on the first registration of a target of at least
  :data:`AUTO_FLOOR` points, whichever comes first;
* :func:`index_min_points` resolves the setting for a call: ``_fused_nn.INDEX_MIN_POINTS`` (an int: the tree
  from that many points; None: never; ``"auto"``: the environment variable :data:`ENV` if set, else the
  calibration). Targets below :data:`AUTO_FLOOR` points are brute-forced under ``"auto"`` without calibrating
  (the tree lost there on every machine measured: 0.37-0.88x at 1,000 points).

The calibration also picks the tree's leaf size among :data:`LEAVES` (first, by timing the tree alone at the
sizes of at least :data:`LEAF_MIN_SIZE` points; the threshold is then measured with that leaf), resolved by
:func:`tree_leaf` like the threshold (``_fused_nn.TREE_LEAF``, then :data:`LEAF_ENV`, then the calibration):
128-point leaves were the fastest of 8-256 on the ninth session's machine, 256 were 5-9 % faster inside ICP at
10,000-30,000 points on the thirteenth's.

The choices change speed only, never a result.
"""

from __future__ import annotations

import json
import math
import os
import platform
import tempfile
import threading
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from numbers import Integral, Real
from pathlib import Path
from typing import NamedTuple

import torch

from . import _fused_nn

__all__ = [
    "AUTO",
    "AUTO_FLOOR",
    "DEFAULT_LEAF",
    "ENV",
    "LEAF_ENV",
    "LEAF_MIN_SIZE",
    "LEAVES",
    "MIN_SIZE",
    "SIZES",
    "IndexCalibration",
    "calibrate",
    "calibration",
    "calibration_path",
    "choose_threshold",
    "forced_index_min_points",
    "forced_tree_leaf",
    "index_min_points",
    "tree_leaf",
]

AUTO = "auto"
ENV = "ICLAP_TORCH_INDEX_MIN_POINTS"
"""Environment variable read under ``INDEX_MIN_POINTS = "auto"``: an integer >= 1 (the tree from that many
points), ``off`` (never a tree) or ``auto`` (calibrate)."""
AUTO_FLOOR = 1000
"""Under ``"auto"``, targets of fewer points never get a tree (and do not trigger the calibration)."""
SIZES = (1500, 3000, 6000, 12000, 24000)
"""Target sizes (points) that :func:`calibrate` times by default."""
MIN_SIZE = 32
"""The smallest target size :func:`calibrate` accepts (its models have 85-115 % of it and give 20 points)."""
LEAVES = (128, 256)
"""Leaf sizes (points, at most; <= 256) that :func:`calibrate` times by default; the first wins a tie."""
DEFAULT_LEAF = 128
"""The leaf size where nothing was measured (the compiled kernel unavailable: no tree is built then anyway)."""
LEAF_MIN_SIZE = 6000
""":func:`calibrate` times the leaf sizes at its sizes of at least this many points (at its largest size if none)."""
LEAF_ENV = "ICLAP_TORCH_TREE_LEAF"
"""Environment variable read under ``TREE_LEAF = "auto"``: an integer 1..256 or ``auto`` (calibrate)."""
_VERSION = 2  # 2: the leaf size measured too (files of version 1 are measured again)
_FORCED = threading.local()
_FORCED_LEAF = threading.local()
_LOCK = threading.Lock()
_CACHED: IndexCalibration | None = None


class IndexCalibration(NamedTuple):
    """Result of :func:`calibrate`.

    Attributes:
        threshold: points from which the tree is used (>= the smallest size timed).
        sizes: (S,) target sizes timed (points); brute_s, tree_s: (S,) best times of the same call with the
            tree off and forced on (s); identical: whether every call's results were equal.
        measured: Unix time of the measurement (s); source: ``"measured"`` or the JSON file it was read from.
        leaf: points per leaf chosen (and used for ``tree_s``); leaves, leaf_s: the leaf sizes timed and the
            tree's best time with each, summed over the sizes they were timed at (s; empty: not timed).
    """

    threshold: int
    sizes: tuple[int, ...]
    brute_s: tuple[float, ...]
    tree_s: tuple[float, ...]
    identical: bool
    measured: float
    source: str = "measured"
    leaf: int = DEFAULT_LEAF
    leaves: tuple[int, ...] = ()
    leaf_s: tuple[float, ...] = ()

    def summary(self) -> str:
        """One line: the threshold, the tree's speed-up at each size and the leaf size chosen."""
        ratios = ", ".join(f"{p}: x{b / t:.2f}" for p, b, t in zip(self.sizes, self.brute_s, self.tree_s))
        leaf = f"; {self.leaf}-point leaves"
        if len(self.leaves) > 1:
            best = min(self.leaf_s)
            leaf += " (" + ", ".join(f"{n}: x{best / t:.2f}" for n, t in zip(self.leaves, self.leaf_s)) + ")"
        return f"k-d tree from {self.threshold} points (tree vs brute force inside ICP, {ratios}){leaf}"


def _check_sizes(sizes: object, minimum: int) -> list[int]:
    """``sizes`` as a non-empty increasing list of ints >= ``minimum``; TypeError / ValueError naming it."""
    if isinstance(sizes, (str, bytes)) or not isinstance(sizes, Sequence):
        raise TypeError(f"sizes: expected a sequence of point counts, got {type(sizes).__name__}")
    if not sizes or not all(isinstance(p, Integral) and not isinstance(p, bool) for p in sizes):
        raise ValueError(f"sizes: expected a non-empty sequence of integers, got {list(sizes)}")
    out = [int(p) for p in sizes]
    if out[0] < minimum or any(b <= a for a, b in zip(out, out[1:])):
        raise ValueError(f"sizes: expected increasing point counts >= {minimum}, got {out}")
    return out


def choose_threshold(sizes: Sequence[int], brute_s: Sequence[float], tree_s: Sequence[float]) -> int:
    """The target size from which the tree is at least as fast as the brute force.

    Args:
        sizes: (S,) increasing target sizes (points, >= 1); brute_s, tree_s: (S,) positive times (s) of the
            same work with the brute force and with the tree.

    Returns:
        The smallest size from which the tree wins at every larger size timed, moved down to where the log
        time ratio crosses 0 between it and the size before (log-log interpolation); ``sizes[0]`` when the
        tree wins everywhere, ``2 * sizes[-1]`` when it wins nowhere (it always wins eventually: O(log P)
        against O(P) per query).
    """
    sizes = _check_sizes(sizes, 1)
    for name, times in (("brute_s", brute_s), ("tree_s", tree_s)):
        if isinstance(times, (str, bytes)) or not isinstance(times, Sequence):
            raise TypeError(f"{name}: expected a sequence of times (s), got {type(times).__name__}")
        if not all(isinstance(v, Real) and not isinstance(v, bool) and math.isfinite(v) and v > 0 for v in times):
            raise ValueError(f"{name}: expected positive finite times (s), got {list(times)}")
    n = len(sizes)
    if len(brute_s) != n or len(tree_s) != n:
        raise ValueError(f"sizes, brute_s, tree_s: expected equal lengths, got {n}, {len(brute_s)}, {len(tree_s)}")
    gain = [math.log(b / t) for b, t in zip(brute_s, tree_s)]  # > 0: the tree is faster
    k = n
    while k > 0 and gain[k - 1] >= 0:
        k -= 1
    if k == n:
        return 2 * int(sizes[-1])
    if k == 0:
        return int(sizes[0])
    lo, hi = math.log(sizes[k - 1]), math.log(sizes[k])
    frac = -gain[k - 1] / (gain[k] - gain[k - 1])  # gain[k - 1] < 0 <= gain[k]
    return int(math.ceil(math.exp(lo + frac * (hi - lo))))


@contextmanager
def _thread_setting(local: threading.local, value: object, unset: object) -> Iterator[None]:
    """``local.value = value`` within the block (this thread only), then back to what it was (``unset``: none)."""
    saved = getattr(local, "value", unset)
    local.value = value
    try:
        yield
    finally:
        local.value = saved


@contextmanager
def forced_index_min_points(value: int | None) -> Iterator[None]:
    """Within the block, on this thread only, the compiled engine uses the tree from ``value`` points (None:
    never), whatever ``INDEX_MIN_POINTS`` says (how :func:`calibrate` times both paths)."""
    if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
        raise ValueError(f"value: expected an int >= 1 or None, got {value!r}")
    with _thread_setting(_FORCED, value, AUTO):
        yield


@contextmanager
def forced_tree_leaf(value: int) -> Iterator[None]:
    """Within the block, on this thread only, trees get ``value`` points per leaf (1..256), whatever
    ``TREE_LEAF`` says (how :func:`calibrate` times the leaf sizes)."""
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= 256:
        raise ValueError(f"value: expected an int in 1..256, got {value!r}")
    with _thread_setting(_FORCED_LEAF, value, None):
        yield


def _synthetic(points: int, gen: torch.Generator) -> tuple[torch.Tensor, ...]:
    """4 bumpy ellipsoids (20-80 mm semi-axes) of ``points`` +-15 % points and 6 test sets of 20 of their points
    with 2 mm noise (the benchmark's paper workload at another model size): src (6, 20, 3), tgt (4, P, 3),
    slen, tlen."""
    models = []
    for _ in range(4):
        p = int(torch.randint(int(points * 0.85), int(points * 1.15) + 1, (1,), generator=gen))
        d = torch.randn(p, 3, generator=gen, dtype=torch.float64)
        d = d / d.norm(dim=1, keepdim=True)
        axes = 20.0 + 60.0 * torch.rand(3, generator=gen, dtype=torch.float64)
        phase = 6.0 * float(torch.rand(1, generator=gen))
        bump = 1.0 + 0.15 * torch.sin(3 * d[:, :1] + phase) * torch.cos(2 * d[:, 1:2])
        models.append((d * axes * bump).float())
    tlen = torch.tensor([m.shape[0] for m in models])
    tgt = torch.zeros(4, int(tlen.max()), 3)
    for m, x in enumerate(models):
        tgt[m, : x.shape[0]] = x
    src = torch.stack(
        [models[i % 4][torch.randperm(models[i % 4].shape[0], generator=gen)[:20]] for i in range(6)]
    ) + 2.0 * torch.randn(6, 20, 3, generator=gen)
    return src, tgt, torch.full((6,), 20), tlen


def calibrate(
    sizes: Sequence[int] = SIZES, repeats: int = 3, seed: int = 0, leaves: Sequence[int] = LEAVES
) -> IndexCalibration:
    """Choose the tree's leaf size, then time the brute force against the tree inside ICP at ``sizes`` target
    points and choose the threshold.

    Args:
        sizes: (S,) increasing target sizes (points, >= :data:`MIN_SIZE`: each synthetic test set takes 20 of
            a model's points).
        repeats: alternating timed calls per path and size (>= 1); the best of each is kept.
        seed: seed of the synthetic clouds (an integer >= 0).
        leaves: leaf sizes to choose from (points, 1..256; one: no choice timed), timed with the tree forced on
            at the sizes >= :data:`LEAF_MIN_SIZE` (the largest size if none is); the fastest in sum wins, the
            first on a tie.

    Returns:
        The :class:`IndexCalibration` (not stored: :func:`calibration` does that). RuntimeError where the
        compiled kernel is unavailable (there is no tree to tune then). The synthetic targets are dropped from
        ``batched_icp``'s target cache after use (with a full cache, one of the caller's targets may have made
        room for them: it is prepared again on its next call; results never change).
    """
    from .icp import _forget_target, batched_icp  # icp imports this module

    sizes = _check_sizes(sizes, MIN_SIZE)
    if isinstance(repeats, bool) or not isinstance(repeats, int) or repeats < 1:
        raise ValueError(f"repeats: expected an int >= 1, got {repeats!r}")
    if isinstance(seed, bool) or not isinstance(seed, Integral) or not 0 <= int(seed) < 2**63:
        raise ValueError(f"seed: expected an integer in [0, 2**63), got {seed!r}")
    if isinstance(leaves, (str, bytes)) or not isinstance(leaves, Sequence) or not leaves:
        raise ValueError(f"leaves: expected a non-empty sequence of leaf sizes (1..256), got {leaves!r}")
    for n in leaves:
        if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= 256:
            raise ValueError(f"leaves: expected leaf sizes in 1..256 (points), got {list(leaves)}")
    _fused_nn._lib()  # RuntimeError with the reason where the kernel cannot be built
    gen = torch.Generator().manual_seed(seed)
    clouds = [_synthetic(int(points), gen) for points in sizes]
    identical = True

    def timed(setting: tuple[int | None, int], cloud) -> tuple[float, object]:
        with forced_index_min_points(setting[0]), forced_tree_leaf(setting[1]):
            t0 = time.perf_counter()
            out = batched_icp(*cloud, transform="se3", engine="compiled")
            return time.perf_counter() - t0, out

    def race(settings: list[tuple[int | None, int]], cloud) -> list[float]:
        """Best of ``repeats`` alternating calls per setting after one warm-up each (packs, builds the trees)."""
        nonlocal identical
        best, outs = [math.inf] * len(settings), [None] * len(settings)
        for setting in settings:
            timed(setting, cloud)
        for _ in range(repeats):
            for k, setting in enumerate(settings):
                secs, outs[k] = timed(setting, cloud)
                best[k] = min(best[k], secs)
        identical = identical and all(
            torch.equal(getattr(o, f), getattr(outs[0], f))
            for o in outs[1:]
            for f in ("error", "rotation", "iterations")
        )
        return [max(b, 1e-9) for b in best]

    leaf_list = [int(n) for n in leaves]
    leaf_s = [0.0] * len(leaf_list)
    if len(leaf_list) > 1:
        at = [c for p, c in zip(sizes, clouds) if p >= LEAF_MIN_SIZE] or clouds[-1:]
        for cloud in at:
            leaf_s = [a + b for a, b in zip(leaf_s, race([(1, n) for n in leaf_list], cloud))]
    leaf = leaf_list[leaf_s.index(min(leaf_s))]
    brute_s, tree_s = [], []
    for cloud in clouds:
        b, t = race([(None, leaf), (1, leaf)], cloud)
        _forget_target(cloud[1])  # out of the target cache again (it keeps the caller's targets)
        brute_s.append(b)
        tree_s.append(t)
    return IndexCalibration(
        threshold=choose_threshold(sizes, brute_s, tree_s),
        sizes=tuple(int(p) for p in sizes),
        brute_s=tuple(brute_s),
        tree_s=tuple(tree_s),
        identical=identical,
        measured=time.time(),
        leaf=leaf,
        leaves=tuple(leaf_list) if len(leaf_list) > 1 else (),
        leaf_s=tuple(leaf_s) if len(leaf_list) > 1 else (),
    )


def calibration_path() -> Path:
    """The JSON file of this machine's calibration: next to the compiled library, keyed like it."""
    lib = _fused_nn.library_path()
    return lib.with_name(lib.stem + ".index.json")


def _read(path: Path) -> IndexCalibration | None:
    try:
        data = json.loads(path.read_text())
        if data.get("version") != _VERSION or data.get("machine") != platform.machine():
            return None
        cal = IndexCalibration(
            threshold=int(data["threshold"]),
            sizes=tuple(int(p) for p in data["sizes"]),
            brute_s=tuple(float(v) for v in data["brute_s"]),
            tree_s=tuple(float(v) for v in data["tree_s"]),
            identical=bool(data["identical"]),
            measured=float(data["measured"]),
            source=str(path),
            leaf=int(data["leaf"]),
            leaves=tuple(int(n) for n in data["leaves"]),
            leaf_s=tuple(float(v) for v in data["leaf_s"]),
        )
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return cal if cal.threshold >= 1 and 1 <= cal.leaf <= 256 else None


def _write(path: Path, cal: IndexCalibration) -> None:
    """Atomically (a unique temporary file moved into place); a failure only costs a later re-measurement."""
    data = {"version": _VERSION, "machine": platform.machine(), **cal._asdict()}
    data.pop("source")
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=path.stem + ".", suffix=".tmp", dir=path.parent)
        with os.fdopen(fd, "w") as fh:
            json.dump(data, fh, indent=1)
        os.replace(tmp, path)
    except OSError:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)


def calibration(refresh: bool = False) -> IndexCalibration:
    """This machine's :class:`IndexCalibration`: kept for the process, read from :func:`calibration_path`, or
    measured by :func:`calibrate` and written there (``refresh``: measure again). Thread-safe."""
    global _CACHED
    with _LOCK:
        if _CACHED is not None and not refresh:
            return _CACHED
        path = calibration_path()
        cal = None if refresh else _read(path)
        if cal is None:
            cal = calibrate()
            _write(path, cal)
        _CACHED = cal
        return cal


def _parse(value: object, name: str, maximum: int | None = None, off: bool = True) -> int | None | str:
    """A setting: an int (or digit string) in 1..``maximum``, ``"auto"``, or with ``off`` None for None / 'off' /
    'none' / 'never'; otherwise a ValueError naming ``name``."""
    if off and value is None:
        return None
    if isinstance(value, str):
        text = value.strip().lower()
        if off and text in ("off", "none", "never"):
            return None
        if text == AUTO:
            return AUTO
        if text.isascii() and text.isdigit():
            value = int(text)
    if isinstance(value, int) and not isinstance(value, bool) and 1 <= value <= (maximum or value):
        return value
    expected = "an int >= 1, None / 'off' (no tree)" if off else f"an int in 1..{maximum} (points per leaf)"
    raise ValueError(f"{name}: expected {expected} or 'auto', got {value!r}")


def index_min_points(max_points: int | None = None) -> int | None:
    """The tree threshold (points; None: no tree) in effect for a call whose largest target has ``max_points``
    points (None: unknown, calibrate if needed).

    Order: :func:`forced_index_min_points` on this thread, ``_fused_nn.INDEX_MIN_POINTS`` if not ``"auto"``,
    the environment variable :data:`ENV`, the machine's :func:`calibration`. Under ``"auto"`` a call whose
    targets all have fewer than :data:`AUTO_FLOOR` points gets None without calibrating; so does one where the
    compiled kernel is unavailable.
    """
    if max_points is not None and (
        isinstance(max_points, bool) or not isinstance(max_points, Integral) or max_points < 0
    ):
        raise ValueError(f"max_points: expected None or an integer >= 0, got {max_points!r}")
    forced = getattr(_FORCED, "value", AUTO)
    if forced != AUTO:
        return forced  # type: ignore[return-value]
    setting = _parse(_fused_nn.INDEX_MIN_POINTS, "_fused_nn.INDEX_MIN_POINTS")
    if setting == AUTO:
        setting = _parse(os.environ.get(ENV, AUTO), f"${ENV}")
    if setting != AUTO:
        return setting  # type: ignore[return-value]
    if max_points is not None and max_points < AUTO_FLOOR:
        return None
    if not _fused_nn.available():
        return None
    return calibration().threshold


def tree_leaf() -> int:
    """Points per leaf (at most) of the trees built now.

    Order: :func:`forced_tree_leaf` on this thread, ``_fused_nn.TREE_LEAF`` if an int, the environment variable
    :data:`LEAF_ENV`, the machine's :func:`calibration` (:data:`DEFAULT_LEAF` where the kernel is unavailable).
    """
    forced = getattr(_FORCED_LEAF, "value", None)
    if forced is not None:
        return forced
    for value, name in ((_fused_nn.TREE_LEAF, "_fused_nn.TREE_LEAF"), (os.environ.get(LEAF_ENV, AUTO), f"${LEAF_ENV}")):
        leaf = _parse(value, name, maximum=256, off=False)
        if leaf != AUTO:
            return leaf  # type: ignore[return-value]
    if not _fused_nn.available():
        return DEFAULT_LEAF
    return calibration().leaf
