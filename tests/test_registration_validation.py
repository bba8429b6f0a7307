"""Bad inputs to the registration's public functions raise errors that name the argument (before any work)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from iclap_torch.registration import (
    batched_icp,
    nearest_neighbors,
    orthogonal_polar_factor,
    procrustes,
    reference_alignment,
    reference_icp,
)

GEN = torch.Generator().manual_seed(0)
Q = torch.randn(6, 3, generator=GEN)
P = torch.randn(9, 3, generator=GEN)


@pytest.mark.parametrize(
    ("query", "target", "exc", "match"),
    [
        ([[0.0, 0.0, 0.0]], P, TypeError, "query: expected a torch.Tensor"),
        (Q, None, TypeError, "target: expected a torch.Tensor"),
        (Q.to(torch.int64), P, ValueError, "query: expected dtype float32 or float64, got torch.int64"),
        (Q.half(), P.half(), ValueError, r"query: .*float16 \(convert with .float\(\)\)"),
        (Q, P.to(torch.complex64), ValueError, "target: expected dtype float32 or float64"),
        (Q, P.double(), ValueError, "target: expected query's dtype and device"),
        (Q, torch.cat([P[:4], torch.tensor([[float("nan"), 0.0, 0.0]])]), ValueError, "target: points contain NaN"),
        (torch.cat([Q, torch.tensor([[0.0, float("inf"), 0.0]])]), P, ValueError, "query: points contain NaN or Inf"),
    ],
)
def test_nearest_neighbors_rejects(query, target, exc, match):
    with pytest.raises(exc, match=match):
        nearest_neighbors(query, target)


@pytest.mark.parametrize("budget", ["1", 0, -1.0, True, float("nan")])
def test_nearest_neighbors_rejects_a_bad_budget(budget):
    with pytest.raises(ValueError, match="memory_budget_mb"):
        nearest_neighbors(Q, P, memory_budget_mb=budget)


def test_nearest_neighbors_still_answers_good_input():
    d, i = nearest_neighbors(Q.double(), P.double())
    brute = torch.cdist(Q.double(), P.double()) ** 2
    assert torch.equal(i, brute.argmin(1)) and torch.allclose(d, brute.min(1).values)


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16, torch.int32])
@pytest.mark.parametrize("engine", ["auto", "torch"])
def test_batched_icp_rejects_dtypes_it_cannot_solve(dtype, engine):
    with pytest.raises(ValueError, match="source: expected a float32 or float64 tensor"):
        batched_icp(Q[None].to(dtype), P[None].to(dtype), engine=engine)


@pytest.mark.parametrize(
    ("source", "target", "weights", "exc", "match"),
    [
        (Q.tolist(), Q, None, TypeError, "source: expected a torch.Tensor"),
        (Q.half(), Q.half(), None, ValueError, "source: expected dtype float32 or float64"),
        (Q.to(torch.int64), Q.to(torch.int64), None, ValueError, "source: expected dtype"),
        (Q, Q.double(), None, ValueError, "target: expected source's dtype and device"),
        (Q, Q, [1.0] * 6, TypeError, "weights: expected a torch.Tensor or None"),
        (Q, Q, torch.ones(5), ValueError, r"weights: expected shape \(6,\)"),
    ],
)
def test_procrustes_rejects(source, target, weights, exc, match):
    with pytest.raises(exc, match=match):
        procrustes(source, target, weights)


@pytest.mark.parametrize(
    ("m", "exc", "match"),
    [
        ([[1.0, 0.0], [0.0, 1.0]], TypeError, "m: expected a torch.Tensor"),
        (torch.eye(3, dtype=torch.int64), ValueError, "m: expected dtype float32 or float64"),
        (torch.ones(3, 2), ValueError, "m: expected"),
    ],
)
def test_orthogonal_polar_factor_rejects(m, exc, match):
    with pytest.raises(exc, match=match):
        orthogonal_polar_factor(m)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"init": np.eye(3)}, r"init: expected a \(4, 4\) homogeneous matrix"),
        ({"init": (np.eye(3), np.zeros(2))}, r"init: expected R \(3, 3\) and t \(3,\)"),
        ({"init": (np.eye(3), np.zeros(3), 1)}, "init: expected a pair"),
        ({"init": np.full((4, 4), np.nan)}, "init: contains NaN"),
        ({"max_iterations": -1}, "max_iterations"),
        ({"max_iterations": 1.5}, "max_iterations"),
        ({"max_iterations": None}, "max_iterations"),
        ({"tolerance": float("nan")}, "tolerance"),
        ({"relative_tolerance": -1.0}, "relative_tolerance"),
    ],
)
def test_reference_icp_rejects(kwargs, match):
    with pytest.raises(ValueError, match=match):
        reference_icp(Q.numpy(), P.numpy(), **kwargs)


def test_reference_icp_rejects_non_finite_points_and_still_runs():
    bad = P.numpy().copy()
    bad[2, 1] = np.nan
    with pytest.raises(ValueError, match="target: points contain NaN"):
        reference_icp(Q.numpy(), bad)
    with pytest.raises(ValueError, match="source: points contain NaN"):
        reference_icp(np.where(np.arange(18).reshape(6, 3) == 4, np.inf, Q.numpy()), P.numpy())
    ok = reference_icp(Q.numpy(), P.numpy(), max_iterations=0)
    assert ok.iterations == 0 and np.array_equal(ok.rotation, np.eye(3))


@pytest.mark.parametrize(
    ("p", "q", "transform", "match"),
    [
        (Q.numpy(), Q.numpy(), "foo", "transform: expected one of"),
        (Q.numpy()[:, :2], Q.numpy()[:, :2], "se3", "transform: 'se3' acts on x, y, z"),
        (Q.numpy(), Q.numpy()[:5], "se3", r"q: expected the shape of p \(6, 3\)"),
        (np.zeros((0, 3)), np.zeros((0, 3)), "se3", r"p: expected \(N >= 1, D\)"),
        (np.zeros(3), np.zeros(3), "se3", r"p: expected \(N >= 1, D\)"),
    ],
)
def test_reference_alignment_rejects(p, q, transform, match):
    with pytest.raises(ValueError, match=match):
        reference_alignment(p, q, transform)


def test_reference_alignment_recovers_a_known_motion():
    rot = torch.linalg.qr(torch.randn(3, 3, generator=GEN, dtype=torch.float64)).Q
    rot = rot * torch.linalg.det(rot)  # a rotation
    t = torch.tensor([1.0, -2.0, 0.5], dtype=torch.float64)
    p = Q.double()
    r_est, t_est = reference_alignment(p.numpy(), (p @ rot.T + t).numpy(), "se3")
    assert np.allclose(r_est, rot.numpy(), atol=1e-10) and np.allclose(t_est, t.numpy(), atol=1e-10)


def test_normalize_errors_known_answer_and_bad_entries():
    from iclap_torch.registration import normalize_errors

    e = torch.tensor([[3.0, 4.0], [0.0, 0.0]], requires_grad=True)
    out = normalize_errors(e)
    torch.testing.assert_close(out, torch.tensor([[0.6, 0.8], [0.0, 0.0]]))  # unit rows; a zero row stays zero
    out.sum().backward()  # differentiable
    assert e.grad is not None and torch.isfinite(e.grad).all()
    for bad, what in ((-1.0, "-1.0"), (float("nan"), "nan"), (float("inf"), "inf")):
        x = torch.ones(2, 3)
        x[1, 2] = bad
        with pytest.raises(ValueError, match=rf"errors: .*{what}.* \(query 1, model 2\)"):
            normalize_errors(x)
    with pytest.raises(ValueError, match="errors: expected a \\(B, M\\) tensor"):
        normalize_errors(torch.ones(3))
