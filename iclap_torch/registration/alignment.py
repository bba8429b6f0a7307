"""Closed-form rigid / orthogonal alignment of matched point sets (Procrustes).

Three transform families are supported (see :data:`TRANSFORMS`); a
transformed point is ``R @ p + t``:

* ``"paper"``: the full D x D orthogonal solution of iCLAP (Luo et al. 2016,
  Eqs. 3-10): with ``H = sum_i p'_i q'_i^T = U S V^T``, ``R = V U^T`` and
  ``t = q_bar - R p_bar``. The label axis takes part; no reflection fix, so
  ``det(R)`` may be -1, exactly as published.
* ``"se3"``: a proper rotation (det +1; Kabsch/Umeyama with the sign fix) and
  a translation acting on the first three coordinates (x, y, z in mm) only;
  the remaining (label) coordinates are left untouched (``R`` is the identity
  and ``t`` zero there).
* ``"translation"``: ``R = I``, translation on x, y, z only.

Gradients through the SVD use a custom backward (:class:`_PolarFactor`) that
stays finite when singular values repeat or vanish (degenerate clouds). It is
first order only: ``create_graph=True`` through it (a Hessian, a gradient
penalty) raises a RuntimeError rather than give a wrong second derivative.
"""

from __future__ import annotations

import math

import torch

from . import _fused_nn

__all__ = [
    "TRANSFORMS",
    "METHODS",
    "procrustes",
    "procrustes_from_moments",
    "apply_transform",
    "to_homogeneous",
    "orthogonal_polar_factor",
]

TRANSFORMS = ("paper", "se3", "translation")
METHODS = ("svd", "newton", "compiled")


def check_transform(transform: str, dim: int | None = None) -> str:
    """Validate a transform name (and that ``dim`` suits it); returns it."""
    if not isinstance(transform, str) or transform not in TRANSFORMS:
        raise ValueError(f"transform: expected one of {TRANSFORMS}, got {transform!r}")
    if dim is not None:
        if dim < 1:
            raise ValueError(f"transform: point dimension D must be >= 1, got D={dim}")
        if transform in ("se3", "translation") and dim < 3:
            raise ValueError(
                f"transform: {transform!r} acts on x, y, z and needs D >= 3 coordinates, got D={dim}; "
                "use transform='paper' for D < 3"
            )
    return transform


FLOAT_DTYPES = (torch.float32, torch.float64)
"""Dtypes of the registration's point tensors (its SVD, polar and compiled solves exist for these only)."""


def check_float_tensor(name: str, x: object) -> torch.Tensor:
    """``x`` if it is a float32 / float64 tensor; TypeError (not a tensor) or ValueError (other dtype) naming
    ``name`` otherwise. Checks no values (free of device synchronisation)."""
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{name}: expected a torch.Tensor, got {type(x).__name__}")
    if x.dtype not in FLOAT_DTYPES:
        hint = " (convert with .float())" if x.is_floating_point() else ""
        raise ValueError(f"{name}: expected dtype float32 or float64, got {x.dtype}{hint}")
    return x


def check_method(method: str, like: torch.Tensor | None = None) -> str:
    """Validate a rotation solver name (:data:`METHODS`); ``"compiled"`` also needs the kernel for ``like``."""
    if not isinstance(method, str) or method not in METHODS:
        raise ValueError(f"method: expected one of {METHODS}, got {method!r}")
    if method == "compiled" and like is not None:
        reason = _fused_nn.unsupported_reason(like)
        if reason is not None:
            raise ValueError(f"method: 'compiled' is not available: {reason}")
    return method


def _det(m: torch.Tensor) -> torch.Tensor:
    """Determinant of (..., n, n) matrices; closed form for n = 3 (torch.linalg.det is slow on tiny CPU batches)."""
    if m.shape[-1] == 3:
        return (m[..., 0, :] * torch.linalg.cross(m[..., 1, :], m[..., 2, :], dim=-1)).sum(-1)
    return torch.linalg.det(m)


def null_tolerance(dtype: torch.dtype) -> float:
    """Relative size below which a singular value counts as zero: sqrt(machine eps)."""
    return math.sqrt(torch.finfo(dtype).eps)


def _canonical_null_space(u: torch.Tensor, s: torch.Tensor, vh: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Make the optimal R unique when ``M = U S V^T`` is rank deficient.

    The k trailing singular values with ``s_i <= null_tolerance * s_1`` are
    treated as zero; every ``R = U_r V_r^T + U_0 Q V_0^T`` (Q orthogonal)
    then maximises ``tr(R^T M)``. We pick the one closest to the identity
    (largest trace): ``Q = X Y^T`` from the SVD ``U_0^T V_0 = X S' Y^T``,
    i.e. rotate the null-space bases to ``U_0 X`` and ``V_0 Y`` (still an SVD
    of M). Directions the data do not constrain are thus not rotated
    (H = 0 gives R = I). The determinant fix of SO(n) is applied afterwards
    on the last (null) column, which costs nothing in the objective.
    """
    n = s.shape[-1]
    tol = null_tolerance(s.dtype) * s[..., :1]
    k_null = (s <= tol).sum(-1)
    if not bool((k_null > 0).any()):
        return u, vh
    shape = u.shape
    u, v = u.reshape(-1, n, n).clone(), vh.mT.reshape(-1, n, n).clone()
    k_null = k_null.reshape(-1)
    for k in range(1, n + 1):
        sel = (k_null == k).nonzero().squeeze(1)
        if not sel.numel():
            continue
        u0, v0 = u[sel, :, n - k :], v[sel, :, n - k :]
        x, _, yh = torch.linalg.svd(u0.mT @ v0)
        u[sel, :, n - k :] = u0 @ x
        v[sel, :, n - k :] = v0 @ yh.mT
    return u.reshape(shape), v.mT.reshape(shape)


def _polar_factor_svd(m: torch.Tensor, special: bool):
    """SVD solution of ``argmax_R tr(R^T M)`` (no autograd): ``(R, U, S, V^T, sign)`` for (..., n, n) ``m``.

    ``R = U diag(sign) V^T`` with the canonical null space (:func:`_canonical_null_space`); ``sign`` is all ones
    except, for ``special`` (SO(n)), ``det(U V^T)`` in the last entry.
    """
    with torch.no_grad():
        u, s, vh = torch.linalg.svd(m)
        u, vh = _canonical_null_space(u, s, vh)
        sign = torch.ones_like(s)
        if special:
            d = _det(u) * _det(vh)
            sign[..., -1] = torch.where(d < 0, -1.0, 1.0).to(s.dtype)
        r = (u * sign.unsqueeze(-2)) @ vh
    return r, u, s, vh, sign


class _PolarFactor(torch.autograd.Function):
    """``R = argmax_R tr(R^T M)`` over O(n) (``special=False``) or SO(n).

    With ``M = U S V^T``: ``R = U diag(1, ..., 1, d) V^T``, ``d = det(U V^T)``
    for SO(n), ``d = 1`` for O(n).

    Backward (derived from the stationarity of ``R^T M`` being symmetric):
    with ``sigma = diag(1, .., d) S``, ``B = D U^T G V`` and
    ``C_ij = K_ij (B - B^T)_ij / 2``, ``K_ij = 1 / (sigma_i + sigma_j)``, the
    gradient is ``dL/dM = 2 U D C V^T``. ``K`` is regularised as
    ``x / (x^2 + eps^2)`` with ``eps = sqrt(machine eps) * s_max`` so that
    repeated / vanishing singular values (where ``R`` is not unique) give
    finite gradients; on generic inputs the regularisation is far below
    rounding error.
    """

    @staticmethod
    def forward(ctx, m: torch.Tensor, special: bool) -> torch.Tensor:
        r, u, s, vh, sign = _polar_factor_svd(m, special)
        ctx.save_for_backward(u, s, vh, sign)
        return r

    @staticmethod
    def backward(ctx, grad_r: torch.Tensor):
        if torch.is_grad_enabled():  # create_graph=True: this backward is not differentiable (u, s, vh are
            # constants in it), so a second derivative through it would be silently wrong; refuse instead
            raise RuntimeError(
                "orthogonal polar factor (the SVD rotation of procrustes / batched_icp): second derivatives are "
                "not supported; differentiate once (create_graph=False)"
            )
        u, s, vh, sign = ctx.saved_tensors
        v = vh.mT
        sigma = s * sign
        x = sigma.unsqueeze(-1) + sigma.unsqueeze(-2)
        info = torch.finfo(s.dtype)
        eps = (math.sqrt(info.eps) * s[..., :1]).clamp_min(math.sqrt(info.tiny)).unsqueeze(-1)
        k = x / (x * x + eps * eps)
        b = sign.unsqueeze(-1) * (u.mT @ grad_r @ v)
        c = k * (b - b.mT) * 0.5
        grad_m = 2.0 * (u * sign.unsqueeze(-2)) @ c @ vh
        return grad_m, None


def _cofactor3(x: torch.Tensor) -> torch.Tensor:
    """Cofactor matrices of (..., 3, 3): ``X^{-T} = cof(X) / det(X)``."""
    r0, r1, r2 = x[..., 0, :], x[..., 1, :], x[..., 2, :]
    return torch.stack(
        [torch.linalg.cross(r1, r2, dim=-1), torch.linalg.cross(r2, r0, dim=-1), torch.linalg.cross(r0, r1, dim=-1)],
        dim=-2,
    )


NEWTON_STEPS = 12


def _rotation_newton(m: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Fast forward-only SO(3) Procrustes for well-conditioned 3x3 ``M`` with det(M) > 0.

    The rotation maximising tr(R^T M) is then the orthogonal polar factor of M,
    computed with the scaled Newton iteration ``X <- (g X + X^{-T} / g) / 2``,
    ``g = sqrt(||X^{-1}|| / ||X||)`` (Higham), which converges quadratically;
    12 steps reach rounding level for condition numbers far beyond those
    admitted here. Returns ``(R, ok)``: ``ok`` marks the matrices that were
    eligible (``det M > sqrt(eps) ||M||_F^3``, so none is rank deficient in the
    sense of :func:`null_tolerance`) and converged to an orthogonal matrix;
    the others must be solved with the SVD.
    """
    info = torch.finfo(m.dtype)
    scale = torch.linalg.matrix_norm(m).clamp_min(info.tiny)
    x = m / scale[..., None, None]
    det0 = (x[..., 0, :] * torch.linalg.cross(x[..., 1, :], x[..., 2, :], dim=-1)).sum(-1)
    ok = det0 > math.sqrt(info.eps)
    x = torch.where(ok[..., None, None], x, torch.eye(3, dtype=m.dtype, device=m.device))
    for _ in range(NEWTON_STEPS):
        cof = _cofactor3(x)
        det = (x[..., 0, :] * cof[..., 0, :]).sum(-1)
        inv_t = cof / det[..., None, None]
        g = torch.sqrt(torch.linalg.matrix_norm(inv_t) / torch.linalg.matrix_norm(x))[..., None, None]
        x = 0.5 * (g * x + inv_t / g)
    err = torch.linalg.matrix_norm(x.mT @ x - torch.eye(3, dtype=m.dtype, device=m.device))
    ok = ok & (err < 64 * info.eps)
    return x, ok


def _special_rotation_fast(m: torch.Tensor, compiled: bool) -> torch.Tensor:
    """SO(3) maximiser of tr(R^T M) for (A, 3, 3) ``M`` without autograd: Newton where possible, else SVD.

    ``compiled``: run the Newton steps in the C kernel of :mod:`._fused_nn` (in double; the caller checks
    that it is available), else in torch.
    """
    r, ok = _fused_nn.polar3(m, NEWTON_STEPS) if compiled else _rotation_newton(m)
    bad = (~ok).nonzero().squeeze(1)
    if bad.numel():
        r[bad] = _polar_factor_svd(m[bad], True)[0]
    return r


def orthogonal_polar_factor(m: torch.Tensor, special: bool = False) -> torch.Tensor:
    """Orthogonal matrix ``R`` maximising ``tr(R^T M)``.

    Args:
        m: (..., n, n) matrices.
        special: if True restrict to rotations (det +1, Kabsch sign fix).

    Returns:
        (..., n, n) orthogonal matrices; differentiable with a backward that
        stays finite for repeated or zero singular values.
    """
    check_float_tensor("m", m)
    if m.ndim < 2 or m.shape[-1] != m.shape[-2]:
        raise ValueError(f"m: expected (..., n, n) square matrices, got shape {tuple(m.shape)}")
    return _PolarFactor.apply(m, bool(special))


def _embed(r3: torch.Tensor, t3: torch.Tensor, dim: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Embed a 3D (R, t) into D dimensions with identity / zero on the label block."""
    if dim == 3:
        return r3, t3
    batch = r3.shape[:-2]
    r = torch.eye(dim, dtype=r3.dtype, device=r3.device).repeat(batch + (1, 1))
    r[..., :3, :3] = r3
    t = t3.new_zeros(batch + (dim,))
    t[..., :3] = t3
    return r, t


def procrustes(
    source: torch.Tensor,
    target: torch.Tensor,
    weights: torch.Tensor | None = None,
    *,
    transform: str = "se3",
    method: str = "svd",
) -> tuple[torch.Tensor, torch.Tensor]:
    """Closed-form alignment of matched points: minimise ``sum_i w_i ||R p_i + t - q_i||^2``.

    Args:
        source: (..., N, D) points ``p_i`` (mm, labels in the extra columns).
        target: (..., N, D) matched points ``q_i`` (row i matches row i).
        weights: optional (..., N) non-negative weights (use a 0/1 mask for
            padded sets); their sum per set must be positive (not checked:
            the values are not read back, so that the call needs no device
            synchronisation; a zero sum gives the identity rotation).
        transform: ``"paper"``, ``"se3"`` or ``"translation"`` (module doc).
        method: how the rotation of ``"se3"`` is solved (see :data:`METHODS`):
            ``"svd"`` (default; differentiable, custom backward),
            ``"newton"`` (forward only: scaled Newton polar iteration in torch,
            SVD where ineligible) or ``"compiled"`` (forward only: the same in
            the C kernel, CPU float32/float64). All give the same rotation to
            rounding; ``"paper"`` always uses the SVD and ``"translation"``
            needs no solve.

    Returns:
        ``(R, t)`` with shapes (..., D, D) and (..., D). Differentiable with
        respect to ``source``, ``target`` (and ``weights``) for ``method="svd"``.
    """
    check_float_tensor("source", source)
    check_float_tensor("target", target)
    if source.ndim < 2 or target.shape != source.shape:
        raise ValueError(
            f"target: expected the same (..., N, D) shape as source {tuple(source.shape)}, got {tuple(target.shape)}"
        )
    if target.dtype != source.dtype or target.device != source.device:
        raise ValueError(
            f"target: expected source's dtype and device ({source.dtype}, {source.device}), "
            f"got ({target.dtype}, {target.device})"
        )
    dim = source.shape[-1]
    check_transform(transform, dim)
    check_method(method, source[..., :3])
    if weights is None:
        weights = torch.ones(source.shape[:-1], dtype=source.dtype, device=source.device)
    elif not isinstance(weights, torch.Tensor):
        raise TypeError(f"weights: expected a torch.Tensor or None, got {type(weights).__name__}")
    elif weights.shape != source.shape[:-1]:
        raise ValueError(f"weights: expected shape {tuple(source.shape[:-1])}, got {tuple(weights.shape)}")
    weights = weights.to(source.dtype)
    wsum = weights.sum(-1, keepdim=True).clamp_min(torch.finfo(source.dtype).tiny)
    w = weights.unsqueeze(-1)
    cols = dim if transform == "paper" else 3
    p = source[..., :cols]
    q = target[..., :cols]
    p_bar = (w * p).sum(-2) / wsum
    q_bar = (w * q).sum(-2) / wsum
    if transform == "translation":
        r = torch.eye(3, dtype=source.dtype, device=source.device).expand(source.shape[:-2] + (3, 3))
        return _embed(r, q_bar - p_bar, dim)
    pc = p - p_bar.unsqueeze(-2)
    qc = (q - q_bar.unsqueeze(-2)) * w
    m = qc.mT @ pc  # sum_i w_i q'_i p'_i^T = H^T
    if transform == "se3" and method != "svd":
        if torch.is_grad_enabled() and m.requires_grad:
            raise ValueError(f"method: {method!r} is forward only; use method='svd' to differentiate")
        r = _special_rotation_fast(m.reshape(-1, 3, 3), compiled=method == "compiled").reshape(m.shape)
    else:
        r = _PolarFactor.apply(m, transform == "se3")
    t = q_bar - (r @ p_bar.unsqueeze(-1)).squeeze(-1)
    if transform == "paper":
        return r, t
    return _embed(r, t, dim)


def procrustes_from_moments(
    p_bar: torch.Tensor, q_bar: torch.Tensor, cov: torch.Tensor, transform: str, method: str = "newton"
) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`procrustes` (unit weights, forward only) from the moments of the matched sets.

    Args:
        p_bar, q_bar: (A, D) means of the source points and of their matches.
        cov: (A, D, D) ``sum_i (q_i - q_bar)(p_i - p_bar)^T``.
        transform: ``"paper"``, ``"se3"`` or ``"translation"``.
        method: ``"newton"``, ``"compiled"`` or ``"svd"``, as in :func:`procrustes` (no autograd here).

    Returns:
        ``(R (A, D, D), t (A, D))``, the same solution as :func:`procrustes`.
    """
    check_method(method, p_bar[..., :3])
    dim = p_bar.shape[-1]
    if transform == "translation":
        r = torch.eye(3, dtype=p_bar.dtype, device=p_bar.device).expand(p_bar.shape[:-1] + (3, 3))
        return _embed(r, q_bar[..., :3] - p_bar[..., :3], dim)
    cols = dim if transform == "paper" else 3
    pb, qb = p_bar[..., :cols], q_bar[..., :cols]
    if transform == "se3":
        m3 = cov[..., :3, :3]
        r = _polar_factor_svd(m3, True)[0] if method == "svd" else _special_rotation_fast(m3, method == "compiled")
    else:
        r = _polar_factor_svd(cov, False)[0]
    t = qb - (r @ pb.unsqueeze(-1)).squeeze(-1)
    return (r, t) if transform == "paper" else _embed(r, t, dim)


def apply_transform(points: torch.Tensor, rotation: torch.Tensor, translation: torch.Tensor) -> torch.Tensor:
    """``R p + t`` for every point.

    Args:
        points: (..., N, D).
        rotation: (..., D, D), broadcastable with the batch dims of ``points``.
        translation: (..., D).

    Returns:
        (..., N, D) transformed points.
    """
    return points @ rotation.mT + translation.unsqueeze(-2)


def to_homogeneous(rotation: torch.Tensor, translation: torch.Tensor) -> torch.Tensor:
    """Stack ``(R (..., D, D), t (..., D))`` into (..., D+1, D+1) homogeneous matrices."""
    dim = rotation.shape[-1]
    batch = torch.broadcast_shapes(rotation.shape[:-2], translation.shape[:-1])
    top = torch.cat([rotation.expand(batch + (dim, dim)), translation.expand(batch + (dim,)).unsqueeze(-1)], dim=-1)
    bottom = torch.zeros(batch + (1, dim + 1), dtype=rotation.dtype, device=rotation.device)
    bottom[..., 0, dim] = 1.0
    return torch.cat([top, bottom], dim=-2)
