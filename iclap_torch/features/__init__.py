"""Tactile descriptors: shared preprocessing, Raw/Hu/Zernike moments, Tactile-SIFT.

desc = get_descriptor("zernike", degree=8)       # an nn.Module
X = desc(frames, baseline, full_scale=4095)       # (N, rows, cols) counts -> (N, D)
X = describe(desc, explorations)                  # (sum T_i, D), per-exploration baselines
"""

from .base import DESCRIPTORS, Descriptor, describe, get_descriptor, preprocess, register_descriptor, upsampled_shape
from .moments import HuMoments, RawMoments
from .sift import TactileSIFT
from .zernike import ZernikeMoments

__all__ = [
    "Descriptor",
    "preprocess",
    "describe",
    "get_descriptor",
    "register_descriptor",
    "DESCRIPTORS",
    "upsampled_shape",
    "RawMoments",
    "HuMoments",
    "ZernikeMoments",
    "TactileSIFT",
]
