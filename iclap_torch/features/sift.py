"""Tactile-SIFT (after Luo et al., IEEE Sensors J. 2015), batched in torch.

What is computed, for each preprocessed (upsampled) image I (H, W):

1. Gradients by central differences with replicated borders,
   gx = (I[y, x+1] - I[y, x-1]) / 2, gy = (I[y+1, x] - I[y-1, x]) / 2;
   magnitude m = |(gx, gy)|, orientation theta = atan2(gy, gx) in [0, 2 pi)
   (x = column, y = row).
2. Optional ``rotate_to_dominant``: the dominant orientation of the whole
   image (a ``dominant_bins``-bin, magnitude-weighted, linearly soft-binned
   orientation histogram, circularly smoothed 6 times with [1, 1, 1] / 3,
   peak refined by a parabola, as in SIFT keypoint orientation assignment)
   is subtracted from every theta. Only orientations are rotated; the
   sub-patch layout stays aligned with the pad.
3. Sub-patches: a (n_rows, n_cols) grid of overlapping patches (default
   3 x 1 along the long axis of the pad). Along an axis of length L pixels
   with n patches and fractional ``overlap`` o, each patch has size
   S = L / (n - (n - 1) o) and the patch centres are spaced S (1 - o) apart,
   so the patches together span L. The grid is centred on the intensity
   centroid of the image (the "keypoint"), which makes the descriptor
   invariant to translations of the contact within the pad.
4. Each pixel contributes m * g_p(y, x) to patch p, with g_p a Gaussian
   window of standard deviation ``window_sigma`` * S along each axis about the
   patch centre (SIFT's "sigma = half the window width" for the default
   0.5), truncated to the patch. Its orientation is linearly interpolated
   between the two nearest of ``bins`` orientation bins (bin j centred at
   2 pi j / bins). This soft orientation binning is SIFT's; SIFT's bilinear
   spatial interpolation between neighbouring cells is replaced by the
   overlapping Gaussian-weighted patches, which play the same role (a
   pixel near a cell border counts in both cells).
5. The P * bins histograms are concatenated (patch-major: patch 0 bins
   0..bins-1, then patch 1, ...), L2-normalised, clipped at ``clip`` (0.2)
   and L2-normalised again, as in SIFT. An all-zero image gives zeros.

Defaults on the WTS 0614-34A: 8 bins over 3 sub-patches (Luo et al.'s best
trade-off; D = 24), overlap 0.5, upsampling x4 by bicubic interpolation
(14 x 6 taxels -> 56 x 24 px: gradients of the raw 14 x 6 image are too
coarse for smooth orientation histograms). On other arrays the same rule
gives: ``n_patches`` along the long side and about square patches
(:func:`resolve_layout`: 2 x 3 for 28 x 50, 3 x 3 for 16 x 16) and about
56 px along the long side (upsample max(1, round(56 / max(rows, cols))):
1 for 28 x 50, 4 for 16 x 16).

:func:`tactile_sift_reference` is a naive per-image version (OpenCV
gradients, numpy histograms) used by the tests and the benchmark.
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F

from .._checks import integer
from .base import Descriptor, preprocess, real_number, register_descriptor, resample, upsampled_shape

__all__ = ["TactileSIFT", "tactile_sift", "tactile_sift_reference", "resolve_layout", "MIN_PATCH_PX"]

_SMOOTH_PASSES = 6
_EPS = 1e-12

#: smallest sub-patch size S (pixels of the upsampled image) that :class:`TactileSIFT` accepts along an axis
#: split into more than one patch: a smaller patch holds about one pixel (a gradient histogram of one or two
#: pixels), and the descriptor only grows (D = patches * bins) without describing more
MIN_PATCH_PX = 2.0


def resolve_layout(layout: tuple[int, int] | None, n_patches: int, rows: int, cols: int) -> tuple[int, int]:
    """(n_rows, n_cols) of the sub-patch grid: ``layout``, or the sensor rule.

    Rule: ``n_patches`` along the long axis and about square patches, i.e.
    max(1, round(n_patches * side / long side)) along each side: (3, 1) for
    the 14 x 6 WTS, (2, 3) for 28 x 50, (3, 3) for 16 x 16.
    """
    if layout is not None:
        return int(layout[0]), int(layout[1])
    long = max(rows, cols, 1)
    return max(1, int(round(n_patches * rows / long))), max(1, int(round(n_patches * cols / long)))


def _axis_windows(center: torch.Tensor, n: int, length: int, overlap: float, sigma: float) -> torch.Tensor:
    """(N, n, length) truncated Gaussian window weights along one axis."""
    size = length / (n - (n - 1) * overlap)
    stride = size * (1.0 - overlap)
    pos = torch.arange(length, dtype=center.dtype, device=center.device)
    offs = (torch.arange(n, dtype=center.dtype, device=center.device) - (n - 1) / 2.0) * stride
    d = pos[None, None, :] - (center[:, None, None] + offs[None, :, None])
    g = torch.exp(-0.5 * (d / (sigma * size)) ** 2)
    return torch.where(d.abs() <= size / 2.0, g, torch.zeros_like(g))


def _dominant(theta: torch.Tensor, mag: torch.Tensor, nbins: int) -> torch.Tensor:
    """(N,) dominant orientation in radians from (N, HW) orientations / magnitudes."""
    N = theta.shape[0]
    t = theta / (2 * math.pi) * nbins
    b0 = torch.floor(t)
    f = t - b0
    b0 = b0.long() % nbins
    b1 = (b0 + 1) % nbins
    h = torch.zeros(N, nbins, dtype=theta.dtype, device=theta.device)
    h.scatter_add_(1, b0, mag * (1 - f))
    h.scatter_add_(1, b1, mag * f)
    for _ in range(_SMOOTH_PASSES):
        h = (torch.roll(h, 1, dims=1) + h + torch.roll(h, -1, dims=1)) / 3.0
    k = torch.argmax(h, dim=1)
    ar = torch.arange(N, device=theta.device)
    hl, hc, hr = h[ar, (k - 1) % nbins], h[ar, k], h[ar, (k + 1) % nbins]
    den = hl - 2 * hc + hr
    delta = torch.where(
        den.abs() > _EPS,
        0.5 * (hl - hr) / torch.where(den.abs() > _EPS, den, torch.ones_like(den)),
        torch.zeros_like(den),
    )
    return (k.to(theta.dtype) + delta) * (2 * math.pi / nbins)


def tactile_sift(
    images: torch.Tensor,
    bins: int = 8,
    layout: tuple[int, int] = (3, 1),
    overlap: float = 0.5,
    window_sigma: float = 0.5,
    rotate_to_dominant: bool = False,
    clip: float = 0.2,
    dominant_bins: int = 36,
) -> torch.Tensor:
    """Tactile-SIFT descriptors of preprocessed images (see the module docstring).

    Args:
        images: (N, H, W) float intensities.
        bins: orientation bins per patch.
        layout: (n_rows, n_cols) sub-patch grid.
        overlap: fraction in [0, 1) by which neighbouring patches overlap.
        window_sigma: Gaussian window std as a fraction of the patch size.
        rotate_to_dominant: measure orientations relative to the image's
            dominant gradient orientation.
        clip: SIFT clipping threshold after the first normalisation.
        dominant_bins: bins of the dominant-orientation histogram.

    Returns:
        (N, n_rows * n_cols * bins) descriptors, unit L2 norm (zeros for an
        all-zero image), in the dtype of ``images``.
    """
    N, H, W = images.shape
    nr, nc = layout
    dt = images.dtype
    if not rotate_to_dominant and not (torch.is_grad_enabled() and images.requires_grad):
        return _tactile_sift_fast(images, bins, nr, nc, overlap, window_sigma, clip)
    p = F.pad(images[:, None], (1, 1, 1, 1), mode="replicate")[:, 0]
    # minus twice the central-difference gradient: the factor 2 cancels in the
    # L2 normalisation, and atan2(-gy, -gx) = theta - pi in (-pi, pi]
    ngx = p[:, 1:-1, :-2] - p[:, 1:-1, 2:]
    ngy = p[:, :-2, 1:-1] - p[:, 2:, 1:-1]
    if torch.is_grad_enabled() and images.requires_grad:
        # m = g2 / sqrt(g2): exact for g2 > 0, 0 with a zero (not NaN) gradient at g2 = 0;
        # atan2 gets x = 1 on flat pixels for the same reason (their weight m is 0)
        g2 = ngx * ngx + ngy * ngy
        mag = g2 * torch.rsqrt(torch.clamp(g2, min=1e-30))
        ngx = ngx + (g2 == 0).to(dt)
    else:
        mag = torch.hypot(ngx, ngy)
    # orientation in units of bins, t = theta * bins / (2 pi) in (0, bins]
    t = torch.atan2(ngy, ngx).mul_(bins / (2 * math.pi)).add_(bins / 2.0)
    if rotate_to_dominant:
        theta = t * (2 * math.pi / bins)
        dom = _dominant(theta.reshape(N, H * W), mag.reshape(N, H * W), dominant_bins)
        t = torch.remainder(theta - dom[:, None, None], 2 * math.pi).mul_(bins / (2 * math.pi))
    # centroid (the keypoint)
    m00 = images.sum(dim=(1, 2))
    safe = torch.where(m00 > 0, m00, torch.ones_like(m00))
    ys = torch.arange(H, dtype=dt, device=images.device)
    xs = torch.arange(W, dtype=dt, device=images.device)
    cy = torch.where(m00 > 0, (images.sum(dim=2) @ ys) / safe, torch.full_like(m00, (H - 1) / 2.0))
    cx = torch.where(m00 > 0, (images.sum(dim=1) @ xs) / safe, torch.full_like(m00, (W - 1) / 2.0))
    wy = _axis_windows(cy, nr, H, overlap, window_sigma)  # (N, nr, H)
    wx = _axis_windows(cx, nc, W, overlap, window_sigma)  # (N, nc, W)
    # soft orientation binning: bin b0 gets (1 - f), bin b0 + 1 gets f
    b0 = t.long()  # floor, t >= 0
    f = t - b0
    b1 = b0 + 1
    # per-row histograms of each column window, then the row windows
    hists = []
    for j in range(nc):
        mw = mag * wx[:, j, None, :]  # (N, H, W) magnitude x column window
        m1 = mw * f
        R = torch.zeros(N, H, bins + 2, dtype=dt, device=images.device)
        R.scatter_add_(2, b0, mw - m1)
        R.scatter_add_(2, b1, m1)
        # index bins (theta = 2 pi) is bin 0; index bins + 1 only ever gets f = 0
        R = R[:, :, :bins] + F.pad(R[:, :, bins : bins + 1], (0, bins - 1))
        hists.append(torch.einsum("niy,nyb->nib", wy, R))  # (N, nr, bins)
    hist = torch.stack(hists, dim=2).reshape(N, nr * nc * bins)  # patch (i, j) row-major
    return _normalise(hist, clip)


# Images per step of the fast path: every per-pixel tensor of a step stays
# below ATen's parallel grain (32768 elements), so the per-pixel ops run on the
# calling thread out of L1/L2 cache, with no OpenMP fork/join per op.
_GRAIN = 32768


def _centroid_windows(images: torch.Tensor, nr: int, nc: int, overlap: float, sigma: float):
    """(N, nr, H) row and (N, nc, W) column windows about each image's intensity centroid."""
    N, H, W = images.shape
    dt = images.dtype
    m00 = images.sum(dim=(1, 2))
    safe = torch.where(m00 > 0, m00, torch.ones_like(m00))
    ys = torch.arange(H, dtype=dt, device=images.device)
    xs = torch.arange(W, dtype=dt, device=images.device)
    cy = torch.where(m00 > 0, (images.sum(dim=2) @ ys) / safe, torch.full_like(m00, (H - 1) / 2.0))
    cx = torch.where(m00 > 0, (images.sum(dim=1) @ xs) / safe, torch.full_like(m00, (W - 1) / 2.0))
    return _axis_windows(cy, nr, H, overlap, sigma), _axis_windows(cx, nc, W, overlap, sigma)


def _tactile_sift_fast(
    images: torch.Tensor, bins: int, nr: int, nc: int, overlap: float, sigma: float, clip: float
) -> torch.Tensor:
    """Inference path of :func:`tactile_sift` (no dominant rotation, no autograd).

    Same arithmetic as the general path, but in cache-sized steps of images
    writing into preallocated buffers: minus-twice central differences with
    replicated borders by slicing (no padded copy), m = hypot(gx, gy),
    orientation bins from one atan2, per-row histograms by two scatter_adds,
    and one batched contraction with the row windows at the end.
    """
    N, H, W = images.shape
    wy, wx = _centroid_windows(images, nr, nc, overlap, sigma)
    step = max(1, (_GRAIN - 1) // (H * W))
    s = bins / (2 * math.pi)
    R = images.new_zeros((N, nc, H, bins + 2))  # per-row histograms of each column window
    gxb = images.new_empty((min(step, N), H, W))
    gyb = torch.empty_like(gxb)
    for i in range(0, N, step):
        x = images[i : i + step]
        c = x.shape[0]
        gx, gy = gxb[:c], gyb[:c]
        if W > 1:
            torch.sub(x[:, :, :-2], x[:, :, 2:], out=gx[:, :, 1:-1])
            torch.sub(x[:, :, :1], x[:, :, 1:2], out=gx[:, :, :1])
            torch.sub(x[:, :, -2:-1], x[:, :, -1:], out=gx[:, :, -1:])
        else:
            gx.zero_()
        if H > 1:
            torch.sub(x[:, :-2], x[:, 2:], out=gy[:, 1:-1])
            torch.sub(x[:, :1], x[:, 1:2], out=gy[:, :1])
            torch.sub(x[:, -2:-1], x[:, -1:], out=gy[:, -1:])
        else:
            gy.zero_()
        mag = torch.hypot(gx, gy)
        t = torch.atan2(gy, gx).mul_(s).add_(bins / 2.0)  # in (0, bins]
        b0 = t.long()  # floor, as t >= 0
        f = torch.frac(t)  # t - floor(t)
        for j in range(nc):
            mw = mag * wx[i : i + c, j, None, :]
            m1 = mw * f
            Rj = R[i : i + c, j]
            Rj.scatter_add_(2, b0, mw.sub_(m1))
            Rj[:, :, 1:].scatter_add_(2, b0, m1)  # bin b0 + 1
    # index bins (theta = 2 pi) is bin 0; index bins + 1 only ever gets f = 0
    R = R[..., :bins] + F.pad(R[..., bins : bins + 1], (0, bins - 1))
    hist = torch.einsum("niy,njyb->nijb", wy, R).reshape(N, nr * nc * bins)
    return _normalise(hist, clip)


def _normalise(hist: torch.Tensor, clip: float) -> torch.Tensor:
    """SIFT normalisation of (N, D) histograms: L2, clip, L2 (histograms of norm <= 1e-12, e.g. of an empty
    frame, give zeros, and zero gradients: dividing by the clamped norm gave gradients of ~1e24 there, NaN
    after the gradient magnitude's 1e15 in float32)."""
    v = _unit(hist)
    v = torch.clamp(v, max=clip)
    return _unit(v)


def _unit(x: torch.Tensor) -> torch.Tensor:
    n = x.norm(dim=1, keepdim=True)
    ok = n > _EPS
    return torch.where(ok, x / torch.where(ok, n, torch.ones_like(n)), torch.zeros_like(x))


def tactile_sift_reference(
    image: np.ndarray,
    bins: int = 8,
    layout: tuple[int, int] = (3, 1),
    overlap: float = 0.5,
    window_sigma: float = 0.5,
    rotate_to_dominant: bool = False,
    clip: float = 0.2,
    dominant_bins: int = 36,
) -> np.ndarray:
    """Naive single-image Tactile-SIFT: OpenCV gradients, numpy loops/histograms.

    Args:
        image: (H, W) float preprocessed image.
        (others): as :func:`tactile_sift`.

    Returns:
        (n_rows * n_cols * bins,) float64 descriptor.
    """
    import cv2

    img = np.asarray(image, dtype=np.float64)
    H, W = img.shape
    k = np.array([[-0.5, 0.0, 0.5]])
    gx = cv2.filter2D(img, cv2.CV_64F, k, borderType=cv2.BORDER_REPLICATE)
    gy = cv2.filter2D(img, cv2.CV_64F, k.T, borderType=cv2.BORDER_REPLICATE)
    mag = np.hypot(gx, gy).ravel()
    theta = np.mod(np.arctan2(gy, gx), 2 * np.pi).ravel()
    if rotate_to_dominant:
        t = theta / (2 * np.pi) * dominant_bins
        b0 = np.floor(t)
        f = t - b0
        b0 = b0.astype(int) % dominant_bins
        h = np.bincount(b0, mag * (1 - f), dominant_bins) + np.bincount(
            (b0 + 1) % dominant_bins, mag * f, dominant_bins
        )
        for _ in range(_SMOOTH_PASSES):
            h = (np.roll(h, 1) + h + np.roll(h, -1)) / 3.0
        kk = int(np.argmax(h))
        hl, hc, hr = h[(kk - 1) % dominant_bins], h[kk], h[(kk + 1) % dominant_bins]
        den = hl - 2 * hc + hr
        delta = 0.5 * (hl - hr) / den if abs(den) > _EPS else 0.0
        theta = np.mod(theta - (kk + delta) * 2 * np.pi / dominant_bins, 2 * np.pi)
    m00 = img.sum()
    cy = (img.sum(axis=1) @ np.arange(H)) / m00 if m00 > 0 else (H - 1) / 2.0
    cx = (img.sum(axis=0) @ np.arange(W)) / m00 if m00 > 0 else (W - 1) / 2.0
    nr, nc = layout
    t = theta / (2 * np.pi) * bins
    b0 = np.floor(t)
    f = t - b0
    b0 = b0.astype(int) % bins
    b1 = (b0 + 1) % bins
    yy, xx = np.mgrid[:H, :W]
    yy, xx = yy.ravel(), xx.ravel()
    sy, sx = H / (nr - (nr - 1) * overlap), W / (nc - (nc - 1) * overlap)
    out = []
    for i in range(nr):
        for j in range(nc):
            py = cy + (i - (nr - 1) / 2.0) * sy * (1 - overlap)
            px = cx + (j - (nc - 1) / 2.0) * sx * (1 - overlap)
            dy, dx = yy - py, xx - px
            g = np.exp(-0.5 * (dy / (window_sigma * sy)) ** 2 - 0.5 * (dx / (window_sigma * sx)) ** 2)
            g[(np.abs(dy) > sy / 2) | (np.abs(dx) > sx / 2)] = 0.0
            wm = g * mag
            out.append(np.bincount(b0, wm * (1 - f), bins) + np.bincount(b1, wm * f, bins))
    v = np.concatenate(out)
    n = np.linalg.norm(v)
    if n <= _EPS:
        return np.zeros_like(v)
    v = np.minimum(v / n, clip)
    return v / max(np.linalg.norm(v), _EPS)


class TactileSIFT(Descriptor):
    """Tactile-SIFT descriptor (D = patches * bins: 24 on the 14 x 6 WTS by default).

    See the module docstring of ``iclap_torch.features.sift`` for exactly
    what is computed.

    Args:
        bins: orientation bins per sub-patch (default 8).
        n_patches: number of sub-patches along the long axis of the pad when
            ``layout`` is None (default 3; about square patches across, see
            :func:`resolve_layout`).
        layout: explicit (n_rows, n_cols) sub-patch grid of positive
            integers, or None.
        overlap: fractional overlap of neighbouring patches, in [0, 1) (0.5).
        window_sigma: Gaussian window std / patch size, finite > 0 (0.5).
        rotate_to_dominant: orientations relative to the dominant gradient
            orientation of the whole image (default False).
        clip: SIFT clipping threshold, > 0 (0.2; 1 or more: no clipping).
        dominant_bins: bins of the dominant-orientation histogram (36).
        upsample: preprocessing upsampling factor, or None (default): the
            sensor rule max(1, round(56 / max(rows, cols))), i.e. about 56 px
            along the long side (4 for the 14 x 6 WTS: 56 x 24; 1 for 28 x 50;
            4 for 16 x 16).
        mode, dtype: see :class:`Descriptor`.
        chunk: images per internal batched step (memory bound; default 2048).

    Patch size bound: along an axis of L pixels (of the upsampled image) split
    into n > 1 patches, the patch size S = L / (n - (n - 1) overlap) must be
    at least :data:`MIN_PATCH_PX` (2) pixels; a grid finer than that (e.g.
    ``layout=(100, 100)`` or ``n_patches=200`` on the 56 x 24 px WTS image)
    raises a ValueError naming ``layout`` (resp. ``n_patches``) when frames
    arrive, as the frame shape decides the image size.
    """

    name = "tactile_sift"
    per_image = True  # not batch_invariant: batched matrix products round differently (<= 2e-7)
    compute_dtype = torch.float32

    def __init__(
        self,
        bins: int = 8,
        n_patches: int = 3,
        layout: tuple[int, int] | None = None,
        overlap: float = 0.5,
        window_sigma: float = 0.5,
        rotate_to_dominant: bool = False,
        clip: float = 0.2,
        dominant_bins: int = 36,
        upsample: float | None = None,
        mode: str = "bicubic",
        dtype: torch.dtype = torch.float32,
        chunk: int = 2048,
    ) -> None:
        super().__init__(upsample=upsample, mode=mode, dtype=dtype)
        for nm, v, lo in (
            ("bins", bins, 1),
            ("n_patches", n_patches, 1),
            ("dominant_bins", dominant_bins, 3),
            ("chunk", chunk, 1),
        ):
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                raise ValueError(f"{nm}: expected an integer >= {lo}, got {v!r}")
        if layout is not None:
            bad = f"layout: expected (n_rows, n_cols) positive integers or None, got {layout!r}"
            if isinstance(layout, (str, bytes)) or not hasattr(layout, "__len__") or len(layout) != 2:
                raise ValueError(bad)
            try:
                layout = (integer("layout", layout[0], 1), integer("layout", layout[1], 1))
            except (TypeError, ValueError):
                raise ValueError(bad) from None
        overlap = real_number("overlap", overlap, "a fraction in [0, 1)")
        if not (0.0 <= overlap < 1.0):
            raise ValueError(f"overlap: expected a fraction in [0, 1), got {overlap!r}")
        window_sigma = real_number("window_sigma", window_sigma, "a positive number")
        if not (window_sigma > 0 and math.isfinite(window_sigma)):
            raise ValueError(f"window_sigma: expected a positive number, got {window_sigma!r}")
        clip = real_number("clip", clip, "a positive threshold")
        if not (clip > 0):
            raise ValueError(f"clip: expected a positive threshold, got {clip!r}")
        if not isinstance(rotate_to_dominant, bool):
            raise ValueError(f"rotate_to_dominant: expected True or False, got {rotate_to_dominant!r}")
        self.bins = bins
        self.n_patches = n_patches
        self.layout = layout
        self.overlap = float(overlap)
        self.window_sigma = float(window_sigma)
        self.rotate_to_dominant = rotate_to_dominant
        self.clip = float(clip)
        self.dominant_bins = dominant_bins
        self.chunk = chunk

    def default_upsample(self, rows: int, cols: int) -> float:
        """max(1, round(56 / max(rows, cols))) (4 for the 14 x 6 WTS)."""
        return max(1, int(round(56.0 / max(1, rows, cols))))

    @classmethod
    def auto_candidates(cls, rows: int, cols: int) -> list[dict]:
        """n_patches 2, 3 or 4 along the long side (the rule's grid of about square patches)."""
        return [{"n_patches": n} for n in (2, 3, 4)]

    def params(self, H: int, W: int) -> dict:
        """Keyword arguments of :func:`tactile_sift` for an H x W (upsampled) image.

        Raises:
            ValueError: naming ``layout`` (or ``n_patches`` when the layout
                comes from the rule) when a patch would be smaller than
                :data:`MIN_PATCH_PX` pixels (see the class docstring).
        """
        layout = resolve_layout(self.layout, self.n_patches, H, W)
        for n, L in zip(layout, (H, W)):
            size = L / (n - (n - 1) * self.overlap)
            if n > 1 and size < MIN_PATCH_PX:
                nm, val = ("layout", self.layout) if self.layout is not None else ("n_patches", self.n_patches)
                raise ValueError(
                    f"{nm}: {val!r} gives a {layout[0]} x {layout[1]} grid of sub-patches of "
                    f"{H / (layout[0] - (layout[0] - 1) * self.overlap):.3g} x "
                    f"{W / (layout[1] - (layout[1] - 1) * self.overlap):.3g} px on the {H} x {W} px "
                    f"(upsampled) image; each patch must span at least {MIN_PATCH_PX:g} px "
                    "(use fewer patches or a larger upsample)"
                )
        return dict(
            bins=self.bins,
            layout=layout,
            overlap=self.overlap,
            window_sigma=self.window_sigma,
            rotate_to_dominant=self.rotate_to_dominant,
            clip=self.clip,
            dominant_bins=self.dominant_bins,
        )

    def compute(self, images: torch.Tensor) -> torch.Tensor:
        H, W = images.shape[-2:]
        kw = self.params(H, W)
        if images.shape[0] <= self.chunk:
            return tactile_sift(images, **kw)
        return torch.cat(
            [tactile_sift(images[i : i + self.chunk], **kw) for i in range(0, images.shape[0], self.chunk)]
        )

    def forward(
        self,
        frames: np.ndarray | torch.Tensor,
        baseline: np.ndarray | torch.Tensor | None = None,
        full_scale: float = 4095,
    ) -> torch.Tensor:
        """Descriptors of tactile frames, (N, rows, cols) counts -> (N, D) (see :class:`Descriptor`).

        Same result as ``compute(preprocess(frames, ...))``. Without autograd
        and dominant rotation, frames are validated, clipped and scaled once at
        pad resolution and then upsampled and described ``fuse_chunk`` frames
        at a time, so the (N, H, W) upsampled batch is never materialised
        (it would not fit in cache, and allocating it costs page faults).
        """
        needs_grad = torch.is_grad_enabled() and any(
            isinstance(v, torch.Tensor) and v.requires_grad for v in (frames, baseline)
        )
        if needs_grad or self.rotate_to_dominant:
            return super().forward(frames, baseline, full_scale)
        low = preprocess(frames, baseline, full_scale, upsample=1, dtype=self.compute_dtype)
        n, rows, cols = low.shape
        H, W = upsampled_shape(rows, cols, self.upsample_for(rows, cols))
        kw = self.params(H, W)  # checks the patch size, also for no frames
        if n == 0:
            return torch.zeros((0, self.output_dim(rows, cols)), dtype=self.dtype)
        k = self.fuse_chunk
        out = torch.cat([tactile_sift(resample(low[i : i + k], H, W, self.mode), **kw) for i in range(0, n, k)])
        return out.to(self.dtype)

    #: frames per fused upsample + describe step of :meth:`forward` (cache-sized)
    fuse_chunk: int = 512

    def output_dim(self, rows: int, cols: int) -> int:
        # the layout is resolved on the upsampled image, as in compute (a fractional factor can change it)
        H, W = upsampled_shape(rows, cols, self.upsample_for(rows, cols))
        nr, nc = resolve_layout(self.layout, self.n_patches, H, W)
        return nr * nc * self.bins

    def extra_repr(self) -> str:
        return (
            f"bins={self.bins}, n_patches={self.n_patches}, layout={self.layout}, overlap={self.overlap}, "
            f"rotate_to_dominant={self.rotate_to_dominant}, " + super().extra_repr()
        )


register_descriptor("tactile_sift", TactileSIFT)
