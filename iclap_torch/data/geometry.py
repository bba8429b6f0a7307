"""Small geometry helpers shared by the data, simulator, sensors and plotting code."""

from __future__ import annotations

import numpy as np

__all__ = ["quaternion_to_matrix"]


def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    """Unit quaternions (N, 4) (w, x, y, z) -> rotation matrices (N, 3, 3) (normalised first).

    Raises:
        ValueError: naming ``q``: not of shape (N, 4), or a zero, NaN or
            infinite quaternion (no rotation to normalise to).
    """
    q = np.asarray(q, dtype=np.float64)
    if q.ndim != 2 or q.shape[1] != 4:
        raise ValueError(f"q: expected shape (N, 4) quaternions (w, x, y, z), got {q.shape}")
    nq = np.linalg.norm(q, axis=1, keepdims=True)
    ok = (nq[:, 0] > 1e-12) & (nq[:, 0] < np.inf)  # NaN fails both
    if not ok.all():
        bad = int(np.flatnonzero(~ok)[0])
        raise ValueError(f"q: quaternion {bad} is zero, NaN or infinite ({q[bad].tolist()})")
    q = q / nq
    w, x, y, z = q.T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], 1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], 1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], 1),
        ],
        axis=1,
    )
