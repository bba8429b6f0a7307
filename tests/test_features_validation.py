"""Bad inputs to the Zernike descriptor raise errors that name the argument; its largest degree stays accurate."""

from __future__ import annotations

import numpy as np
import pytest
import torch


@pytest.mark.parametrize("degree", [-1, 31, 200, 2.0, True])
def test_zernike_degree_is_bounded(degree):
    from iclap_torch.features import ZernikeMoments
    from iclap_torch.features.zernike import zernike_moments

    with pytest.raises(ValueError, match="degree"):
        ZernikeMoments(degree=degree)
    with pytest.raises(ValueError, match="degree"):
        zernike_moments(torch.rand(2, 14, 6, dtype=torch.float64), 7.0, degree)


@pytest.mark.parametrize(
    ("args", "match"),
    [
        ((torch.rand(14, 6), 7.0), "images"),
        ((torch.rand(2, 0, 6), 7.0), "images"),
        ((torch.randint(0, 9, (2, 14, 6)), 7.0), "images"),
        ((torch.rand(2, 14, 6), 0.0), "radius"),
        ((torch.rand(2, 14, 6), float("inf")), "radius"),
        ((torch.rand(2, 14, 6), 7.0, 8, torch.zeros(3, 2)), "centroid"),
    ],
)
def test_zernike_moments_rejects(args, match):
    from iclap_torch.features.zernike import zernike_moments

    with pytest.raises(ValueError, match=match):
        zernike_moments(*args)


def test_zernike_at_the_largest_degree_agrees_with_mahotas():
    mahotas = pytest.importorskip("mahotas")
    from iclap_torch.features.zernike import MAX_DEGREE, zernike_moments

    rng = np.random.default_rng(0)
    imgs = rng.random((3, 14, 6)) * 4095
    imgs[:, 3:8, 2:5] += 3000
    ours = zernike_moments(torch.tensor(imgs), 7.0, MAX_DEGREE).numpy()
    ref = np.array([mahotas.features.zernike_moments(im, 7.0, MAX_DEGREE) for im in imgs])
    assert np.abs(ours - ref).max() < 1e-6
