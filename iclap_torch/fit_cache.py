"""Sharing of descriptor features and k-means codebooks between recognizers of one evaluation.

In the paper's study several methods of a fold use the same descriptor on the
same readings (BoW, iCLAP, iCLAP-ordered and iCLAP-PCA with Tactile-SIFT, for
instance): each would extract the same descriptors and fit the same k-means
codebook. Inside :func:`shared_fits` (which
:func:`~iclap_torch.evaluation.leave_one_out` opens), the recognizers look
these up instead of recomputing them:

* **features**: keyed by (descriptor name, its resolved parameters, full
  scale, a BLAKE2b digest of the frames and baselines of exactly the list of
  explorations described). The cached tensor is the result of the very same
  ``describe`` call, so results are bit-identical to recomputing.
* **codebooks**: keyed by (digest of the feature tensor, k, seed,
  standardize, n_init, max_iter, tol): k-means with a fixed ``random_state``
  is deterministic, so the cached fit equals a fresh one. Each lookup returns
  a deep copy, so a recognizer that changes its codebook changes no other.

Descriptors must be deterministic functions of (name, parameters, frames),
which the registered ones are. Outside :func:`shared_fits` nothing is cached.
The cache lives as long as the ``with`` block; ``max_mb`` bounds the feature
memory (least recently used entries are dropped first).
"""

from __future__ import annotations

import copy
import hashlib
import json
from collections import OrderedDict
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any

import numpy as np
import torch

__all__ = ["FitCache", "shared_fits", "active_cache", "explorations_digest", "tensor_digest"]

_active: list[FitCache] = []


def explorations_digest(explorations: Sequence) -> str:
    """Hex BLAKE2b digest of the frames (shape, dtype, values) and baselines of a list of explorations, in order.

    The values go in as they come; the shapes and dtypes (which fix where each array's bytes end, so the
    digest stays unambiguous) go in once at the end, packed, as formatting them per exploration cost more
    than hashing the values of a fold's thousands of small test sets.
    """
    h = hashlib.blake2b(digest_size=16)
    dims: list[int] = []
    dtypes: list[str] = []
    for e in explorations:
        f = e.frames if e.frames.flags.c_contiguous else np.ascontiguousarray(e.frames)
        dims.append(f.ndim)
        dims.extend(f.shape)
        dtypes.append(f.dtype.str)
        h.update(f.data)
        if e.baseline is None:
            dims.append(-1)
        else:
            b = e.baseline if e.baseline.flags.c_contiguous else np.ascontiguousarray(e.baseline)
            dims.append(b.ndim)
            dims.extend(b.shape)
            dtypes.append(b.dtype.str)
            h.update(b.data)
    h.update(np.asarray(dims, dtype=np.int64).tobytes())
    h.update(",".join(dtypes).encode())
    return h.hexdigest()


def tensor_digest(t: torch.Tensor) -> str:
    """Hex BLAKE2b digest of a tensor's shape, dtype and values."""
    a = t.detach().cpu().contiguous()
    h = hashlib.blake2b(digest_size=16)
    h.update(f"{tuple(a.shape)}{a.dtype}".encode())
    h.update(a.view(torch.uint8).numpy().tobytes() if a.numel() else b"")
    return h.hexdigest()


class FitCache:
    """Features and codebooks shared inside one :func:`shared_fits` block (see the module docstring).

    Attributes:
        hits, misses: lookups answered from / added to the cache, per kind ("features", "codebook").
    """

    def __init__(self, max_mb: float = 1024.0) -> None:
        if not (isinstance(max_mb, (int, float)) and max_mb > 0):
            raise ValueError(f"max_mb: expected a positive number, got {max_mb!r}")
        self.max_bytes = int(max_mb * 2**20)
        self._features: OrderedDict[tuple, torch.Tensor] = OrderedDict()
        self._codebooks: dict[tuple, Any] = {}
        self._bytes = 0
        self.hits = {"features": 0, "codebook": 0}
        self.misses = {"features": 0, "codebook": 0}

    def features(self, key: tuple, compute: Callable[[], torch.Tensor]) -> torch.Tensor:
        """The tensor cached under ``key``, or ``compute()`` stored under it; a copy either way."""
        hit = self._features.get(key)
        if hit is not None:
            self._features.move_to_end(key)
            self.hits["features"] += 1
            return hit.clone()
        value = compute()
        self.misses["features"] += 1
        size = value.element_size() * value.numel()
        if size <= self.max_bytes:
            self._features[key] = value.detach().clone()
            self._bytes += size
            while self._bytes > self.max_bytes:
                _, old = self._features.popitem(last=False)
                self._bytes -= old.element_size() * old.numel()
        return value

    def codebook(self, key: tuple, fit: Callable[[], Any]) -> Any:
        """A deep copy of the codebook fitted under ``key`` (``fit()`` on a miss)."""
        hit = self._codebooks.get(key)
        if hit is not None:
            self.hits["codebook"] += 1
            return copy.deepcopy(hit)
        value = fit()
        self.misses["codebook"] += 1
        self._codebooks[key] = copy.deepcopy(value)
        return value

    def clear(self) -> None:
        """Drop every cached entry (the hit and miss counts stay)."""
        self._features.clear()
        self._codebooks.clear()
        self._bytes = 0

    def summary(self) -> str:
        return ", ".join(f"{k}: {self.hits[k]} hits / {self.misses[k]} computed" for k in self.hits)


def active_cache() -> FitCache | None:
    """The innermost active :class:`FitCache`, or None outside :func:`shared_fits`."""
    return _active[-1] if _active else None


@contextmanager
def shared_fits(cache: FitCache | None = None, enabled: bool = True) -> Iterator[FitCache | None]:
    """Share features and codebooks between the recognizers fitted and used inside the block.

    Args:
        cache: a :class:`FitCache` to use (e.g. to keep it across blocks); default a fresh one.
        enabled: False runs the block without a cache (yields None), e.g. to time the difference.
    """
    if not enabled:
        yield None
        return
    cache = FitCache() if cache is None else cache
    if not isinstance(cache, FitCache):
        raise ValueError(f"cache: expected a FitCache or None, got {type(cache).__name__}")
    _active.append(cache)
    try:
        yield cache
    finally:
        _active.remove(cache)


def params_key(params: Any) -> str:
    """A canonical string of descriptor parameters (JSON, sorted keys; repr for what JSON cannot hold)."""
    return json.dumps(params, sort_keys=True, default=repr)
