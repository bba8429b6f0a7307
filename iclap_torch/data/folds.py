"""Folds of explorations: the one home of the leakage guard.

The paper's protocol (Sec. V) holds out one exploration index of every object:
fold f tests the explorations with ``index == f`` and trains on all others.
The same split is used

* by :func:`iclap_torch.evaluation.leave_one_out` (outer folds, test-set draws),
* by the ``"auto"`` searches of the recognizers (``label_scale``,
  ``temperature``) and by the training of learned features (inner folds
  inside the training explorations only),
* by :func:`iclap_torch.training.train_folds` (one encoder per outer fold).

Everything here works on lists of :class:`~iclap_torch.data.Exploration`
and numpy index arrays; nothing looks at the readings themselves except
:func:`exploration_digest`, which identifies an exploration's data.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable, Iterator, Sequence
from typing import NamedTuple

import numpy as np

from .._checks import integer
from .dataset import Exploration

__all__ = [
    "SAMPLINGS",
    "exploration_indices",
    "fold_split",
    "InnerFold",
    "inner_folds",
    "inner_draws",
    "draw_rng",
    "draw_test_sets",
    "exploration_digest",
]

SAMPLINGS = ("random", "consecutive")


def _explorations(name: str, explorations: object) -> list[Exploration]:
    """``explorations`` as a list, every item an :class:`Exploration` (else a TypeError naming ``name``)."""
    if explorations is None or isinstance(explorations, (str, bytes, Exploration, np.ndarray)):
        raise TypeError(f"{name}: expected a sequence of Exploration, got {type(explorations).__name__}")
    try:
        exps = list(explorations)  # type: ignore[call-overload]
    except TypeError:
        raise TypeError(f"{name}: expected a sequence of Exploration, got {type(explorations).__name__}") from None
    for i, e in enumerate(exps):
        if not isinstance(e, Exploration):
            raise TypeError(f"{name}[{i}]: expected an Exploration, got {type(e).__name__}")
    return exps


def _generator(name: str, rng: object) -> np.random.Generator:
    if not isinstance(rng, np.random.Generator):
        raise TypeError(
            f"{name}: expected a numpy Generator (e.g. np.random.default_rng(seed)), got {type(rng).__name__}"
        )
    return rng


def exploration_indices(explorations: Iterable[Exploration]) -> list[int]:
    """Sorted distinct exploration indices of a list of explorations.

    Raises:
        TypeError: ``explorations`` is no sequence of :class:`Exploration`.
    """
    return sorted({int(e.index) for e in _explorations("explorations", explorations)})


def fold_split(explorations: Sequence[Exploration], fold: int) -> tuple[list[Exploration], list[Exploration]]:
    """The leave-one-out split of fold ``fold``: (training = index != fold, test = index == fold).

    Empty explorations are left out of the training list (they carry no
    readings); the order of ``explorations`` is kept.

    Args:
        explorations: all explorations (list of Exploration).
        fold: the held-out exploration index (an integer; 2.0 is 2, 0.9 raises).

    Raises:
        ValueError: no exploration has index ``fold``, or ``fold`` is a fraction.
        TypeError: ``fold`` is no number, or ``explorations`` holds something other than explorations.
    """
    exps = _explorations("explorations", explorations)
    f = integer("fold", fold)
    test = [e for e in exps if e.index == f]
    if not test:
        raise ValueError(f"fold: no exploration has index {fold}")
    train = [e for e in exps if e.index != f and len(e) > 0]
    return train, test


class InnerFold(NamedTuple):
    """One inner leave-one-exploration-out fold inside training explorations.

    Attributes:
        held: the held-out exploration index.
        train: positions (into the list given to :func:`inner_folds`) of the
            explorations with another index.
        test: positions of the held-out explorations whose object also occurs
            in ``train`` (a class the inner model knows).
    """

    held: int
    train: list[int]
    test: list[int]


def inner_folds(
    explorations: Sequence[Exploration], name: str = "explorations", indices: Sequence[int] | None = None
) -> Iterator[InnerFold]:
    """Inner leave-one-exploration-out folds of training explorations, in index order.

    Args:
        explorations: the TRAINING explorations only (the caller's outer test
            explorations must not be in this list).
        name: argument name used in the error message.
        indices: the held-out indices to use (default: all distinct indices).

    Raises:
        ValueError: fewer than two distinct exploration indices.
    """
    exps = _explorations(name, explorations)
    all_indices = exploration_indices(exps)
    if len(all_indices) < 2:
        raise ValueError(
            f"{name}: inner folds need training explorations with at least two different indices, found {all_indices}"
        )
    for held in all_indices if indices is None else [integer("indices", i) for i in indices]:
        train = [i for i, e in enumerate(exps) if e.index != held]
        known = {exps[i].object_id for i in train}
        test = [i for i, e in enumerate(exps) if e.index == held and e.object_id in known]
        yield InnerFold(int(held), train, test)


def inner_draws(
    explorations: Sequence[Exploration],
    positions: Sequence[int],
    touches: Iterable[int],
    draws: int,
    rng: np.random.Generator,
) -> list[tuple[int, np.ndarray]]:
    """Random test sets of the inner folds: for each held-out exploration, m, and draw.

    Order: explorations in ``positions`` order, then ``touches`` in order, then
    the draws; explorations shorter than m get no draw for that m. Each set
    is ``rng.choice(T, m, replace=False)`` (unsorted), so the stream of
    ``rng`` is consumed exactly as the recognizers' searches always have.

    Args:
        explorations: the list the positions index.
        positions: the held-out explorations (e.g. ``InnerFold.test``),
            integers in 0..len(explorations) - 1.
        touches: touch counts m (integers >= 1; read once).
        draws: test sets per (exploration, m) (integer >= 0).
        rng: numpy Generator.

    Returns:
        [(position, (m,) int64 reading indices)].

    Raises:
        ValueError / TypeError naming ``positions``, ``touches``, ``draws``,
        ``rng`` or ``explorations``.
    """
    draws = integer("draws", draws, 0)
    rng = _generator("rng", rng)
    ms = []
    for m in touches:
        try:
            ms.append(integer("touches", m, 1))
        except ValueError:
            raise ValueError(f"touches: expected integers >= 1, got {m!r}") from None
    n = len(explorations)
    pos = []
    for i in positions:
        p = integer("positions", i)
        if not 0 <= p < n:
            raise ValueError(f"positions: {i!r} is out of range for {n} explorations (0..{n - 1})")
        if not isinstance(explorations[p], Exploration):
            raise TypeError(f"explorations[{p}]: expected an Exploration, got {type(explorations[p]).__name__}")
        pos.append(p)
    out = []
    for i in pos:
        e = explorations[i]
        for m in ms:
            for _ in range(draws if len(e) >= m else 0):
                out.append((i, rng.choice(len(e), m, replace=False)))
    return out


def draw_rng(seed: int, fold: int, object_id: int, m: int) -> np.random.Generator:
    """The random stream of the draws of one (fold, object, m) cell of the outer protocol.

    Args:
        seed: the protocol's seed, an integer >= 0.
        fold, object_id: integers (any sign: taken modulo 2**32).
        m: touches per test set, an integer >= 1.

    Raises:
        ValueError / TypeError naming the argument (fractions such as 2.7 are not truncated).
    """
    seed, m = integer("seed", seed, 0), integer("m", m, 1)
    fold, object_id = integer("fold", fold), integer("object_id", object_id)
    return np.random.default_rng(np.random.SeedSequence([seed, fold & 0xFFFFFFFF, object_id & 0xFFFFFFFF, m]))


def draw_test_sets(
    num_readings: int, m: int, repeats: int, rng: np.random.Generator, sampling: str = "random"
) -> list[np.ndarray]:
    """Reading indices of ``repeats`` test sets of ``m`` readings out of ``num_readings``.

    Args:
        num_readings: T, readings in the exploration (integer >= m).
        m: touches per test set (integer >= 1).
        repeats: number of test sets (integer >= 1).
        rng: numpy Generator (see :func:`draw_rng`).
        sampling: ``"random"``: m distinct readings, uniformly without
            replacement (returned sorted); ``"consecutive"``: a window of m
            consecutive readings at a uniformly random start, like a live
            exploration.

    Returns:
        ``repeats`` int64 arrays of shape (m,).

    Raises:
        ValueError / TypeError naming the argument (fractions such as 10.9 are not truncated).
    """
    if sampling not in SAMPLINGS:
        raise ValueError(f"sampling: expected one of {SAMPLINGS}, got {sampling!r}")
    rng = _generator("rng", rng)
    num_readings, m, repeats = integer("num_readings", num_readings), integer("m", m), integer("repeats", repeats)
    if m < 1:
        raise ValueError(f"m: need at least 1 touch, got {m}")
    if m > num_readings:
        raise ValueError(f"m: cannot draw {m} readings from an exploration of {num_readings}")
    if repeats < 1:
        raise ValueError(f"repeats: expected >= 1, got {repeats}")
    out = []
    for _ in range(repeats):
        if sampling == "random":
            idx = np.sort(rng.choice(num_readings, size=m, replace=False))
        else:
            start = int(rng.integers(0, num_readings - m + 1))
            idx = np.arange(start, start + m)
        out.append(idx.astype(np.int64))
    return out


def exploration_digest(exploration: Exploration) -> str:
    """SHA-1 (hex) of an exploration's frames, baseline and positions: identifies its data.

    Recorded with trained models so that they are never evaluated on data
    other than those their training explorations held (e.g. a re-simulated
    dataset with the same (object_id, index) pairs).

    Raises:
        TypeError: ``exploration`` is no :class:`Exploration`.
    """
    if not isinstance(exploration, Exploration):
        raise TypeError(f"exploration: expected an Exploration, got {type(exploration).__name__}")
    h = hashlib.sha1()
    h.update(np.ascontiguousarray(exploration.frames).tobytes())
    h.update(b"-" if exploration.baseline is None else np.ascontiguousarray(exploration.baseline).tobytes())
    h.update(np.ascontiguousarray(exploration.positions).tobytes())
    return h.hexdigest()
