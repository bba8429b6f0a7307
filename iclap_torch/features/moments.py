"""Raw image moments (order <= 2) and Hu's seven invariants, batched.

Coordinates follow OpenCV's ``cv2.moments``: x = column index, y = row index
(pixel centres at integers) of the preprocessed image. Everything is
computed in float64 and cast to the descriptor's dtype at the end.
"""

from __future__ import annotations

import functools

import torch

from .base import Descriptor, register_descriptor

__all__ = ["RawMoments", "HuMoments", "raw_moments", "central_moments", "hu_moments"]


# (p, q) exponents of x^p y^q: order <= 2 in cv2.moments' order, then order 3
_ORDER2 = ((0, 0), (1, 0), (0, 1), (2, 0), (1, 1), (0, 2))
_ORDER3 = _ORDER2 + ((3, 0), (2, 1), (1, 2), (0, 3))


@functools.lru_cache(maxsize=32)
def _monomials(H: int, W: int, order: int) -> torch.Tensor:
    """(H * W, K) float64 basis x^p y^q at pixel (y, x), row-major pixels."""
    y, x = torch.meshgrid(torch.arange(H, dtype=torch.float64), torch.arange(W, dtype=torch.float64), indexing="ij")
    x, y = x.reshape(-1), y.reshape(-1)
    return torch.stack([x**p * y**q for p, q in (_ORDER2 if order == 2 else _ORDER3)], dim=1).contiguous()


def _moment_matmul(images: torch.Tensor, order: int) -> torch.Tensor:
    N, H, W = images.shape
    B = _monomials(H, W, order).to(device=images.device, dtype=images.dtype)
    return images.reshape(N, H * W) @ B


def raw_moments(images: torch.Tensor) -> torch.Tensor:
    """Raw moments of images, as ``cv2.moments``.

    Args:
        images: (N, H, W) float intensities.

    Returns:
        (N, 6) [m00, m10, m01, m20, m11, m02], m_pq = sum x^p y^q I(y, x)
        with x the column and y the row index (pixel units). One matmul of
        the flattened images with a cached (H * W, 6) monomial basis.
    """
    return _moment_matmul(images, 2)


def central_moments(images: torch.Tensor) -> tuple[torch.Tensor, dict[tuple[int, int], torch.Tensor]]:
    """Centroid and central moments mu_pq, 2 <= p + q <= 3.

    Args:
        images: (N, H, W) float intensities.

    Returns:
        m00 (N,), and {(p, q): (N,) mu_pq} about the intensity centroid. An
        all-zero image has centroid (0, 0), as in OpenCV, and mu_pq = 0.
        Computed as ``cv2.moments`` does: raw moments up to order 3 (one
        matmul with a cached monomial basis), then the closed-form binomial
        shift to the centroid.
    """
    m = _moment_matmul(images, 3)
    m00, m10, m01, m20, m11, m02, m30, m21, m12, m03 = m.unbind(1)
    safe = torch.where(m00 > 0, m00, torch.ones_like(m00))
    cx = torch.where(m00 > 0, m10 / safe, torch.zeros_like(m00))
    cy = torch.where(m00 > 0, m01 / safe, torch.zeros_like(m00))
    mu20 = m20 - m10 * cx
    mu11 = m11 - m10 * cy
    mu02 = m02 - m01 * cy
    mu = {
        (2, 0): mu20,
        (1, 1): mu11,
        (0, 2): mu02,
        (3, 0): m30 - cx * (3 * mu20 + cx * m10),
        (2, 1): m21 - cx * (2 * mu11 + cx * m01) - cy * mu20,
        (1, 2): m12 - cy * (2 * mu11 + cy * m10) - cx * mu02,
        (0, 3): m03 - cy * (3 * mu02 + cy * m01),
    }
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
    # empty images (m00 = 0) give zeros, and zero gradients: the masked branches never see 1 / 0 or sqrt'(0)
    ok = m00.abs() > torch.finfo(torch.float64).eps
    inv = torch.where(ok, 1.0 / torch.where(ok, m00, torch.ones_like(m00)), torch.zeros_like(m00))
    s2 = inv * inv
    s3 = s2 * torch.where(ok, torch.sqrt(torch.where(ok, inv.abs(), torch.ones_like(inv))), torch.zeros_like(inv))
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
    per_image = True
    batch_invariant = True  # per-image arithmetic only (tests/test_features.py checks batch sizes 1..all)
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
    per_image = True
    batch_invariant = True  # per-image arithmetic only (tests/test_features.py checks batch sizes 1..all)
    compute_dtype = torch.float64

    def __init__(
        self, log_scale: bool = False, upsample: float = 1, mode: str = "bicubic", dtype: torch.dtype = torch.float32
    ) -> None:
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
