"""Learned tactile features: a small CNN encoder and its Descriptor wrapper.

``TactileEncoder`` maps preprocessed tactile images (N, rows, cols) in [0, 1]
(baseline subtracted, clipped, divided by the full scale: the semantics of
:func:`iclap_torch.features.preprocess`) to embeddings (N, E). It is trained
end to end through the differentiable iCLAP loss of
:mod:`iclap_torch.training`.

``LearnedDescriptor(checkpoint=PATH)`` (registry name ``"learned"``) loads a
trained encoder from a checkpoint and behaves like every hand-made
descriptor, so ``ICLAPRecognizer(descriptor="learned",
descriptor_params={"checkpoint": PATH})`` works and saves/loads (the
parameters are plain JSON).

Checkpoint format (written by :func:`save_checkpoint`): ``PATH`` is a
``torch.save`` file holding only tensors, numbers, strings, lists and dicts
(loadable with ``torch.load(weights_only=True)``): ``{"encoder": state_dict,
"step": int, ...}``; ``PATH.json`` beside it holds the encoder configuration
(``{"encoder": {...TactileEncoder kwargs}, ...}``) plus free metadata (fold,
training explorations, training settings).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any, cast

import torch
from torch import nn

from .base import Descriptor, register_descriptor

__all__ = [
    "TactileEncoder",
    "LearnedDescriptor",
    "augment_images",
    "save_checkpoint",
    "load_checkpoint",
    "checkpoint_config_path",
]


def _positive_int(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name}: expected an integer >= 1, got {value!r}")
    return int(value)


class TactileEncoder(nn.Module):
    """Small convolutional encoder of tactile images.

    Architecture: [conv 3x3 (padding 1) -> ReLU] per entry of ``channels``,
    with a 2 x 2 max-pool after the second convolution (when the image is at
    least 2 x 2), then a linear layer on the flattened map -> ReLU -> linear
    to ``embedding_dim``. With the defaults (channels (8, 16, 16), hidden 32,
    E = 16) on the 14 x 6 pad: about 14k parameters.

    Args:
        embedding_dim: E, size of the output embedding.
        channels: output channels of the convolutions (1 to 4 layers).
        hidden: width of the hidden linear layer.
        rows, cols: image shape (14 x 6 for the WTS 0614-34A; no upsampling).
        input_gain: images are multiplied by this before the first
            convolution (typical contact images peak well below full scale).
    """

    in_scale: torch.Tensor  # buffers (register_buffer), declared for the type checker
    out_mean: torch.Tensor
    out_scale: torch.Tensor
    input_gain: float

    def __init__(
        self,
        embedding_dim: int = 16,
        channels: Sequence[int] = (8, 16, 16),
        hidden: int = 32,
        rows: int = 14,
        cols: int = 6,
        input_gain: float = 4.0,
    ) -> None:
        super().__init__()
        self.embedding_dim = _positive_int("embedding_dim", embedding_dim)
        chans = [int(c) for c in channels]
        if not 1 <= len(chans) <= 4 or min(chans) < 1:
            raise ValueError(f"channels: expected 1 to 4 positive channel counts, got {channels!r}")
        self.channels = tuple(chans)
        self.hidden = _positive_int("hidden", hidden)
        self.rows = _positive_int("rows", rows)
        self.cols = _positive_int("cols", cols)
        g = float(input_gain)
        if not (math.isfinite(g) and g > 0):
            raise ValueError(f"input_gain: expected a positive number, got {input_gain!r}")
        self.input_gain = g
        layers: list[nn.Module] = []
        c_in, h, w = 1, self.rows, self.cols
        for i, c in enumerate(chans):
            layers += [nn.Conv2d(c_in, c, 3, padding=1), nn.ReLU()]
            if i == 1 and h >= 2 and w >= 2:
                layers.append(nn.MaxPool2d(2))
                h, w = h // 2, w // 2
            c_in = c
        self.features = nn.Sequential(*layers)
        self.head = nn.Sequential(
            nn.Flatten(), nn.Linear(c_in * h * w, self.hidden), nn.ReLU(), nn.Linear(self.hidden, self.embedding_dim)
        )
        for m in self.modules():
            if isinstance(m, (nn.Conv2d, nn.Linear)):
                nn.init.kaiming_normal_(m.weight, nonlinearity="relu")
                nn.init.zeros_(cast(torch.Tensor, m.bias))  # both layer types are built with a bias
        # fixed input / output standardisation (set by calibrate): unit scale at the start
        self.register_buffer("in_scale", torch.ones(()))
        self.register_buffer("out_mean", torch.zeros(self.embedding_dim))
        self.register_buffer("out_scale", torch.ones(self.embedding_dim))

    @torch.no_grad()
    def calibrate(self, images: torch.Tensor) -> TactileEncoder:
        """Set the fixed output standardisation from images (N, rows, cols): zero mean, unit std.

        Called once at initialisation (before training) so that the
        embeddings, the codebook and Adam's steps share one unit scale.
        """
        if not isinstance(images, torch.Tensor) or images.ndim != 3 or images.shape[0] < 2:
            raise ValueError("images: calibration needs a tensor (N >= 2, rows, cols)")
        self.out_mean.zero_()
        self.out_scale.fill_(1.0)
        x = images.to(self.in_scale.dtype) * self.input_gain
        self.in_scale.fill_(float(torch.clamp(x.std(), min=1e-6)))
        f = self(images)
        self.out_mean.copy_(f.mean(0))
        self.out_scale.copy_(torch.clamp(f.std(0), min=1e-6))
        return self

    def config(self) -> dict:
        """Constructor arguments as plain JSON (``TactileEncoder(**enc.config())`` rebuilds it)."""
        return {
            "embedding_dim": self.embedding_dim,
            "channels": list(self.channels),
            "hidden": self.hidden,
            "rows": self.rows,
            "cols": self.cols,
            "input_gain": self.input_gain,
        }

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """Embeddings of preprocessed images.

        Args:
            images: (N, rows, cols) float tensor, preprocessed counts in [0, 1]
                (see :func:`iclap_torch.features.preprocess`).

        Returns:
            (N, E) float tensor in the dtype of the parameters.
        """
        if not isinstance(images, torch.Tensor) or images.ndim != 3:
            shape = tuple(images.shape) if isinstance(images, torch.Tensor) else type(images).__name__
            raise ValueError(f"images: expected a tensor (N, {self.rows}, {self.cols}), got {shape}")
        if tuple(images.shape[1:]) != (self.rows, self.cols):
            raise ValueError(f"images: expected shape (N, {self.rows}, {self.cols}), got {tuple(images.shape)}")
        p = next(self.parameters())
        x = images.to(device=p.device, dtype=p.dtype)[:, None] * (self.input_gain / self.in_scale)
        return (self.head(self.features(x)) - self.out_mean) / self.out_scale


def augment_images(images: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
    """Random pad-symmetry augmentation: 180-degree rotation and/or left-right flip per image.

    These are the symmetries of the rectangular 14 x 6 pad (a 90-degree turn
    would change its shape), so a contact seen with the pad turned over looks
    like one of these.

    Args:
        images: (N, H, W) tensor.
        generator: optional torch Generator (CPU) for reproducibility.

    Returns:
        (N, H, W) tensor (differentiable; a new tensor).
    """
    if not isinstance(images, torch.Tensor) or images.ndim != 3:
        raise ValueError("images: expected a tensor (N, H, W)")
    n = images.shape[0]
    r = torch.randint(0, 2, (n,), generator=generator).to(images.device).bool()
    f = torch.randint(0, 2, (n,), generator=generator).to(images.device).bool()
    x = torch.where(r[:, None, None], images.flip(1, 2), images)
    return torch.where(f[:, None, None], x.flip(2), x)


def checkpoint_config_path(path: str | os.PathLike) -> Path:
    """The JSON sidecar of a checkpoint: ``PATH.json`` (e.g. ``step_100.pt.json``)."""
    p = Path(path)
    return p.with_name(p.name + ".json")


def _check_weights_only(value, where: str = "state") -> None:
    if isinstance(value, torch.Tensor) or value is None or isinstance(value, (bool, int, float, str)):
        return
    if isinstance(value, dict):
        for k, v in value.items():
            if not isinstance(k, (str, int)):
                raise ValueError(f"{where}: key {k!r} is not a string or integer")
            _check_weights_only(v, f"{where}[{k!r}]")
        return
    if isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            _check_weights_only(v, f"{where}[{i}]")
        return
    raise ValueError(
        f"{where}: {type(value).__name__} is not weights_only-safe (tensors, numbers, strings, lists, dicts)"
    )


def save_checkpoint(
    path: str | os.PathLike, encoder: TactileEncoder, state: dict | None = None, config: dict | None = None
) -> Path:
    """Write a checkpoint: ``PATH`` (torch, weights_only-safe) and ``PATH.json``.

    Args:
        path: file to write (parent folders are created); written atomically
            (temporary file + rename).
        encoder: the :class:`TactileEncoder` whose ``state_dict`` is saved
            under ``"encoder"``.
        state: further weights_only-safe entries (e.g. ``"centers"`` (k, E),
            ``"step"``, ``"optimizer"`` state).
        config: JSON-serialisable metadata; ``"encoder"`` is set to
            ``encoder.config()``.

    Returns:
        the checkpoint path.
    """
    if not isinstance(encoder, TactileEncoder):
        raise ValueError(f"encoder: expected a TactileEncoder, got {type(encoder).__name__}")
    payload: dict[str, Any] = {"encoder": {k: v.detach().cpu() for k, v in encoder.state_dict().items()}}
    for k, v in (state or {}).items():
        if k == "encoder":
            raise ValueError("state: the key 'encoder' is reserved")
        payload[k] = v.detach().cpu() if isinstance(v, torch.Tensor) else v
    _check_weights_only(payload)
    meta = dict(config or {})
    meta["encoder"] = encoder.config()
    try:
        text = json.dumps(meta, indent=1, sort_keys=True)
    except TypeError as exc:
        raise ValueError(f"config: not JSON-serialisable ({exc})") from exc
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    torch.save(payload, tmp)
    cfg_path = checkpoint_config_path(path)
    cfg_tmp = cfg_path.with_name(f".{cfg_path.name}.tmp")
    cfg_tmp.write_text(text)
    cfg_tmp.replace(cfg_path)
    tmp.replace(path)
    return path


def load_checkpoint(
    path: str | os.PathLike, map_location: str | torch.device = "cpu"
) -> tuple[TactileEncoder, dict, dict]:
    """Read a checkpoint written by :func:`save_checkpoint`.

    Args:
        path: checkpoint file (its ``PATH.json`` must exist beside it).
        map_location: ``torch.load`` map_location.

    Returns:
        (encoder in eval mode, the full payload dict (tensors on
        ``map_location``), the JSON config dict).
    """
    path = Path(path)
    cfg_path = checkpoint_config_path(path)
    if not path.is_file():
        raise ValueError(f"checkpoint: no file at {path}")
    if not cfg_path.is_file():
        raise ValueError(f"checkpoint: missing its JSON config {cfg_path}")
    config = json.loads(cfg_path.read_text())
    if "encoder" not in config:
        raise ValueError(f"checkpoint: {cfg_path} has no 'encoder' entry")
    payload = torch.load(path, map_location=map_location, weights_only=True)
    if not isinstance(payload, dict) or "encoder" not in payload:
        raise ValueError(f"checkpoint: {path} holds no 'encoder' state_dict")
    enc = TactileEncoder(**config["encoder"])
    try:
        enc.load_state_dict(payload["encoder"])
    except RuntimeError as exc:  # the JSON config and the weights disagree (edited or mixed files)
        raise ValueError(f"checkpoint: {path}: its weights do not match its config {cfg_path} ({exc})") from None
    enc.eval()
    return enc, payload, config


class LearnedDescriptor(Descriptor):
    """A trained :class:`TactileEncoder` as a descriptor (registry name ``"learned"``).

    The encoder's parameters are frozen (``requires_grad=False``): this is the
    inference form; training uses the encoder module directly.

    Args:
        checkpoint: path of a checkpoint written by :func:`save_checkpoint`
            (e.g. by ``experiments/train_features.py``).
        dtype: dtype of the returned descriptors.

    ``descriptor(frames, baseline, full_scale)`` : (N, rows, cols) counts ->
    (N, E), with the shared preprocessing (baseline subtraction, clip at 0,
    / full_scale; no upsampling).
    """

    name = "learned"
    deterministic = False  # its weights come from a file that training may rewrite

    def __init__(self, checkpoint: str, dtype: torch.dtype = torch.float32) -> None:
        super().__init__(upsample=1, mode="bicubic", dtype=dtype)
        if not isinstance(checkpoint, (str, Path)):
            raise ValueError(f"checkpoint: expected a path, got {checkpoint!r}")
        self.checkpoint = str(checkpoint)
        enc, _, config = load_checkpoint(self.checkpoint)
        for p in enc.parameters():
            p.requires_grad_(False)
        self.encoder = enc
        self.config = config
        self.default_shape = (enc.rows, enc.cols)

    def compute(self, images: torch.Tensor) -> torch.Tensor:
        """(N, rows, cols) preprocessed images -> (N, E) embeddings."""
        self.output_dim(*images.shape[1:])  # frames of another sensor: the error names the checkpoint's shape
        with torch.no_grad():
            return self.encoder(images)

    def output_dim(self, rows: int, cols: int) -> int:
        if (int(rows), int(cols)) != (self.encoder.rows, self.encoder.cols):
            raise ValueError(
                f"frames: the encoder of {self.checkpoint} was trained on ({self.encoder.rows}, {self.encoder.cols}) "
                f"frames, got ({rows}, {cols})"
            )
        return self.encoder.embedding_dim

    def extra_repr(self) -> str:
        return f"checkpoint={self.checkpoint!r}"


register_descriptor("learned", LearnedDescriptor)
