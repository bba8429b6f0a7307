"""Shared preprocessing, the ``Descriptor`` base class and the registry.

A descriptor maps tactile frames in raw counts, (N, rows, cols), to a float
tensor (N, D). Every descriptor runs the same explicit preprocessing
(:func:`preprocess`): subtract the idle baseline, clip at 0, divide by the
full scale, optionally upsample (bicubic by default) and clip the bicubic
undershoot at 0. Subclasses only implement :meth:`Descriptor.compute` on the
preprocessed images (N, H, W), batched over N.
"""

from __future__ import annotations

import functools
import math
import warnings
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch import nn

from .._checks import integer

if TYPE_CHECKING:  # features do not import data at run time
    from ..data import Exploration

__all__ = [
    "Descriptor",
    "preprocess",
    "describe",
    "get_descriptor",
    "register_descriptor",
    "DESCRIPTORS",
    "upsampled_shape",
]

_MODES = ("bicubic", "bilinear", "nearest", "area")

# Frames handled per batched call inside ``describe`` (memory bound only).
_DESCRIBE_CHUNK = 65536


def positive_number(name: str, value: Any, expected: str = "a positive number") -> float:
    """``float(value)`` if it is finite and > 0, else a ValueError naming ``name``.

    Like every validator helper of the library it takes ``(name, value)``.
    The former order ``(value, name)`` is still accepted (``name`` not a
    string) with a DeprecationWarning.
    """
    if not isinstance(name, str) and isinstance(value, str):
        warnings.warn(
            "positive_number(value, name) is deprecated: pass (name, value)", DeprecationWarning, stacklevel=2
        )
        name, value = value, name
    out = real_number(name, value, expected)
    if not math.isfinite(out) or out <= 0:
        raise ValueError(f"{name}: expected {expected}, got {value!r}")
    return out


def real_number(name: str, value: Any, expected: str = "a real number") -> float:
    """``float(value)`` for a real number (or numeric string), else a ValueError naming ``name``.

    Bools are refused (``True`` is no count, factor or fraction). NaN and
    infinities pass: the caller decides on the range.
    """
    if isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name}: expected {expected}, got the bool {value!r}")
    try:
        return float(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: expected {expected}, got {value!r}") from exc


def _as_tensor(name: str, value: Any) -> torch.Tensor:
    return _as_tensor_unsigned(name, value)[0]


def _as_tensor_unsigned(name: str, value: Any, float_dtype: torch.dtype | None = None) -> tuple[torch.Tensor, bool]:
    """(tensor, True if the input's dtype cannot hold negative values or NaN).

    With ``float_dtype``, unsigned integer numpy input is converted straight
    to that floating dtype (one pass; exact for uint16 counts) instead of to
    a wider signed integer first.
    """
    unsigned = False
    if isinstance(value, torch.Tensor):
        t = value
        unsigned = t.dtype in (torch.uint8, torch.bool) or str(t.dtype) in (
            "torch.uint16",
            "torch.uint32",
            "torch.uint64",
        )
    else:
        try:
            arr = np.asarray(value)
        except Exception as exc:  # pragma: no cover - exotic inputs
            raise ValueError(f"{name}: cannot be converted to an array ({exc})") from exc
        if arr.dtype == object or not (np.issubdtype(arr.dtype, np.number) or arr.dtype == bool):
            raise ValueError(f"{name}: expected a numeric array, got dtype {arr.dtype}")
        unsigned = arr.dtype == bool or np.issubdtype(arr.dtype, np.unsignedinteger)
        if unsigned and arr.dtype != bool and float_dtype in (torch.float32, torch.float64):
            arr = arr.astype(np.float64 if float_dtype == torch.float64 else np.float32)
        elif arr.dtype in (np.uint16, np.uint32):
            arr = arr.astype(np.int64 if arr.dtype == np.uint32 else np.int32)
        elif arr.dtype == np.uint64:
            arr = arr.astype(np.float64)
        t = torch.from_numpy(np.ascontiguousarray(arr))
    if t.is_complex():
        raise ValueError(f"{name}: complex values are not tactile counts")
    return t, unsigned


def _check_counts(name: str, t: torch.Tensor, unsigned: bool = False) -> None:
    """Finite (floating input) and >= 0 (signed input); one pass each, none for unsigned input."""
    if t.numel() == 0 or unsigned or t.dtype in (torch.uint8, torch.bool):
        return
    if t.is_floating_point():
        d = t.detach()
        # one min/max pass: NaN propagates into min and max, +-inf shows in them
        mn, mx = torch.aminmax(d)
        if not (math.isfinite(float(mn)) and math.isfinite(float(mx))):
            raise ValueError(f"{name}: contains NaN or infinite values")
    else:
        mn = t.detach().min()
    if bool(mn < 0):
        raise ValueError(f"{name}: counts must be >= 0, found {float(mn)}")


def upsampled_shape(rows: int, cols: int, upsample: float = 1) -> tuple[int, int]:
    """(H, W) pixels of a (rows, cols) taxel frame after upsampling by ``upsample``.

    H = round(rows * upsample), W = round(cols * upsample) (at least 1).

    Args:
        rows, cols: taxels of the frame, integers >= 1.
        upsample: factor > 0 (finite; not a bool).

    Raises:
        ValueError: naming ``rows``, ``cols`` or ``upsample``.
    """
    rows, cols = integer("rows", rows, 1), integer("cols", cols, 1)
    f = real_number("upsample", upsample, "a positive factor")
    if not math.isfinite(f) or f <= 0:
        raise ValueError(f"upsample: expected a positive factor, got {upsample!r}")
    return max(1, int(round(rows * f))), max(1, int(round(cols * f)))


def preprocess(
    frames: np.ndarray | torch.Tensor,
    baseline: np.ndarray | torch.Tensor | None = None,
    full_scale: float = 4095,
    upsample: float = 1,
    mode: str = "bicubic",
    dtype: torch.dtype = torch.float32,
) -> torch.Tensor:
    """Baseline-subtract, clip, scale and optionally upsample tactile frames.

    Args:
        frames: (N, rows, cols) tactile images in counts (numpy or torch,
            any real dtype), >= 0 and finite; rows, cols >= 1 (N may be 0).
        baseline: None, (rows, cols) or (N, rows, cols) idle-load counts,
            subtracted from every frame (resp. frame-wise).
        full_scale: counts that map to 1.0 (4095 for the 12-bit WTS), > 0
            (a number, not a bool).
        upsample: integer or float factor > 0; the output is
            (N, round(rows * upsample), round(cols * upsample)). 1 = none.
        mode: ``torch.nn.functional.interpolate`` mode: "bicubic" (default),
            "bilinear", "nearest" or "area" (align_corners=False).
        dtype: floating dtype of the result (float32 default).

    Returns:
        (N, H, W) tensor: max(frames - baseline, 0) / full_scale, upsampled,
        with bicubic undershoot clipped at 0 (values are in [0, 1] for frames
        <= full_scale, up to a small bicubic overshoot above 1).
    """
    fd = dtype if isinstance(dtype, torch.dtype) else None
    f, f_unsigned = _as_tensor_unsigned("frames", frames, fd)
    if f.ndim != 3:
        raise ValueError(f"frames: expected shape (N, rows, cols), got {tuple(f.shape)}")
    if f.shape[1] < 1 or f.shape[2] < 1:
        raise ValueError(f"frames: expected at least 1 row and 1 column of taxels, got shape {tuple(f.shape)}")
    _check_counts("frames", f, f_unsigned)
    if not (isinstance(dtype, torch.dtype) and dtype.is_floating_point):
        raise ValueError(f"dtype: expected a floating torch dtype, got {dtype!r}")
    fs = positive_number("full_scale", full_scale, "a positive number of counts")
    if mode not in _MODES:
        raise ValueError(f"mode: expected one of {_MODES}, got {mode!r}")
    n, rows, cols = f.shape
    H, W = upsampled_shape(rows, cols, upsample)
    x = f.to(dtype)
    if baseline is not None:
        b, b_unsigned = _as_tensor_unsigned("baseline", baseline, fd)
        if b.ndim == 2:
            if tuple(b.shape) != (rows, cols):
                raise ValueError(
                    f"baseline: expected shape ({rows}, {cols}) or ({n}, {rows}, {cols}), got {tuple(b.shape)}"
                )
        elif b.ndim == 3:
            if tuple(b.shape) != (n, rows, cols):
                raise ValueError(
                    f"baseline: expected shape ({rows}, {cols}) or ({n}, {rows}, {cols}), got {tuple(b.shape)}"
                )
        else:
            raise ValueError(
                f"baseline: expected shape ({rows}, {cols}) or ({n}, {rows}, {cols}), got {tuple(b.shape)}"
            )
        _check_counts("baseline", b, b_unsigned)
        x = x - b.to(device=x.device, dtype=dtype)
    if x.requires_grad or (baseline is None and x.data_ptr() == f.data_ptr()):
        x = torch.clamp(x, min=0.0) / fs
    else:  # x is a fresh tensor: clip and scale it in place
        x = x.clamp_(min=0.0).div_(fs)
    return resample(x, H, W, mode)


def resample(x: torch.Tensor, H: int, W: int, mode: str = "bicubic") -> torch.Tensor:
    """The upsampling step of :func:`preprocess`: (N, rows, cols) -> (N, H, W).

    ``x`` holds already clipped and scaled images; the result is interpolated
    (align_corners=False) and clipped at 0. Returns ``x`` itself when
    (H, W) == (rows, cols).
    """
    n, rows, cols = x.shape
    if (H, W) == (rows, cols):
        return x
    if n == 0:
        return x.new_zeros((0, H, W))
    if mode in ("bicubic", "bilinear"):
        # separable: out = Ay @ x @ Ax^T with the exact 1-D interpolation
        # matrices of F.interpolate (same weights and border clamping),
        # two small batched matmuls instead of the per-pixel kernel
        Ay = _interp_matrix(rows, H, mode).to(device=x.device, dtype=x.dtype)
        Ax = _interp_matrix(cols, W, mode).to(device=x.device, dtype=x.dtype)
        x = torch.matmul(torch.matmul(Ay, x), Ax.T)
    else:
        x = torch.nn.functional.interpolate(x[:, None], size=(H, W), mode=mode)[:, 0]
    return torch.clamp(x, min=0.0) if x.requires_grad else x.clamp_(min=0.0)


@functools.lru_cache(maxsize=64)
def _interp_matrix(n_in: int, n_out: int, mode: str) -> torch.Tensor:
    """(n_out, n_in) float64 matrix M with M @ v == F.interpolate(v, n_out, mode) along one axis."""
    eye = torch.eye(n_in, dtype=torch.float64)[:, None, :, None]  # n_in impulses, (n_in, 1, n_in, 1)
    out = torch.nn.functional.interpolate(eye, size=(n_out, 1), mode=mode, align_corners=False)
    return out[:, 0, :, 0].T.contiguous()


class Descriptor(nn.Module):
    """Base class: frames in counts (N, rows, cols) -> descriptors (N, D).

    Subclasses set ``name`` and implement :meth:`compute` (preprocessed images
    (N, H, W) in ``compute_dtype`` -> (N, D)) and :meth:`output_dim`. A learned
    descriptor can hold an ``nn.Module`` encoder as an attribute and call it in
    ``compute``; gradients flow through :func:`preprocess`.

    Args:
        upsample: upsampling factor of the shared preprocessing, or None:
            chosen from the frame shape by the class's stated rule
            (:meth:`default_upsample`).
        mode: interpolation mode of the upsampling.
        dtype: dtype of the returned descriptors (float32 default).

    Sensor-dependent defaults: every geometric parameter left at None is
    derived from the frame shape (rows, cols) when frames arrive (see each
    class); :meth:`auto_candidates` lists the parameter sets that
    ``descriptor_params="auto"`` of the recognizers chooses from on the
    training folds.
    """

    #: registry name, e.g. "zernike"
    name: str = "descriptor"
    #: dtype the images are preprocessed into before ``compute``
    compute_dtype: torch.dtype = torch.float32
    #: (rows, cols) used by the ``dim`` property (the WTS 0614-34A pad)
    default_shape: tuple[int, int] = (14, 6)
    #: True when the descriptors are a fixed function of (parameters, frames), so that recognizers may share
    #: them inside :func:`iclap_torch.fit_cache.shared_fits`; False for descriptors with state loaded from
    #: elsewhere (a checkpoint that may change between calls)
    deterministic: bool = True
    #: True when each image's descriptor depends on that image only (no statistics over the batch), so that
    #: :func:`describe` may describe each distinct reading once (the test sets of a leave-one-out fold repeat
    #: each held-out reading about 12 times); equal to describing every row up to the rounding of batched
    #: matrix products, whose blocking depends on the batch
    per_image: bool = False
    #: True when moreover each image's descriptor is bit for bit the same whatever else is in the batch
    #: (tested for the registered descriptors that declare it)
    batch_invariant: bool = False

    def __init__(self, upsample: float | None = 1, mode: str = "bicubic", dtype: torch.dtype = torch.float32) -> None:
        super().__init__()
        if upsample is not None:
            upsampled_shape(1, 1, upsample)  # validates the factor
        if mode not in _MODES:
            raise ValueError(f"mode: expected one of {_MODES}, got {mode!r}")
        if not (isinstance(dtype, torch.dtype) and dtype.is_floating_point):
            raise ValueError(f"dtype: expected a floating torch dtype, got {dtype!r}")
        self.upsample = upsample
        self.mode = mode
        self.dtype = dtype

    # -- to implement -------------------------------------------------------
    def compute(self, images: torch.Tensor) -> torch.Tensor:
        """Descriptors of preprocessed images: (N, H, W) -> (N, D)."""
        raise NotImplementedError

    def output_dim(self, rows: int, cols: int) -> int:
        """D for frames of shape (rows, cols) (before upsampling)."""
        raise NotImplementedError

    def default_upsample(self, rows: int, cols: int) -> float:
        """Upsampling factor used for (rows, cols) frames when ``upsample`` is None (base rule: 1)."""
        return 1

    def upsample_for(self, rows: int, cols: int) -> float:
        """The upsampling factor applied to frames of shape (rows, cols)."""
        return self.upsample if self.upsample is not None else self.default_upsample(int(rows), int(cols))

    @classmethod
    def auto_candidates(cls, rows: int, cols: int) -> list[dict]:
        """Parameter sets (constructor kwargs) that ``descriptor_params="auto"`` compares for (rows, cols) frames.

        The base class has none to choose (``[{}]``: the defaults).
        """
        return [{}]

    # -- shared -------------------------------------------------------------
    @property
    def dim(self) -> int:
        """D for the default 14 x 6 pad (see :meth:`output_dim`)."""
        return int(self.output_dim(*self.default_shape))

    def preprocess(
        self,
        frames: np.ndarray | torch.Tensor,
        baseline: np.ndarray | torch.Tensor | None = None,
        full_scale: float = 4095,
    ) -> torch.Tensor:
        """This descriptor's preprocessing: (N, rows, cols) counts -> (N, H, W)."""
        up = self.upsample
        if up is None:
            shape = tuple(frames.shape) if hasattr(frames, "shape") else np.shape(frames)
            if len(shape) != 3:
                raise ValueError(f"frames: expected shape (N, rows, cols), got {shape}")
            up = self.default_upsample(int(shape[1]), int(shape[2]))
        return preprocess(frames, baseline, full_scale, upsample=up, mode=self.mode, dtype=self.compute_dtype)

    def forward(
        self,
        frames: np.ndarray | torch.Tensor,
        baseline: np.ndarray | torch.Tensor | None = None,
        full_scale: float = 4095,
    ) -> torch.Tensor:
        """Descriptors of tactile frames.

        Args:
            frames: (N, rows, cols) counts (numpy or torch).
            baseline: None, (rows, cols) or (N, rows, cols) idle counts.
            full_scale: counts mapped to 1.0.

        Returns:
            (N, D) tensor in ``self.dtype``.
        """
        images = self.preprocess(frames, baseline, full_scale)
        n = images.shape[0]
        if n == 0:
            rows, cols = _as_tensor("frames", frames).shape[1:]
            return torch.zeros((0, self.output_dim(rows, cols)), dtype=self.dtype)
        out = self.compute(images).to(self.dtype)
        if out.dtype == torch.float16 and not bool(torch.isfinite(out).all()):  # moments overflow float16's 65504
            raise ValueError(f"dtype: {self.dtype} cannot hold these descriptors (values above 65504); use float32")
        return out

    def extra_repr(self) -> str:
        return f"upsample={self.upsample}, mode={self.mode!r}"


DESCRIPTORS: dict[str, type] = {}

# descriptors living in modules that are imported only when first asked for
_LAZY_MODULES = {"learned": "iclap_torch.features.learned"}


def register_descriptor(name: str, cls: type) -> type:
    """Register a Descriptor subclass under ``name`` (for :func:`get_descriptor`).

    Re-registering a name replaces the entry. Returns ``cls``.
    """
    if not isinstance(name, str) or not name:
        raise ValueError(f"name: expected a non-empty string, got {name!r}")
    if not (isinstance(cls, type) and issubclass(cls, Descriptor)):
        raise ValueError(f"cls: expected a Descriptor subclass, got {cls!r}")
    DESCRIPTORS[name] = cls
    return cls


def get_descriptor(name: str | Descriptor, **params: Any) -> Descriptor:
    """Build a descriptor by registry name, e.g. ``get_descriptor("zernike", degree=8)``.

    Args:
        name: "tactile_sift", "zernike", "hu", "raw" (or a registered name),
            or an already-built :class:`Descriptor` (returned as is; then
            ``params`` must be empty).
        **params: constructor arguments of the descriptor class.

    Returns:
        the descriptor (an ``nn.Module``).
    """
    if isinstance(name, Descriptor):
        if params:
            raise ValueError(f"params: cannot apply {sorted(params)} to an already-built descriptor")
        return name
    if isinstance(name, str) and name not in DESCRIPTORS and name in _LAZY_MODULES:
        import importlib

        importlib.import_module(_LAZY_MODULES[name])  # registers itself on import
    if not isinstance(name, str) or name not in DESCRIPTORS:
        raise ValueError(f"name: unknown descriptor {name!r}; known: {sorted(DESCRIPTORS)}")
    return DESCRIPTORS[name](**params)


def describe(
    descriptor: str | Descriptor, explorations: Sequence[Exploration], full_scale: float = 4095
) -> torch.Tensor:
    """Descriptors of all readings of several explorations, in order.

    Args:
        descriptor: a :class:`Descriptor` or a registry name.
        explorations: list of ``iclap_torch.data.Exploration`` (frames
            (T_i, rows, cols) counts, each with its own baseline or None).
        full_scale: counts mapped to 1.0.

    Returns:
        (sum_i T_i, D) tensor: exploration 0's readings first. One batched
        descriptor call per chunk of up to 65536 frames.

    Raises:
        TypeError: ``explorations`` is no sequence of explorations (e.g. None,
            a single Exploration, or a list holding a bare frames array).
        ValueError: no explorations, or frames of different (rows, cols).
    """
    desc = get_descriptor(descriptor)
    if explorations is None or isinstance(explorations, (str, bytes, np.ndarray, torch.Tensor)):
        raise TypeError(f"explorations: expected a sequence of Exploration, got {type(explorations).__name__}")
    try:
        exps = list(explorations)
    except TypeError:
        raise TypeError(
            f"explorations: expected a sequence of Exploration, got {type(explorations).__name__}"
        ) from None
    if not exps:
        raise ValueError("explorations: expected at least one Exploration")
    for i, e in enumerate(exps):
        # duck-typed (features do not import data at run time): an Exploration's frames and baseline
        if not (hasattr(e, "frames") and hasattr(e, "baseline") and hasattr(e, "__len__")):
            raise TypeError(f"explorations[{i}]: expected an Exploration, got {type(e).__name__}")
    shapes = {tuple(e.frames.shape[1:]) for e in exps}
    if len(shapes) != 1:
        raise ValueError(f"explorations: frames have different (rows, cols) shapes {sorted(shapes)}")
    ((rows, cols),) = shapes
    frames = np.concatenate([e.frames for e in exps], axis=0)
    base = np.concatenate(
        [
            np.broadcast_to(
                e.baseline if e.baseline is not None else np.zeros((rows, cols), np.uint16), (len(e), rows, cols)
            )
            for e in exps
        ],
        axis=0,
    )
    n = frames.shape[0]
    if getattr(desc, "per_image", False) and n > 1:
        first, inverse = _distinct_readings(frames, base)
        if len(first) < n:  # each distinct reading described once (bit-identical when batch_invariant)
            return _describe_chunked(desc, frames[first], base[first], full_scale)[torch.from_numpy(inverse)]
    return _describe_chunked(desc, frames, base, full_scale)


def _describe_chunked(desc: Descriptor, frames: np.ndarray, base: np.ndarray, full_scale: float) -> torch.Tensor:
    n = frames.shape[0]
    if n <= _DESCRIBE_CHUNK:
        return desc(frames, base, full_scale)
    return torch.cat(
        [
            desc(frames[i : i + _DESCRIBE_CHUNK], base[i : i + _DESCRIBE_CHUNK], full_scale)
            for i in range(0, n, _DESCRIBE_CHUNK)
        ]
    )


def _distinct_readings(frames: np.ndarray, base: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(first (U,) indices of the distinct (frame, baseline) pairs in order of appearance, inverse (N,) int64
    with ``rows[first][inverse] == rows``) of frames and baselines (N, rows, cols)."""
    n = frames.shape[0]
    common = np.result_type(frames.dtype, base.dtype)  # a baseline of 256 must not wrap to 0 in uint8 frames
    rows = np.ascontiguousarray(
        np.concatenate(
            [frames.reshape(n, -1).astype(common, copy=False), base.reshape(n, -1).astype(common, copy=False)], axis=1
        )
    )
    keys = rows.view(np.dtype((np.void, rows.dtype.itemsize * rows.shape[1]))).ravel()
    _, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")  # unique ids in order of first appearance
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return first[order], rank[inverse.reshape(-1)].astype(np.int64)
