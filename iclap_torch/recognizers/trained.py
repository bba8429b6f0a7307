"""iCLAP with the codebook (and word embedding) that was trained with the encoder.

The standard :class:`~iclap_torch.recognizers.ICLAPRecognizer` with
``descriptor="learned"`` refits k-means on the learned features and uses hard
labels 1..k, so the centres (and, with ``label_mode="embedding"``, the word
embedding) optimised by :func:`~iclap_torch.training.train_fold` are never
used. :class:`TrainedCodebookICLAPRecognizer` reuses all of ICLAPRecognizer's
registration machinery (references, batched ICP, ``label_scale="auto"``,
persistence) but takes the labels from the checkpoint:

* ``label_source="kmeans"``: exactly ICLAPRecognizer (refit k-means, hard labels);
* ``"trained"``: hard nearest *trained* centre, label word + 1 (4-D clouds);
* ``"trained_soft"``: expectation of (word + 1) under
  ``Codebook.soft_assign`` with the trained centres at ``word_temperature``
  (the label the training optimised, 4-D);
* ``"embedding"``: ``soft_assign @ W`` with the trained (k, e) word
  embedding W, giving (3 + e)-D clouds (needs a checkpoint trained with
  ``label_mode="embedding"``).

The checkpoint's codebook was fitted and trained on the fold's training
explorations only; wrap this recognizer in
:class:`~iclap_torch.evaluation.FoldCheckpointRecognizer` to pick each fold's
checkpoint and check that (it sets ``descriptor="learned"`` and
``descriptor_params={"checkpoint": path}``).
"""

from __future__ import annotations

from typing import cast

import numpy as np
import torch

from ..codebook import Codebook
from ..features import Descriptor
from ..features.learned import load_checkpoint
from .registration import ICLAPRecognizer

__all__ = ["TrainedCodebookICLAPRecognizer", "LABEL_SOURCES"]

LABEL_SOURCES = ("kmeans", "trained", "trained_soft", "embedding")


class TrainedCodebookICLAPRecognizer(ICLAPRecognizer):
    """ICLAPRecognizer whose labels come from a learned checkpoint's trained codebook / word embedding.

    Args:
        label_source: one of :data:`LABEL_SOURCES` (see the module docstring).
        word_temperature: soft-assignment temperature (squared standardised
            distance units, > 0) of ``"trained_soft"`` / ``"embedding"``; None:
            the temperature of the checkpoint's last training step (its
            ``temperature_end`` if it has no history).
        label_scale_grid: as for ICLAPRecognizer; the default spans
            0.05..20 so that embedding coordinates (of learned, not unit,
            spacing) are covered too.
        All other arguments: as for :class:`~iclap_torch.recognizers.ICLAPRecognizer`
        (``k`` is ignored unless ``label_source="kmeans"``: the checkpoint's
        codebook fixes it). ``descriptor`` must be ``"learned"`` with
        ``descriptor_params={"checkpoint": path}``.

    Fitted attributes (beyond ICLAPRecognizer's): ``word_embedding_`` ((k, e)
    float64 or None), ``word_temperature_`` (float).
    """

    def __init__(
        self,
        descriptor: str | Descriptor = "learned",
        descriptor_params: dict | None = None,
        label_source: str = "trained",
        word_temperature: float | None = None,
        k: int = 50,
        label_scale: float | str = "auto",
        label_scale_grid: tuple = (0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0),
        label_scale_touches: tuple = (5, 10),
        label_scale_draws: int = 3,
        soft_labels: float | None = None,
        transform: str = "se3",
        init: str = "identity",
        n_hypotheses: int = 8,
        max_iterations: int = 50,
        tolerance: float = 1e-9,
        relative_tolerance: float = 1e-6,
        temperature: float | str = 0.05,
        pose_prior_mm: float | str | None = None,
        n_init: int = 4,
        standardize: bool = True,
        seed: int = 0,
        full_scale: int | None = None,
        device: str = "cpu",
        dtype: str = "float32",
    ) -> None:
        self._keep_params(locals())

    # ICLAPRecognizer parameters that do not apply (fixed, not estimator parameters)
    labels = "index"
    label_dim = 2
    label_ordering = "spectral"

    # -- labels ---------------------------------------------------------------------
    def _check_source(self):
        if self.label_source not in LABEL_SOURCES:
            raise ValueError(f"label_source: expected one of {LABEL_SOURCES}, got {self.label_source!r}")

    def _fit_words(self, explorations) -> torch.Tensor:
        self._check_source()
        if self.label_source == "kmeans":
            return super()._fit_words(explorations)
        self.descriptor_ = self._make_descriptor()
        path = getattr(self.descriptor_, "checkpoint", None)
        if path is None:
            raise ValueError(
                "descriptor: label_source other than 'kmeans' needs descriptor='learned' with a checkpoint"
            )
        _, payload, config = load_checkpoint(path)
        if "codebook" not in payload or "centers" not in payload:
            raise ValueError(f"descriptor_params: checkpoint {path} holds no trained codebook")
        cb = Codebook.from_state_dict(payload["codebook"])
        cb.cluster_centers_ = payload["centers"].detach().to(torch.float64).clone()
        self.codebook_ = cb
        emb = payload.get("word_embedding")
        if self.label_source == "embedding" and emb is None:
            raise ValueError(
                f"label_source: 'embedding' needs a checkpoint trained with label_mode='embedding' ({path})"
            )
        self.word_embedding_ = None if emb is None else emb.detach().to(torch.float64).clone()
        if self.word_temperature is not None:
            t = float(self.word_temperature)
            if not t > 0:
                raise ValueError(f"word_temperature: expected a positive number or None, got {self.word_temperature!r}")
        else:
            hist = config.get("history") or []
            t = float(hist[-1]["temperature"]) if hist else float(config.get("train", {}).get("temperature_end", 0.5))
        self.word_temperature_ = t
        return cb.predict(self._features(explorations))

    def _label_values(self, explorations, fitting: bool) -> torch.Tensor:
        """(N,) label + 1 (or its expectation), or (N, e) embedding coordinates, float64, unscaled."""
        self._check_source()
        if self.label_source == "kmeans":
            return super()._label_values(explorations, fitting)
        if fitting:
            self._fit_words(explorations)
        feats = self._features(explorations).to(torch.float64)
        if self.label_source == "trained":
            return self.codebook_.predict(feats).to(torch.float64) + 1.0
        p = self.codebook_.soft_assign(feats, temperature=self.word_temperature_)
        if self.label_source == "trained_soft":
            return p @ torch.arange(1, p.shape[1] + 1, dtype=torch.float64)
        return p @ cast(torch.Tensor, self.word_embedding_)  # label_source "trained_embedding" has one

    # -- persistence ------------------------------------------------------------------
    def _state(self):
        state = super()._state()
        if self.label_source != "kmeans":
            state["word_temperature"] = np.float64(self.word_temperature_)
            if self.word_embedding_ is not None:
                state["word_embedding"] = self.word_embedding_.cpu().numpy()
        return state

    def _set_state(self, arrays, meta):
        super()._set_state(arrays, meta)
        if self.label_source != "kmeans":
            self.word_temperature_ = float(arrays["word_temperature"])
            emb = arrays.get("word_embedding")
            self.word_embedding_ = None if emb is None else torch.as_tensor(np.asarray(emb), dtype=torch.float64)
