"""Bad inputs to the active-touch entropy and the pose interpolation raise errors naming the argument."""

from __future__ import annotations

import numpy as np
import pytest

from iclap_torch.active.policies import entropy
from iclap_torch.sensors.poses import slerp


@pytest.mark.parametrize("p", [[0.5, -0.5, 1.0], [np.nan, 1.0], [np.inf, 0.0]])
def test_entropy_rejects_non_probabilities(p):
    with pytest.raises(ValueError, match="p: probabilities"):
        entropy(np.asarray(p))


def test_entropy_known_values():
    assert entropy(np.array([1.0, 0.0])) == 0.0
    assert np.isclose(entropy(np.full(4, 0.25)), np.log(4))
    assert np.allclose(entropy(np.array([[0.5, 1.0], [0.5, 0.0]]), axis=0), [np.log(2), 0.0])


Q = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])


@pytest.mark.parametrize(
    ("q0", "q1", "w", "name"),
    [
        (Q[:, :3], Q[:, :3], np.zeros(2), "q0"),
        (Q, Q[:1], np.zeros(2), "q1"),
        (Q, Q, np.array([0.5, 5.0]), "w"),
        (Q, Q, np.zeros(3), "w"),
    ],
)
def test_slerp_rejects(q0, q1, w, name):
    with pytest.raises(ValueError, match=name):
        slerp(q0, q1, w)


def test_slerp_halfway_is_the_half_angle():
    q0 = np.array([[1.0, 0.0, 0.0, 0.0]])
    q1 = np.array([[np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)]])  # 90 degrees about z
    half = slerp(q0, q1, np.array([0.5]))
    assert np.allclose(half, [[np.cos(np.pi / 8), 0.0, 0.0, np.sin(np.pi / 8)]])
