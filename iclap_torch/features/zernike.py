"""Zernike moment magnitudes |Z_nl|, batched; equal to mahotas' definition.

For an image I (N, H, W) with intensity centroid (cy, cx) and a disc of
radius r pixels around it, pixel (y, x) has rho = |(x - cx, y - cy)| / r and
angle theta = atan2(y - cy, x - cx) (x = column, y = row). With weights
w = I / sum(I over the pixels with rho <= 1 and I > 0),

    Z_nl = (n + 1) / pi * sum_{rho <= 1} w * R_nl(rho) * exp(-i l theta),
    R_nl(rho) = sum_{m=0}^{(n-l)/2} (-1)^m (n-m)! / (m! ((n+l)/2-m)! ((n-l)/2-m)!) rho^(n-2m),

for 0 <= l <= n <= degree, n - l even, in the order of
``mahotas.features.zernike_moments`` (n ascending, then l ascending). The
magnitudes are invariant to rotations about the centroid (exactly for 90
degree rotations and flips, approximately for others, up to resampling) and,
because the disc follows the centroid, to translations; they are invariant
to the intensity scale through the normalisation of w.

Implementation: R_nl(rho) e^{i l theta} is a polynomial of degree n in the
normalised offsets (X, Y) = (x - cx, y - cy) / r, so every Z_nl is a fixed
linear combination of the masked, normalised central moments
sum w X^a Y^b (a + b <= degree), which are separable sums over rows and
columns: no per-pixel trigonometry and no (N, H*W, K) intermediates.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import torch

from .base import Descriptor, positive_number, register_descriptor

__all__ = ["ZernikeMoments", "zernike_moments", "zernike_indices"]


MAX_DEGREE = 30
"""Largest ``degree`` of :class:`ZernikeMoments` and :func:`zernike_moments`. The geometric-moment expansion
cancels more digits as the order grows: against mahotas (float64, 14 x 6 images, radius 7) the largest error is
9e-15 at degree 8, 7e-11 at 20, 5e-8 at 28, 1e-6 at 32, 4e-3 at 40 and 1.3 at 48 (values of order 0.4), and
degree 200 had not finished after 20 s."""


def zernike_indices(degree: int) -> list[tuple[int, int]]:
    """(n, l) pairs with 0 <= l <= n <= degree and n - l even, in output order."""
    return [(n, l) for n in range(degree + 1) for l in range(n + 1) if (n - l) % 2 == 0]


def zernike_moments(
    images: torch.Tensor, radius: float, degree: int = 8, centroid: torch.Tensor | None = None
) -> torch.Tensor:
    """|Z_nl| of a batch of images (see the module docstring).

    Args:
        images: (N, H, W) float intensities >= 0.
        radius: disc radius in pixels, > 0.
        degree: largest n, 0..MAX_DEGREE.
        centroid: (N, 2) disc centres as (row, col) pixels; default the
            intensity centroid of each image.

    Returns:
        (N, len(zernike_indices(degree))) magnitudes, in the dtype of
        ``images``; all zeros for an image with no intensity inside its disc.
    """
    if not isinstance(images, torch.Tensor) or images.ndim != 3 or not images.is_floating_point():
        got = tuple(images.shape) if isinstance(images, torch.Tensor) else type(images).__name__
        raise ValueError(f"images: expected an (N, H, W) floating point tensor, got {got}")
    if min(images.shape[1:]) < 1:
        raise ValueError(f"images: expected H, W >= 1, got shape {tuple(images.shape)}")
    if isinstance(radius, bool) or not isinstance(radius, (int, float)) or not 0 < radius < math.inf:
        raise ValueError(f"radius: expected a positive finite number of pixels, got {radius!r}")
    if isinstance(degree, bool) or not isinstance(degree, int) or not 0 <= degree <= MAX_DEGREE:
        raise ValueError(f"degree: expected an integer in 0..{MAX_DEGREE}, got {degree!r}")
    if centroid is not None and (not isinstance(centroid, torch.Tensor) or centroid.shape != (images.shape[0], 2)):
        got = tuple(centroid.shape) if isinstance(centroid, torch.Tensor) else type(centroid).__name__
        raise ValueError(f"centroid: expected ({images.shape[0]}, 2) (row, col) pixels, got {got}")
    H, W = images.shape[-2:]
    dt = images.dtype
    dev = images.device
    y = torch.arange(H, dtype=dt, device=dev)
    x = torch.arange(W, dtype=dt, device=dev)
    if centroid is None:
        m00 = images.sum(dim=(1, 2))
        safe = torch.where(m00 > 0, m00, torch.ones_like(m00))
        cy = (images.sum(dim=2) @ y) / safe
        cx = (images.sum(dim=1) @ x) / safe
    else:
        cy, cx = centroid[:, 0].to(dt), centroid[:, 1].to(dt)
    Yn = (y[None, :] - cy[:, None]) / radius  # (N, H)
    Xn = (x[None, :] - cx[:, None]) / radius  # (N, W)
    inside = (torch.sqrt(Yn[:, :, None] ** 2 + Xn[:, None, :] ** 2) <= 1.0) & (images > 0)  # as mahotas
    w = torch.where(inside, images, torch.zeros_like(images))
    total = w.sum(dim=(1, 2))
    w = w / torch.where(total > 0, total, torch.ones_like(total))[:, None, None]
    # mu[n, a, b] = sum w X^a Y^b (separable power tables, a + b <= degree)
    px = torch.stack([Xn**a for a in range(degree + 1)], dim=1)  # (N, A, W)
    py = torch.stack([Yn**b for b in range(degree + 1)], dim=1)  # (N, B, H)
    mu = torch.einsum("nbh,nhw,naw->nab", py, w, px)
    re_c, im_c = _polynomial_table(degree)
    re = torch.einsum("kab,nab->nk", torch.as_tensor(re_c, dtype=dt, device=dev), mu)
    im = torch.einsum("kab,nab->nk", torch.as_tensor(im_c, dtype=dt, device=dev), mu)
    scale = torch.as_tensor([(n + 1) / math.pi for n, _ in zernike_indices(degree)], dtype=dt, device=dev)
    r2 = re * re + im * im
    # safe sqrt: |Z| = 0 (e.g. Z_11 about the centroid) keeps a zero gradient
    return scale * torch.where(r2 > 0, torch.sqrt(torch.where(r2 > 0, r2, torch.ones_like(r2))), torch.zeros_like(r2))


@functools.lru_cache(maxsize=16)
def _polynomial_table(degree: int) -> tuple[np.ndarray, np.ndarray]:
    """Real and imaginary coefficients T[k, a, b] of R_nl(rho) e^{i l theta} in X^a Y^b.

    R_nl(rho) e^{i l theta} = sum_m c_m z^l |z|^(n - l - 2m) with z = X + iY,
    and |z|^2 = X^2 + Y^2, so each (n, l) is a polynomial of degree n in (X, Y).
    """
    K = len(zernike_indices(degree))
    T = np.zeros((K, degree + 1, degree + 1), np.complex128)
    for k, (n, l) in enumerate(zernike_indices(degree)):
        zl = np.zeros((degree + 1, degree + 1), np.complex128)  # (X + iY)^l
        for a in range(l + 1):
            zl[a, l - a] = math.comb(l, a) * (1j) ** (l - a)
        for m in range((n - l) // 2 + 1):
            coef = (
                (-1) ** m
                * math.factorial(n - m)
                / (math.factorial(m) * math.factorial((n + l) // 2 - m) * math.factorial((n - l) // 2 - m))
            )
            j = (n - l) // 2 - m  # power of (X^2 + Y^2)
            for t in range(j + 1):
                c = coef * math.comb(j, t)
                for a in range(l + 1):
                    if zl[a, l - a] != 0:
                        T[k, a + 2 * t, l - a + 2 * (j - t)] += c * zl[a, l - a]
    return T.real.copy(), T.imag.copy()


class ZernikeMoments(Descriptor):
    """Zernike moment magnitudes |Z_nl|, n <= degree (D = 25 for degree 8).

    Centred on the intensity centroid of the preprocessed image, over a disc
    of ``radius`` pixels of the upsampled image. Equal to
    ``mahotas.features.zernike_moments(img, radius, degree, cm=centroid)``.

    Sensor rule (parameters left at None; WTS 0614-34A values in brackets):

    * upsample = max(1, round(12 / min(rows, cols))): the short side gets
      about 12 px [2: 14 x 6 -> 28 x 12; 1 for 28 x 50 and 16 x 16];
    * radius = radius_scale * max(H, W) of the upsampled image,
      radius_scale 0.5 by default: half the long side, so a contact at the
      pad centre fits [14 px].

    Args:
        degree: largest order n (default 8; at most :data:`MAX_DEGREE`).
        radius: disc radius in upsampled pixels, or None (the rule above).
        radius_scale: radius as a fraction of the upsampled long side when
            ``radius`` is None (default 0.5); ``descriptor_params="auto"``
            chooses it from :meth:`auto_candidates` on the training folds.
        upsample: preprocessing upsampling factor, or None (the rule above).
        mode, dtype: see :class:`Descriptor`.
    """

    name = "zernike"
    per_image = True
    batch_invariant = True  # per-image arithmetic only (tests/test_features.py checks batch sizes 1..all)
    compute_dtype = torch.float64

    def __init__(
        self,
        degree: int = 8,
        radius: float | None = None,
        upsample: float | None = None,
        mode: str = "bicubic",
        dtype: torch.dtype = torch.float32,
        radius_scale: float = 0.5,
    ) -> None:
        super().__init__(upsample=upsample, mode=mode, dtype=dtype)
        if isinstance(degree, bool) or not isinstance(degree, int) or not 0 <= degree <= MAX_DEGREE:
            raise ValueError(
                f"degree: expected an integer in 0..{MAX_DEGREE} (the moment expansion loses accuracy above), "
                f"got {degree!r}"
            )
        if radius is not None:
            positive_number("radius", radius, "a positive number of pixels or None")
        positive_number("radius_scale", radius_scale, "a positive fraction of the long side")
        self.degree = degree
        self.radius = radius
        self.radius_scale = float(radius_scale)

    def default_upsample(self, rows: int, cols: int) -> float:
        """max(1, round(12 / min(rows, cols))) (2 for the 14 x 6 WTS)."""
        return max(1, int(round(12.0 / max(1, min(rows, cols)))))

    @classmethod
    def auto_candidates(cls, rows: int, cols: int) -> list[dict]:
        """radius_scale 0.2, 0.3, 0.4, 0.5 of the upsampled long side (from about half the short side of
        an elongated pad to half the long side)."""
        return [{"radius_scale": f} for f in (0.2, 0.3, 0.4, 0.5)]

    def radius_for(self, H: int, W: int) -> float:
        """Disc radius in pixels for an upsampled image of H x W pixels."""
        return float(self.radius) if self.radius is not None else self.radius_scale * max(H, W)

    def compute(self, images: torch.Tensor) -> torch.Tensor:
        H, W = images.shape[-2:]
        return zernike_moments(images.to(torch.float64), self.radius_for(H, W), self.degree)

    def output_dim(self, rows: int, cols: int) -> int:
        return len(zernike_indices(self.degree))

    def extra_repr(self) -> str:
        return f"degree={self.degree}, radius={self.radius}, radius_scale={self.radius_scale}, " + super().extra_repr()


register_descriptor("zernike", ZernikeMoments)
