"""Evaluating per-fold learned descriptors in the paper's leave-one-out protocol.

A learned descriptor trained for fold f has seen every exploration except
index f, so each fold must use its own checkpoint. :class:`FoldCheckpointRecognizer`
wraps any tactile recognizer (``ICLAPRecognizer``, ``BoWRecognizer``) and, in
``fit``, picks the checkpoint of the fold that is missing from its training
explorations, checks that the checkpoint's training explorations are all
among them (otherwise it refuses: the encoder would have seen test data), and
fits the wrapped recognizer with ``descriptor="learned",
descriptor_params={"checkpoint": path}``. It is a scikit-learn estimator, so
:func:`iclap_torch.evaluation.leave_one_out` clones and fits it per fold.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from sklearn.base import BaseEstimator, ClassifierMixin, clone
from sklearn.exceptions import NotFittedError

from ..data import Exploration, TactileDataset
from ..data.folds import exploration_digest
from ..features.learned import checkpoint_config_path
from ..recognizers import BoWRecognizer, ICLAPRecognizer
from ..recognizers.base import RecognizerBase, check_explorations
from ..recognizers.trained import LABEL_SOURCES, TrainedCodebookICLAPRecognizer

__all__ = [
    "FoldCheckpointRecognizer",
    "learned_recognizers",
    "checkpoint_train_explorations",
    "checkpoint_train_digests",
]


def checkpoint_train_explorations(path: str | os.PathLike) -> set[tuple[int, int]]:
    """{(object_id, index)} recorded as the training explorations of a checkpoint."""
    cfg_path = checkpoint_config_path(path)
    if not cfg_path.is_file():
        raise ValueError(f"fold_checkpoints: no JSON config beside checkpoint {path}")
    cfg = json.loads(cfg_path.read_text())
    if "train_explorations" not in cfg:
        raise ValueError(f"fold_checkpoints: {cfg_path} does not record its training explorations")
    return {(int(o), int(i)) for o, i in cfg["train_explorations"]}


def checkpoint_train_digests(path: str | os.PathLike) -> dict[tuple[int, int], str]:
    """{(object_id, index): data digest} of a checkpoint's training explorations ({} if not recorded)."""
    cfg = json.loads(checkpoint_config_path(path).read_text())
    digests = cfg.get("train_digests")
    if not digests:
        return {}
    return {(int(o), int(i)): str(d) for (o, i), d in zip(cfg["train_explorations"], digests)}


class FoldCheckpointRecognizer(ClassifierMixin, BaseEstimator):
    """A tactile recognizer whose learned descriptor is chosen per leave-one-out fold.

    Args:
        estimator: an unfitted recognizer taking ``descriptor`` and
            ``descriptor_params`` (ICLAPRecognizer or BoWRecognizer).
        fold_checkpoints: {held-out exploration index: checkpoint path}
            (keys may be strings, e.g. from JSON/Hydra).

    ``fit(explorations)``: the fold is the one checkpoint key absent from the
    training explorations' indices (ValueError unless exactly one); the
    checkpoint must have been trained on a subset of ``explorations``.
    """

    def __init__(self, estimator: RecognizerBase | None = None, fold_checkpoints: Mapping | None = None) -> None:
        self.estimator = estimator
        self.fold_checkpoints = fold_checkpoints

    def _folds(self) -> dict[int, str]:
        if not isinstance(self.fold_checkpoints, Mapping) or not self.fold_checkpoints:
            raise ValueError("fold_checkpoints: expected a non-empty {fold: checkpoint path} mapping")
        return {int(k): str(v) for k, v in self.fold_checkpoints.items()}

    def fit(self, explorations: Sequence[Exploration] | TactileDataset, y: object = None) -> FoldCheckpointRecognizer:
        """Pick the fold's checkpoint and fit the wrapped recognizer on ``explorations``."""
        if self.estimator is None:
            raise ValueError("estimator: expected a recognizer, got None")
        exps = check_explorations(explorations, "explorations")
        folds = self._folds()
        present = {e.index for e in exps}
        missing = [f for f in folds if f not in present]
        if len(missing) != 1:
            raise ValueError(
                f"explorations: expected exactly one checkpoint fold absent from the training explorations "
                f"(indices {sorted(present)}), found {missing} of {sorted(folds)}"
            )
        fold = missing[0]
        path = folds[fold]
        seen = checkpoint_train_explorations(path)
        available = {(e.object_id, e.index) for e in exps}
        leaked = sorted(seen - available)
        if leaked:
            raise ValueError(
                f"fold_checkpoints[{fold}]: {path} was trained on explorations {leaked[:5]} that are not "
                "training data of this fit (it would have seen test readings)"
            )
        digests = checkpoint_train_digests(path)
        if digests:
            by_key = {(e.object_id, e.index): e for e in exps}
            changed = sorted(k for k, d in digests.items() if exploration_digest(by_key[k]) != d)
            if changed:
                raise ValueError(
                    f"fold_checkpoints[{fold}]: {path} was trained on other data for explorations {changed[:5]} "
                    "(same ids, different readings: e.g. a re-simulated dataset)"
                )
        self.fold_ = fold
        self.checkpoint_ = path
        self.estimator_ = clone(self.estimator).set_params(descriptor="learned", descriptor_params={"checkpoint": path})
        self.estimator_.fit(exps)
        self.classes_ = np.asarray(self.estimator_.classes_)
        return self

    def _check(self):
        if not hasattr(self, "estimator_"):
            raise NotFittedError("FoldCheckpointRecognizer is not fitted yet; call fit(explorations) first")

    def decision_function(self, test_sets: Sequence[Exploration]) -> np.ndarray:
        """The wrapped recognizer's decision values, (B, n_classes), higher is better."""
        self._check()
        return self.estimator_.decision_function(test_sets)

    def predict(self, test_sets: Sequence[Exploration]) -> np.ndarray:
        """(B,) predicted object ids."""
        self._check()
        return self.estimator_.predict(test_sets)

    def save(self, path: str | os.PathLike) -> Path:
        """Save the fitted wrapped recognizer (its params name the fold's checkpoint)."""
        self._check()
        return self.estimator_.save(path)


def learned_recognizers(
    fold_checkpoints: Mapping,
    *,
    k: int = 50,
    label_scale: float | str = 1.0,
    transform: str = "se3",
    init: str = "identity",
    n_init: int = 4,
    seed: int = 0,
    bow_distance: str = "l2",
    device: str = "cpu",
    dtype: str = "float32",
    label_sources: Sequence[str] = ("kmeans",),
    word_temperature: float | None = None,
) -> dict:
    """Fold-aware recognizers for ``leave_one_out``: ``"bow/learned"`` and one iCLAP per label source.

    Args:
        fold_checkpoints: {held-out exploration index: checkpoint path}.
        label_sources: iCLAP variants (:data:`~iclap_torch.recognizers.trained.LABEL_SOURCES`):
            ``"kmeans"`` -> ``"iclap/learned"`` (refit k-means on the learned
            features of each fold's training readings, hard labels, exactly as
            for the hand-made descriptors); ``"trained"``, ``"trained_soft"``,
            ``"embedding"`` -> ``"iclap/learned_<source>"``
            (:class:`TrainedCodebookICLAPRecognizer`: the checkpoint's trained
            centres / word embedding).
        label_scale: mm per label unit, or ``"auto"`` (chosen per fold on the
            training explorations only, see ``ICLAPRecognizer``).
        word_temperature: soft-assignment temperature of the soft sources
            (None: the checkpoint's last training temperature).
        Others: recognizer settings.
    """
    scale = label_scale if isinstance(label_scale, str) else float(label_scale)
    out = {}
    for source in label_sources:
        if source not in LABEL_SOURCES:
            raise ValueError(f"label_sources: expected entries of {LABEL_SOURCES}, got {source!r}")
        common: dict[str, Any] = dict(
            descriptor="learned",
            k=k,
            label_scale=scale,
            transform=transform,
            init=init,
            n_init=n_init,
            seed=seed,
            device=device,
            dtype=dtype,
        )
        if source == "kmeans":
            out["iclap/learned"] = FoldCheckpointRecognizer(ICLAPRecognizer(**common), dict(fold_checkpoints))
        else:
            rec = TrainedCodebookICLAPRecognizer(label_source=source, word_temperature=word_temperature, **common)
            out[f"iclap/learned_{source}"] = FoldCheckpointRecognizer(rec, dict(fold_checkpoints))
    bow = BoWRecognizer(descriptor="learned", k=k, distance=bow_distance, n_init=n_init, seed=seed)
    out["bow/learned"] = FoldCheckpointRecognizer(bow, dict(fold_checkpoints))
    return out
