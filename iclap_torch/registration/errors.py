"""Normalisation of registration errors across reference models (paper Sec. III.C)."""

from __future__ import annotations

import torch

__all__ = ["normalize_errors"]


def normalize_errors(errors: torch.Tensor) -> torch.Tensor:
    """Normalise each row of (B, M) registration errors to unit sum of squares (paper Sec. III.C).

    Args:
        errors: (B, M) non-negative errors of B queries against M models
            (e.g. ``ICPResult.error``, mm^2 and label units^2); differentiable.

    Returns:
        (B, M) tensor, each row of unit Euclidean norm; a row of zeros (a
        perfect fit to every model) stays zero.

    Raises:
        ValueError: ``errors`` is not (B, M), or holds a negative, NaN or infinite entry (named).
    """
    if not isinstance(errors, torch.Tensor) or errors.ndim != 2:
        shape = tuple(errors.shape) if isinstance(errors, torch.Tensor) else type(errors).__name__
        raise ValueError(f"errors: expected a (B, M) tensor, got {shape}")
    bad = ~torch.isfinite(errors.detach()) | (errors.detach() < 0)
    if bool(bad.any()):
        b, m = (int(v) for v in torch.nonzero(bad)[0])
        raise ValueError(f"errors: expected finite errors >= 0, got {errors[b, m].item()!r} at (query {b}, model {m})")
    norm = torch.linalg.vector_norm(errors, dim=1, keepdim=True)
    return errors / torch.where(norm > 0, norm, torch.ones_like(norm))
