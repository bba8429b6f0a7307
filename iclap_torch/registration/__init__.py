"""Registration: batched, differentiable ICP of every (source, target) pair.

``batched_icp`` registers B padded source clouds against M padded target
clouds in one call; ``reference_icp`` is the per-pair numpy/scipy reference
with the same iteration rules.
"""

from ._fused_nn import build_in_background as build_kernel_in_background
from .alignment import TRANSFORMS, apply_transform, orthogonal_polar_factor, procrustes, to_homogeneous
from .errors import normalize_errors
from .icp import ICPResult, batched_icp, select_best_hypothesis, yaw_hypotheses
from .knn import nearest_neighbors
from .reference import ReferenceICPResult, reference_alignment, reference_icp

__all__ = [
    "build_kernel_in_background",
    "TRANSFORMS",
    "ICPResult",
    "batched_icp",
    "yaw_hypotheses",
    "select_best_hypothesis",
    "normalize_errors",
    "procrustes",
    "orthogonal_polar_factor",
    "apply_transform",
    "to_homogeneous",
    "nearest_neighbors",
    "ReferenceICPResult",
    "reference_icp",
    "reference_alignment",
]
