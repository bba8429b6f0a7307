"""Raw image moments (order <= 2) and Hu's seven invariants, batched.

Coordinates follow OpenCV's ``cv2.moments``: x = column index, y = row index
(pixel centres at integers) of the preprocessed image. Everything is
computed in float64 and cast to the descriptor's dtype at the end.
"""

from __future__ import annotations

import torch

from .base import Descriptor, register_descriptor

__all__ = ["RawMoments", "HuMoments", "raw_moments", "central_moments", "hu_moments"]


def _grids(images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    H, W = images.shape[-2:]
    y = torch.arange(H, dtype=images.dtype, device=images.device)
    x = torch.arange(W, dtype=images.dtype, device=images.device)
    return y, x


def raw_moments(images: torch.Tensor) -> torch.Tensor:
    """Raw moments of images, as ``cv2.moments``.

    Args:
        images: (N, H, W) float intensities.

    Returns:
        (N, 6) [m00, m10, m01, m20, m11, m02], m_pq = sum x^p y^q I(y, x)
        with x the column and y the row index (pixel units).
    """
    y, x = _grids(images)
    row = images.sum(dim=2)  # (N, H): sum over x
    col = images.sum(dim=1)  # (N, W): sum over y
    m00 = row.sum(dim=1)
    m10 = col @ x
    m01 = row @ y
    m20 = col @ (x * x)
    m02 = row @ (y * y)
    m11 = torch.einsum("nhw,h,w->n", images, y, x)
    return torch.stack([m00, m10, m01, m20, m11, m02], dim=1)


def central_moments(images: torch.Tensor) -> tuple[torch.Tensor, dict[tuple[int, int], torch.Tensor]]:
    """Centroid and central moments mu_pq, 2 <= p + q <= 3.

    Args:
        images: (N, H, W) float intensities.

    Returns:
        m00 (N,), and {(p, q): (N,) mu_pq} about the intensity centroid. An
        all-zero image has centroid (0, 0), as in OpenCV, and mu_pq = 0.
    """
    y, x = _grids(images)
    m00 = images.sum(dim=(1, 2))
    safe = torch.where(m00 > 0, m00, torch.ones_like(m00))
    row = images.sum(dim=2)
    col = images.sum(dim=1)
    cx = torch.where(m00 > 0, (col @ x) / safe, torch.zeros_like(m00))
    cy = torch.where(m00 > 0, (row @ y) / safe, torch.zeros_like(m00))
    dx = x[None, :] - cx[:, None]  # (N, W)
    dy = y[None, :] - cy[:, None]  # (N, H)
    px = torch.stack([dx**p for p in range(4)], dim=1)  # (N, 4, W)
    py = torch.stack([dy**q for q in range(4)], dim=1)  # (N, 4, H)
    # M[n, q, p] = sum_hw dy^q I dx^p
    M = torch.einsum("nqh,nhw,npw->nqp", py, images, px)
    mu = {(p, q): M[:, q, p] for p in range(4) for q in range(4) if 2 <= p + q <= 3}
    return m00, mu


def hu_moments(images: torch.Tensor) -> torch.Tensor:
    """Hu's seven invariants of images, as ``cv2.HuMoments(cv2.moments(img))``.

    Args:
        images: (N, H, W) float intensities (float64 recommended).

    Returns:
        (N, 7) h1..h7 from the normalised central moments
        nu_pq = mu_pq / m00^((p + q) / 2 + 1); all zeros for an empty image.
    """
    m00, mu = central_moments(images)
    inv = torch.where(m00.abs() > torch.finfo(torch.float64).eps, 1.0 / m00, torch.zeros_like(m00))
    s2 = inv * inv
    s3 = s2 * torch.sqrt(inv.abs())
    n20, n11, n02 = mu[(2, 0)] * s2, mu[(1, 1)] * s2, mu[(0, 2)] * s2
    n30, n21, n12, n03 = mu[(3, 0)] * s3, mu[(2, 1)] * s3, mu[(1, 2)] * s3, mu[(0, 3)] * s3
    t0 = n30 + n12
    t1 = n21 + n03
    q0 = n20 - n02
    q1 = n30 - 3 * n12
    q2 = 3 * n21 - n03
    h1 = n20 + n02
    h2 = q0 * q0 + 4 * n11 * n11
    h3 = q1 * q1 + q2 * q2
    h4 = t0 * t0 + t1 * t1
    h5 = q1 * t0 * (t0 * t0 - 3 * t1 * t1) + q2 * t1 * (3 * t0 * t0 - t1 * t1)
    h6 = q0 * (t0 * t0 - t1 * t1) + 4 * n11 * t0 * t1
    h7 = q2 * t0 * (t0 * t0 - 3 * t1 * t1) - q1 * t1 * (3 * t0 * t0 - t1 * t1)
    return torch.stack([h1, h2, h3, h4, h5, h6, h7], dim=1)


class RawMoments(Descriptor):
    """Raw image moments up to order 2: [m00, m10, m01, m20, m11, m02] (D = 6).

    Equal to ``cv2.moments`` of the preprocessed image (pixel units of the
    upsampled image; not translation invariant: m10 and m01 grow by m00 * shift).

    Args:
        upsample, mode, dtype: see :class:`Descriptor` (default no upsampling).
    """

    name = "raw"
    compute_dtype = torch.float64

    def compute(self, images: torch.Tensor) -> torch.Tensor:
        return raw_moments(images.to(torch.float64))

    def output_dim(self, rows: int, cols: int) -> int:
        return 6


class HuMoments(Descriptor):
    """Hu's seven moment invariants (D = 7), as ``cv2.HuMoments``.

    Invariant to translation, scale, rotation (and, up to the sign of h7,
    reflection) of the preprocessed image.

    Args:
        log_scale: if True return -sign(h) * log10(max(|h|, 1e-30)), which is
            0 for h = 0 (sign-preserving log scaling); default False.
        upsample, mode, dtype: see :class:`Descriptor` (default no upsampling).
    """

    name = "hu"
    compute_dtype = torch.float64

    def __init__(self, log_scale: bool = False, upsample: float = 1, mode: str = "bicubic", dtype=torch.float32) -> None:
        super().__init__(upsample=upsample, mode=mode, dtype=dtype)
        if not isinstance(log_scale, bool):
            raise ValueError(f"log_scale: expected True or False, got {log_scale!r}")
        self.log_scale = log_scale

    def compute(self, images: torch.Tensor) -> torch.Tensor:
        h = hu_moments(images.to(torch.float64))
        if self.log_scale:
            h = -torch.sign(h) * torch.log10(torch.clamp(h.abs(), min=1e-30))
        return h

    def output_dim(self, rows: int, cols: int) -> int:
        return 7

    def extra_repr(self) -> str:
        return f"log_scale={self.log_scale}, " + super().extra_repr()


register_descriptor("raw", RawMoments)
register_descriptor("hu", HuMoments)
