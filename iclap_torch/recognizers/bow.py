"""Tactile-only Bag-of-Words baseline (Schneider et al. 2009; paper Sec. V.A)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from ..data import Exploration, TactileDataset
from ..features import Descriptor
from ._tactile import TactileWordsMixin
from .base import RecognizerBase, check_explorations

__all__ = ["BoWRecognizer", "word_histograms", "histogram_distance"]

_DISTANCES = ("l2", "chi2", "intersection")


def _count(value, name: str, minimum: int) -> int:
    """An integer (Python, NumPy or 0-d torch integer; not a bool) >= minimum."""
    if isinstance(value, torch.Tensor) and value.ndim == 0 and not value.dtype.is_floating_point:
        value = value.item()
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{name}: expected an integer >= {minimum}, got {type(value).__name__} {value!r}")
    if value < minimum:
        raise ValueError(f"{name}: expected an integer >= {minimum}, got {value}")
    return int(value)


def _labels(value, name: str, what: str) -> torch.Tensor:
    """A 1-D integer tensor (any integer dtype) as int64 (TypeError / ValueError naming ``name``)."""
    if not isinstance(value, torch.Tensor):
        raise TypeError(f"{name}: expected a 1-D torch.Tensor of int64 {what}, got {type(value).__name__}")
    if value.dtype == torch.bool or value.dtype.is_floating_point or value.dtype.is_complex:
        raise TypeError(f"{name}: expected integer {what}, got dtype {value.dtype}")
    if value.ndim != 1:
        raise ValueError(f"{name}: expected a 1-D tensor (N,), got shape {tuple(value.shape)}")
    return value.to(torch.int64)


def word_histograms(words: torch.Tensor, groups: torch.Tensor, num_groups: int, k: int) -> torch.Tensor:
    """Normalised word histograms per group.

    Args:
        words: (N,) integer tensor of word labels in 0..k-1.
        groups: (N,) integer tensor, the group (test set or object) index of each
            word, 0..num_groups-1; on the device of ``words``.
        num_groups: G >= 0.
        k: dictionary size, >= 1.

    Returns:
        (G, k) float64 histograms on the device of ``words``, each summing to 1
        (an empty group stays all zero).

    Raises:
        TypeError: ``words`` / ``groups`` not integer tensors, ``num_groups`` /
            ``k`` not integers (the message names the argument).
        ValueError: shapes that are not (N,) and (N,), a word outside 0..k-1, a
            group outside 0..num_groups-1, ``num_groups`` < 0 or ``k`` < 1.
    """
    words = _labels(words, "words", "word labels")
    groups = _labels(groups, "groups", "group indices")
    num_groups = _count(num_groups, "num_groups", 0)
    k = _count(k, "k", 1)
    if groups.shape != words.shape:
        raise ValueError(f"groups: expected one group per word, shape {tuple(words.shape)}, got {tuple(groups.shape)}")
    if groups.device != words.device:
        raise ValueError(f"groups: on {groups.device}, words on {words.device} (expected one device)")
    if len(words):
        lo, hi = int(words.min()), int(words.max())
        if lo < 0 or hi >= k:
            raise ValueError(f"words: expected word labels in 0..{k - 1} (k = {k}), got values in {lo}..{hi}")
        lo, hi = int(groups.min()), int(groups.max())
        if lo < 0 or hi >= num_groups:
            raise ValueError(
                f"groups: expected group indices in 0..{num_groups - 1} (num_groups = {num_groups}), "
                f"got values in {lo}..{hi}"
            )
    h = torch.zeros(num_groups * k, dtype=torch.float64, device=words.device)
    h.index_add_(0, groups * k + words, torch.ones_like(words, dtype=torch.float64))
    h = h.reshape(num_groups, k)
    total = h.sum(1, keepdim=True)
    return h / torch.where(total > 0, total, torch.ones_like(total))


def histogram_distance(a: torch.Tensor, b: torch.Tensor, distance: str = "l2") -> torch.Tensor:
    """Pairwise dissimilarity of histograms, (B, k) x (M, k) -> (B, M); lower is closer.

    ``"l2"``: Euclidean distance; ``"chi2"``: sum (a - b)^2 / (a + b) (0/0 = 0);
    ``"intersection"``: 1 - sum min(a, b) (0 for identical normalised histograms).

    Args:
        a: (B, k) floating tensor of word frequencies (finite, >= 0).
        b: (M, k) floating tensor of the same dtype, device and k.
        distance: ``"l2"``, ``"chi2"`` or ``"intersection"``.

    Raises:
        TypeError: ``a`` or ``b`` is no floating torch tensor, or their dtypes differ.
        ValueError: naming ``a``, ``b`` or ``distance``: a shape other than
            2-D, different k, another device, NaN, infinite or negative entries.
    """
    if distance not in _DISTANCES:
        raise ValueError(f"distance: expected one of {_DISTANCES}, got {distance!r}")
    for name, h in (("a", a), ("b", b)):
        if not isinstance(h, torch.Tensor):
            raise TypeError(f"{name}: expected a torch.Tensor of histograms, got {type(h).__name__}")
        if not h.is_floating_point():
            raise TypeError(f"{name}: expected a floating-point tensor of word frequencies, got dtype {h.dtype}")
        if h.ndim != 2:
            raise ValueError(f"{name}: expected shape ({'B' if name == 'a' else 'M'}, k), got {tuple(h.shape)}")
        if h.numel():
            mn, mx = torch.stack(torch.aminmax(h.detach())).tolist()  # one pass, one synchronisation
            if not (-float("inf") < mn and mx < float("inf")):  # NaN fails too
                raise ValueError(f"{name}: contains NaN or infinite values")
            if mn < 0:
                raise ValueError(f"{name}: histograms must be >= 0, found {mn}")
    if a.shape[1] != b.shape[1]:
        raise ValueError(f"b: histograms of k = {b.shape[1]} words, a has k = {a.shape[1]}")
    if a.dtype != b.dtype:
        raise TypeError(f"b: dtype {b.dtype} differs from a's {a.dtype}")
    if a.device != b.device:
        raise ValueError(f"b: on {b.device}, a on {a.device} (expected one device)")
    if distance == "l2":
        return torch.cdist(a, b)
    diff = a[:, None, :] - b[None, :, :]
    if distance == "chi2":
        s = a[:, None, :] + b[None, :, :]
        return torch.where(s > 0, diff**2 / torch.where(s > 0, s, torch.ones_like(s)), torch.zeros_like(s)).sum(-1)
    if distance == "intersection":
        return 1.0 - torch.minimum(a[:, None, :], b[None, :, :]).sum(-1)
    raise ValueError(f"distance: expected one of {_DISTANCES}, got {distance!r}")


class BoWRecognizer(TactileWordsMixin, RecognizerBase):
    """Bag-of-Words on tactile words: test histogram vs each object's training histogram.

    Args:
        descriptor, descriptor_params, k, n_init, standardize, seed, full_scale:
            as for :class:`~iclap_torch.recognizers.ICLAPRecognizer` (``full_scale``
            None: the training explorations' sensor's; ``descriptor_params="auto"``
            as there).
        distance: ``"l2"`` (default), ``"chi2"`` or ``"intersection"`` between
            normalised histograms.
        temperature: softmax temperature of ``predict_proba`` (distance units),
            or ``"auto"`` (calibrated on the training data, see
            :class:`~iclap_torch.recognizers.ICPRecognizer`).
    """

    def __init__(
        self,
        descriptor: str | Descriptor = "zernike",
        descriptor_params: dict | None = None,
        k: int = 50,
        distance: str = "l2",
        temperature: float | str = 0.05,
        n_init: int = 4,
        standardize: bool = True,
        seed: int = 0,
        full_scale: int | None = None,
    ) -> None:
        self._keep_params(locals())

    def fit(self, explorations: Sequence[Exploration] | TactileDataset, y: object = None) -> BoWRecognizer:
        """Fit the codebook on the training readings and one histogram per object."""
        exps = check_explorations(explorations, "explorations")
        self._check_params()
        self._record_input(exps)
        words = self._fit_words(exps)
        ids = np.array([e.object_id for e in exps])
        self.classes_ = np.unique(ids)
        cls_index = np.searchsorted(self.classes_, ids)
        groups = torch.as_tensor(np.repeat(cls_index, [len(e) for e in exps]), dtype=torch.int64)
        self.histograms_ = word_histograms(words, groups, len(self.classes_), int(self.k))
        self._remember_names(explorations)
        self.temperature_ = self._fit_temperature(exps)
        return self

    def _check_params(self) -> None:
        """ValueError naming the first invalid parameter (descriptor, k, distance, temperature, ...)."""
        self._check_words_params()
        if not isinstance(self.distance, str) or self.distance not in _DISTANCES:
            raise ValueError(f"distance: expected one of {_DISTANCES}, got {self.distance!r}")
        super()._check_params()

    def _check_state(self) -> None:
        """ValueError naming the first fitted attribute inconsistent with the classes or ``k``."""
        super()._check_state()
        h = self.histograms_
        shape = (len(self.classes_), int(self.k))
        if h.ndim != 2 or h.shape[0] != shape[0]:
            raise ValueError(
                f"classes: {shape[0]} object ids, but histograms holds {tuple(h.shape)} (one histogram per class)"
            )
        if tuple(h.shape) != shape:
            raise ValueError(f"histograms: expected shape (n_classes, k) = {shape}, got {tuple(h.shape)}")
        if not bool(torch.isfinite(h).all()) or bool((h < 0).any()):
            raise ValueError("histograms: expected finite non-negative word frequencies")
        n_words = int(self.codebook_.cluster_centers_.shape[0])
        if n_words != shape[1]:
            raise ValueError(f"codebook: holds {n_words} words, params.k is {shape[1]}")

    def test_histograms(self, test_sets: Sequence[Exploration]) -> torch.Tensor:
        """(B, k) normalised word histograms of the test sets."""
        tests = self._check_tests(test_sets, "test_sets")
        words = self._words(tests)
        groups = torch.as_tensor(np.repeat(np.arange(len(tests)), [len(e) for e in tests]), dtype=torch.int64)
        return word_histograms(words, groups, len(tests), int(self.k))

    def distances(self, test_sets: Sequence[Exploration]) -> np.ndarray:
        """Histogram distances (B, n_classes); lower is better."""
        return histogram_distance(self.test_histograms(test_sets), self.histograms_, self.distance).numpy()

    def decision_function(self, test_sets: Sequence[Exploration]) -> np.ndarray:
        """Minus the histogram distances, (B, n_classes): higher is better."""
        return -self.distances(test_sets)

    def _state(self):
        return {"histograms": self.histograms_.numpy(), **self._codebook_state()}

    def _set_state(self, arrays, meta):
        self.histograms_ = torch.as_tensor(arrays["histograms"], dtype=torch.float64)
        self._restore_words(arrays)
