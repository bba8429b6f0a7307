"""Training data for the learned features: preprocessed readings and episodes.

An *episode* imitates one leave-one-out fold inside the training
explorations: for every object one of its training explorations is held out
as pseudo-test, the reference cloud of the object is built from its other
training explorations, and the queries are random subsets of m readings of
the pseudo-test explorations (m drawn per query between ``min_touches`` and
``max_touches``). The real test fold is never part of the data handed here.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from ..data import Exploration
from ..features import preprocess

__all__ = ["ReadingData", "Episode", "prepare_readings", "sample_episode"]


@dataclass
class ReadingData:
    """All readings of a list of explorations, preprocessed once.

    Attributes:
        images: (N, rows, cols) float32, max(frame - baseline, 0) / full_scale.
        positions: (N, 3) float32 pad positions, mm.
        object_ids: (N,) int64 object id of each reading.
        exploration_index: (N,) int64 exploration index of each reading.
        explorations: [(object_id, index)] of the explorations, in order.
        rows: per exploration, the (T_i,) int64 row indices of its readings.
    """

    images: torch.Tensor
    positions: torch.Tensor
    object_ids: torch.Tensor
    exploration_index: torch.Tensor
    explorations: list[tuple[int, int]]
    rows: list[torch.Tensor]

    @property
    def classes(self) -> list[int]:
        """Sorted object ids."""
        return sorted({o for o, _ in self.explorations})

    def __len__(self) -> int:
        return int(self.images.shape[0])


def prepare_readings(explorations: Sequence[Exploration], full_scale: float = 4095) -> ReadingData:
    """Preprocess the readings of ``explorations`` (list of Exploration, each T_i >= 1).

    Returns:
        :class:`ReadingData` with N = sum T_i rows, exploration 0's first.
    """
    exps = list(explorations)
    if not exps or not all(isinstance(e, Exploration) for e in exps):
        raise ValueError("explorations: expected a non-empty list of Exploration")
    keys = [(int(e.object_id), int(e.index)) for e in exps]
    if len(set(keys)) != len(keys):
        raise ValueError("explorations: duplicate (object_id, index) pairs")
    if any(len(e) == 0 for e in exps):
        raise ValueError("explorations: every exploration needs >= 1 reading")
    images = torch.cat([preprocess(e.frames, e.baseline, full_scale) for e in exps])
    positions = torch.cat([torch.as_tensor(e.positions, dtype=torch.float32) for e in exps])
    lengths = [len(e) for e in exps]
    starts = np.concatenate([[0], np.cumsum(lengths)])
    rows = [torch.arange(int(starts[i]), int(starts[i + 1])) for i in range(len(exps))]
    oids = torch.as_tensor(np.repeat([k[0] for k in keys], lengths), dtype=torch.int64)
    idx = torch.as_tensor(np.repeat([k[1] for k in keys], lengths), dtype=torch.int64)
    return ReadingData(images, positions, oids, idx, keys, rows)


@dataclass
class Episode:
    """One training episode (indices into a :class:`ReadingData`).

    Attributes:
        classes: (M,) object ids, sorted; reference m belongs to classes[m].
        reference_rows: M LongTensors, the readings of each reference cloud.
        query_rows: B LongTensors, the readings of each query (m_b >= 1).
        query_labels: (B,) int64 class index (into ``classes``) of each query.
        pseudo_test: {object_id: exploration index held out as pseudo-test}.
    """

    classes: list[int]
    reference_rows: list[torch.Tensor]
    query_rows: list[torch.Tensor]
    query_labels: torch.Tensor
    pseudo_test: dict[int, int]


def sample_episode(
    data: ReadingData,
    rng: np.random.Generator,
    queries_per_object: int = 4,
    min_touches: int = 3,
    max_touches: int = 20,
    max_reference_readings: int | None = None,
) -> Episode:
    """Draw one episode from the (training) readings.

    Args:
        data: readings of the training explorations; every object needs >= 2
            explorations.
        rng: numpy Generator (deterministic for its seed).
        queries_per_object: queries drawn from each object's pseudo-test exploration.
        min_touches, max_touches: m of each query is uniform in this range
            (clipped to the pseudo-test exploration's length).
        max_reference_readings: None (all) or the most readings per
            reference cloud (a random subset, to make steps cheaper).

    Returns:
        An :class:`Episode` with M = number of objects references and
        B = M * queries_per_object queries.
    """
    if int(queries_per_object) < 1:
        raise ValueError(f"queries_per_object: expected >= 1, got {queries_per_object}")
    if max_reference_readings is not None and int(max_reference_readings) < 1:
        raise ValueError(f"max_reference_readings: expected None or >= 1, got {max_reference_readings}")
    if not 1 <= int(min_touches) <= int(max_touches):
        raise ValueError(f"min_touches, max_touches: expected 1 <= min <= max, got {min_touches}, {max_touches}")
    classes = data.classes
    per_object: dict[int, list[int]] = {c: [] for c in classes}
    for i, (o, _) in enumerate(data.explorations):
        per_object[o].append(i)
    ref_rows, q_rows, labels, pseudo = [], [], [], {}
    for ci, c in enumerate(classes):
        ex = sorted(per_object[c], key=lambda i: data.explorations[i][1])
        if len(ex) < 2:
            raise ValueError(f"data: object {c} has {len(ex)} training exploration(s); episodes need >= 2")
        held = ex[int(rng.integers(len(ex)))]
        pseudo[c] = data.explorations[held][1]
        ref = torch.cat([data.rows[i] for i in ex if i != held])
        if max_reference_readings is not None and len(ref) > int(max_reference_readings):
            ref = ref[torch.as_tensor(np.sort(rng.choice(len(ref), size=int(max_reference_readings), replace=False)))]
        ref_rows.append(ref)
        rows = data.rows[held]
        for _ in range(int(queries_per_object)):
            m = min(int(rng.integers(int(min_touches), int(max_touches) + 1)), len(rows))
            pick = np.sort(rng.choice(len(rows), size=m, replace=False))
            q_rows.append(rows[torch.as_tensor(pick)])
            labels.append(ci)
    return Episode(classes, ref_rows, q_rows, torch.tensor(labels, dtype=torch.int64), pseudo)
