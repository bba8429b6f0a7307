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


def exploration_indices(explorations: Iterable[Exploration]) -> list[int]:
    """Sorted distinct exploration indices of a list of explorations."""
    return sorted({int(e.index) for e in explorations})


def fold_split(explorations: Sequence[Exploration], fold: int) -> tuple[list[Exploration], list[Exploration]]:
    """The leave-one-out split of fold ``fold``: (training = index != fold, test = index == fold).

    Empty explorations are left out of the training list (they carry no
    readings); the order of ``explorations`` is kept.

    Args:
        explorations: all explorations (list of Exploration).
        fold: the held-out exploration index.

    Raises:
        ValueError: no exploration has index ``fold``.
    """
    exps = list(explorations)
    f = int(fold)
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
    exps = list(explorations)
    all_indices = exploration_indices(exps)
    if len(all_indices) < 2:
        raise ValueError(
            f"{name}: inner folds need training explorations with at least two different indices, found {all_indices}"
        )
    for held in all_indices if indices is None else [int(i) for i in indices]:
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
        positions: the held-out explorations (e.g. ``InnerFold.test``).
        touches: touch counts m (>= 1).
        draws: test sets per (exploration, m) (>= 0).
        rng: numpy Generator.

    Returns:
        [(position, (m,) int64 reading indices)].
    """
    out = []
    for i in positions:
        e = explorations[i]
        for m in touches:
            m = int(m)
            if m < 1:
                raise ValueError(f"touches: expected integers >= 1, got {m}")
            for _ in range(int(draws) if len(e) >= m else 0):
                out.append((i, rng.choice(len(e), m, replace=False)))
    return out


def draw_rng(seed: int, fold: int, object_id: int, m: int) -> np.random.Generator:
    """The random stream of the draws of one (fold, object, m) cell of the outer protocol."""
    return np.random.default_rng(
        np.random.SeedSequence([int(seed), int(fold) & 0xFFFFFFFF, int(object_id) & 0xFFFFFFFF, int(m)])
    )


def draw_test_sets(
    num_readings: int, m: int, repeats: int, rng: np.random.Generator, sampling: str = "random"
) -> list[np.ndarray]:
    """Reading indices of ``repeats`` test sets of ``m`` readings out of ``num_readings``.

    Args:
        num_readings: T, readings in the exploration (>= m).
        m: touches per test set (>= 1).
        repeats: number of test sets.
        rng: numpy Generator (see :func:`draw_rng`).
        sampling: ``"random"``: m distinct readings, uniformly without
            replacement (returned sorted); ``"consecutive"``: a window of m
            consecutive readings at a uniformly random start, like a live
            exploration.

    Returns:
        ``repeats`` int64 arrays of shape (m,).
    """
    if sampling not in SAMPLINGS:
        raise ValueError(f"sampling: expected one of {SAMPLINGS}, got {sampling!r}")
    num_readings, m, repeats = int(num_readings), int(m), int(repeats)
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
    """
    h = hashlib.sha1()
    h.update(np.ascontiguousarray(exploration.frames).tobytes())
    h.update(b"-" if exploration.baseline is None else np.ascontiguousarray(exploration.baseline).tobytes())
    h.update(np.ascontiguousarray(exploration.positions).tobytes())
    return h.hexdigest()
