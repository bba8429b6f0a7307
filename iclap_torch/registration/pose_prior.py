"""A prior on the registered pose: how far a fitted transform moves the reference model.

The explorations of a rig share one world frame (the arm's), and an object put
back on its spot between explorations moves by a few millimetres and degrees
(the simulator's placement model: ``pose_jitter_mm``, ``pose_jitter_deg``,
``placement_tilt_deg``). ICP is free to move a wrong model anywhere, so a
wrong model that fits a few touches well after a large move scores as well as
the true one. A pose prior charges for the move.

The move of a transform ``x -> R x + t`` is measured on the reference cloud
itself: the RMS displacement of its points,

    d^2 = mean_p |R x_p + t - x_p|^2 = |(R - I) c + t|^2 + tr((R - I) S (R - I)^T)

with ``c`` the cloud's centroid and ``S`` its covariance (population, about
``c``), so it needs only the cloud's moments and is independent of where the
world frame's origin is (a rotation about a far origin is a large move, about
the object's centre a small one). It is the same number for the transform and
its inverse, so it does not matter that ICP moves the test points onto the
model rather than the model onto them.

The penalised error of a test set of ``n`` readings is

    error + d^2 / (n * s^2)

the registration error (mean squared distance per reading, mm^2) plus the
prior's cost spread over the readings: up to a constant, the negative
log-likelihood per reading of residuals of unit variance (1 mm^2) and a
Gaussian prior of standard deviation ``s`` (mm) on the displacement. With few
readings the prior weighs most; with many the fit dominates.
"""

from __future__ import annotations

import torch

__all__ = ["cloud_moments", "reference_displacement", "pose_penalized_errors"]


def cloud_moments(clouds: torch.Tensor, lengths: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Centroid and covariance of each of M padded clouds (float64).

    Args:
        clouds: (M, P, D) points (mm; label units past x, y, z), padded past ``lengths``.
        lengths: (M,) valid points per cloud, each >= 1.

    Returns:
        centroid (M, D) and covariance (M, D, D) about it (population: divided by the length).
    """
    if not isinstance(clouds, torch.Tensor) or clouds.ndim != 3:
        raise ValueError(f"clouds: expected an (M, P, D) tensor, got {getattr(clouds, 'shape', type(clouds))}")
    lengths = torch.as_tensor(lengths, dtype=torch.int64, device=clouds.device)
    if lengths.shape != clouds.shape[:1]:
        raise ValueError(f"lengths: expected shape ({clouds.shape[0]},), got {tuple(lengths.shape)}")
    if bool((lengths < 1).any()) or bool((lengths > clouds.shape[1]).any()):
        raise ValueError(f"lengths: expected values in 1..{clouds.shape[1]}, got {lengths.tolist()}")
    x = clouds.to(torch.float64)
    mask = (torch.arange(x.shape[1], device=x.device)[None, :] < lengths[:, None]).to(x.dtype)[..., None]
    x = torch.where(mask > 0, x, torch.zeros_like(x))  # padding may be NaN
    n = lengths.to(x.dtype)[:, None]
    centroid = (x * mask).sum(1) / n
    dev = (x - centroid[:, None, :]) * mask
    covariance = dev.transpose(1, 2) @ dev / n[..., None]
    return centroid, covariance


def reference_displacement(
    rotation: torch.Tensor, translation: torch.Tensor, centroid: torch.Tensor, covariance: torch.Tensor
) -> torch.Tensor:
    """RMS displacement of each reference cloud's points under each fitted transform (see the module).

    Args:
        rotation: (B, M, D, D) ``R`` of B test sets against M models (``ICPResult.rotation``).
        translation: (B, M, D) ``t`` (mm).
        centroid: (M, D) and covariance: (M, D, D) of the reference clouds (:func:`cloud_moments`).

    Returns:
        (B, M) float64 displacement d >= 0 (mm; with ``transform="paper"`` label units take part,
        since its rotation mixes the label axis in). Differentiable in ``rotation`` and ``translation``.
    """
    if rotation.ndim != 4 or rotation.shape[-1] != rotation.shape[-2]:
        raise ValueError(f"rotation: expected (B, M, D, D), got {tuple(rotation.shape)}")
    B, M, D, _ = rotation.shape
    if translation.shape != (B, M, D):
        raise ValueError(f"translation: expected {(B, M, D)}, got {tuple(translation.shape)}")
    if centroid.shape != (M, D) or covariance.shape != (M, D, D):
        raise ValueError(
            f"centroid, covariance: expected {(M, D)} and {(M, D, D)}, got "
            f"{tuple(centroid.shape)} and {tuple(covariance.shape)}"
        )
    A = rotation.to(torch.float64) - torch.eye(D, dtype=torch.float64, device=rotation.device)
    c = centroid.to(device=rotation.device, dtype=torch.float64)
    S = covariance.to(device=rotation.device, dtype=torch.float64)
    moved = (A @ c[None, :, :, None])[..., 0] + translation.to(torch.float64)  # (B, M, D)
    spread = torch.einsum("bmij,mjk,bmik->bm", A, S, A)  # tr(A S A^T)
    return torch.sqrt((moved * moved).sum(-1) + spread.clamp_min(0.0))


def pose_penalized_errors(
    error: torch.Tensor, sizes: torch.Tensor, displacement: torch.Tensor, scale_mm: float | None
) -> torch.Tensor:
    """Registration errors plus the pose prior's cost per reading, ``error + d^2 / (n s^2)``.

    Args:
        error: (B, M) mean squared distance per reading (``ICPResult.error``, mm^2).
        sizes: (B,) readings n per test set (>= 1).
        displacement: (B, M) d of :func:`reference_displacement` (mm).
        scale_mm: s, the prior's standard deviation in mm (> 0), or None: no prior (``error`` unchanged).

    Returns:
        (B, M) float64 penalised errors (lower is better).
    """
    error = error.to(torch.float64)
    if scale_mm is None:
        return error
    s = float(scale_mm)
    if not s > 0:
        raise ValueError(f"scale_mm: expected a positive number of mm or None, got {scale_mm!r}")
    n = torch.as_tensor(sizes, dtype=torch.float64, device=error.device).reshape(-1, 1)
    if n.shape[0] != error.shape[0] or bool((n < 1).any()):
        raise ValueError(f"sizes: expected {error.shape[0]} values >= 1, got {n.flatten().tolist()}")
    if displacement.shape != error.shape:
        raise ValueError(f"displacement: expected {tuple(error.shape)}, got {tuple(displacement.shape)}")
    return error + displacement.to(torch.float64) ** 2 / (n * s * s)
