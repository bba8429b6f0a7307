"""Descriptor + codebook state shared by the tactile recognizers (iCLAP, BoW)."""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import torch

from .. import fit_cache
from ..codebook import Codebook
from ..features import DESCRIPTORS, Descriptor, describe, get_descriptor
from ..features.base import _LAZY_MODULES
from ..profiling import stage
from .base import DEFAULT_FULL_SCALE, check_integer

__all__ = ["TactileWordsMixin"]


class TactileWordsMixin:
    """Turns readings into word labels: descriptor -> standardised k-means codebook.

    Expects the estimator parameters ``descriptor``, ``descriptor_params``,
    ``k``, ``n_init``, ``standardize``, ``seed``, ``full_scale``.
    """

    # estimator parameters that the recognizer classes define (declared for the type checker)
    descriptor: Any
    descriptor_params: Any
    k: int
    n_init: int
    standardize: bool
    seed: int
    full_scale: Any

    #: touch counts and draws per held-out exploration of ``descriptor_params="auto"``
    _auto_touches = (1, 3, 5)
    _auto_draws = 3

    def _check_words_params(self) -> None:
        """ValueError naming the first invalid ``descriptor``, ``descriptor_params``, ``k`` or ``n_init``."""
        d = self.descriptor
        if isinstance(d, str):
            if d not in DESCRIPTORS and d not in _LAZY_MODULES:
                known = sorted(set(DESCRIPTORS) | set(_LAZY_MODULES))
                raise ValueError(f"descriptor: unknown descriptor {d!r}; known: {known}")
        elif not isinstance(d, Descriptor):
            raise ValueError(
                f"descriptor: expected a descriptor name (str) or a Descriptor instance, got {type(d).__name__} {d!r}"
            )
        p = self.descriptor_params
        if not (p is None or p == "auto" or isinstance(p, dict)):
            raise ValueError(f"descriptor_params: expected a dict, None or 'auto', got {p!r}")
        if not isinstance(d, str) and p:
            raise ValueError("descriptor_params: only allowed with a descriptor name, not a Descriptor instance")
        check_integer("k", self.k, 1)
        check_integer("n_init", self.n_init, 1)

    def _make_descriptor(self, params: dict | None = None):
        if params is None:
            params = getattr(self, "descriptor_params_", None)
        if params is None:
            if isinstance(self.descriptor_params, str):
                raise ValueError(f"descriptor_params: expected a dict, None or 'auto', got {self.descriptor_params!r}")
            params = self.descriptor_params
        params = dict(params or {})
        if isinstance(self.descriptor, str):
            return get_descriptor(self.descriptor, **params)
        if params:
            raise ValueError("descriptor_params: only allowed with a descriptor name, not a Descriptor instance")
        return get_descriptor(self.descriptor)

    def _resolve_descriptor_params(self, explorations) -> dict | None:
        """The descriptor parameters to fit with: the parameter, or chosen on the training data.

        ``descriptor_params="auto"`` (or a dict holding ``"auto"`` values,
        whose other entries are kept): every candidate of the descriptor
        class's ``auto_candidates(rows, cols)`` is scored by an inner
        leave-one-exploration-out on the training explorations only: for each
        held-out exploration index, a codebook of ``k`` words is fitted on the
        other indices' readings, and test sets of 1, 3, 5 readings (3 draws
        each) of the held-out explorations are recognised by their word
        histograms (BoW, the descriptor's tactile-only rate). The best mean
        rate wins (ties: the earlier candidate). Sets ``descriptor_params_``
        and ``descriptor_scores_`` ({json of the params: rate}).
        """
        p = self.descriptor_params
        auto_keys: list[str] = []
        base: dict = {}
        if isinstance(p, str):
            if p != "auto":
                raise ValueError(f"descriptor_params: expected a dict, None or 'auto', got {p!r}")
        elif isinstance(p, dict) and any(v == "auto" for v in p.values()):
            auto_keys = [k for k, v in p.items() if v == "auto"]
            base = {k: v for k, v in p.items() if v != "auto"}
        else:
            return None if p is None else dict(p)
        if not isinstance(self.descriptor, str):
            raise ValueError("descriptor_params: 'auto' needs a descriptor name, not a Descriptor instance")
        cls = type(get_descriptor(self.descriptor, **base))
        rows, cols = explorations[0].frames.shape[1:]
        cands = [dict(base, **c) for c in cls.auto_candidates(int(rows), int(cols))]
        if auto_keys:
            varied = sorted({k for c in cands for k in c if k not in base})
            unknown = [k for k in auto_keys if k not in varied]
            if unknown:  # used to fall back to the defaults silently (also for a misspelt name)
                raise ValueError(
                    f"descriptor_params: no 'auto' candidates for {unknown} of {self.descriptor} "
                    f"(its candidates vary {varied})"
                )
            cands = [c for c in cands if set(auto_keys) <= set(c) - set(base)] or [dict(base)]
        with stage("descriptor_params auto"):
            self.descriptor_scores_ = _score_descriptor_params(self, explorations, cands)
        best = max(range(len(cands)), key=lambda i: (self.descriptor_scores_[json.dumps(cands[i], sort_keys=True)], -i))
        return cands[best]

    def _full_scale(self):
        """Counts mapped to 1.0: fitted ``full_scale_`` (parameter or the data's sensor)."""
        fs = getattr(self, "full_scale_", None)
        if fs is None:
            fs = self.full_scale if self.full_scale is not None else DEFAULT_FULL_SCALE
        return fs

    def _features(self, explorations) -> torch.Tensor:
        """(sum T_i, D) descriptors of all readings, float32 on the CPU.

        Inside :func:`iclap_torch.fit_cache.shared_fits` (a leave-one-out evaluation) the features of a
        descriptor given by name are shared with every recognizer describing the same readings.
        """
        name = self.descriptor if isinstance(self.descriptor, str) else type(self.descriptor).__name__

        def compute() -> torch.Tensor:
            with stage(f"descriptors {name}"):
                feats = describe(self.descriptor_, explorations, full_scale=self._full_scale())
                return feats.detach().to(torch.float32)

        cache = fit_cache.active_cache()
        if (
            cache is None
            or not isinstance(self.descriptor, str)
            or not getattr(self.descriptor_, "deterministic", False)
        ):
            return compute()
        key = (
            "features",
            self.descriptor,
            fit_cache.params_key(getattr(self, "descriptor_params_", self.descriptor_params)),
            float(self._full_scale()),
            fit_cache.explorations_digest(explorations),
        )
        return cache.features(key, compute)

    def _fit_codebook(self, feats: torch.Tensor) -> Codebook:
        """The k-means codebook of ``feats`` (shared inside :func:`iclap_torch.fit_cache.shared_fits`)."""
        settings: dict[str, Any] = {
            "k": int(self.k),
            "seed": self.seed,
            "standardize": self.standardize,
            "n_init": self.n_init,
        }

        def fit() -> Codebook:
            with stage("k-means"):
                return Codebook(**settings).fit(feats)

        cache = fit_cache.active_cache()
        if cache is None:
            return fit()
        defaults = Codebook(**settings).get_params()
        key = ("codebook", fit_cache.tensor_digest(feats), fit_cache.params_key(defaults))
        return cache.codebook(key, fit)

    def _fit_words(self, explorations) -> torch.Tensor:
        """Fit descriptor + codebook on the training readings; returns their (N,) labels."""
        check_integer("k", self.k, 1)
        self.descriptor_params_ = self._resolve_descriptor_params(explorations)
        self.descriptor_ = self._make_descriptor()
        feats = self._features(explorations)
        self.codebook_ = self._fit_codebook(feats)
        return self.codebook_.predict(feats)

    def _words(self, explorations) -> torch.Tensor:
        """(sum T_i,) int64 word labels 0..k-1 of all readings."""
        return self.codebook_.predict(self._features(explorations))

    # persistence helpers (the codebook state is plain JSON, stored as bytes)
    def _codebook_state(self) -> dict[str, np.ndarray]:
        text = json.dumps(self.codebook_.state_dict())
        params = json.dumps(getattr(self, "descriptor_params_", None))
        return {
            "codebook_json": np.frombuffer(text.encode(), dtype=np.uint8),
            "descriptor_params_json": np.frombuffer(params.encode(), dtype=np.uint8),
        }

    def _restore_words(self, arrays: dict[str, np.ndarray]) -> None:
        if "descriptor_params_json" in arrays:
            self.descriptor_params_ = json.loads(arrays["descriptor_params_json"].tobytes().decode())
        self.descriptor_ = self._make_descriptor()
        self.codebook_ = Codebook.from_state_dict(json.loads(arrays["codebook_json"].tobytes().decode()))


def _score_descriptor_params(rec, explorations, candidates: list[dict]) -> dict[str, float]:
    """Inner leave-one-exploration-out BoW rate of each candidate (see ``_resolve_descriptor_params``)."""
    from .bow import histogram_distance, word_histograms

    exps = list(explorations)
    indices = sorted({e.index for e in exps})
    if len(indices) < 2:
        raise ValueError("descriptor_params: 'auto' needs training explorations with at least two different indices")
    lengths = np.array([len(e) for e in exps])
    starts = np.r_[0, np.cumsum(lengths)[:-1]]
    ids = np.array([e.object_id for e in exps])
    rng = np.random.default_rng(int(getattr(rec, "seed", 0)))
    # the same inner test sets for every candidate (paired comparison)
    folds = []
    for held in indices:
        train = np.array([e.index != held for e in exps])
        known = set(ids[train].tolist())
        classes = np.unique(ids[train])
        sets = []
        for i, e in enumerate(exps):
            if e.index != held or e.object_id not in known:
                continue
            for m in rec._auto_touches:
                for _ in range(rec._auto_draws if len(e) >= m else 0):
                    sets.append((i, starts[i] + rng.choice(len(e), m, replace=False)))
        if sets:
            folds.append((train, classes, sets))
    if not folds:
        raise ValueError("descriptor_params: 'auto' found no inner test sets")
    fs = rec._full_scale()
    scores = {}
    for cand in candidates:
        feats = describe(rec._make_descriptor(cand), exps, full_scale=fs).detach().to(torch.float32)
        correct = total = 0
        for train, classes, sets in folds:
            rows = torch.as_tensor(
                np.concatenate([np.arange(starts[i], starts[i] + lengths[i]) for i in np.flatnonzero(train)])
            )
            cb = Codebook(k=int(rec.k), seed=rec.seed, standardize=rec.standardize, n_init=rec.n_init).fit(feats[rows])
            words = cb.predict(feats)
            cls_of = np.searchsorted(classes, ids)
            grp = torch.as_tensor(np.repeat(cls_of[train], lengths[train]), dtype=torch.int64)
            ref = word_histograms(words[rows], grp, len(classes), int(rec.k))
            sel = torch.as_tensor(np.concatenate([s for _, s in sets]))
            tg = torch.as_tensor(np.repeat(np.arange(len(sets)), [len(s) for _, s in sets]), dtype=torch.int64)
            test = word_histograms(words[sel], tg, len(sets), int(rec.k))
            pred = classes[histogram_distance(test, ref, getattr(rec, "distance", "l2")).argmin(1).numpy()]
            correct += int(np.sum(pred == ids[[i for i, _ in sets]]))
            total += len(sets)
        scores[json.dumps(cand, sort_keys=True)] = correct / total
    return scores
