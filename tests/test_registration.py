"""Tests of iclap_torch.registration: batched ICP against the per-pair numpy/scipy reference."""

from __future__ import annotations

import math
import shutil

import numpy as np
import pytest
import torch

from iclap_torch.registration import (
    TRANSFORMS,
    ICPResult,
    apply_transform,
    batched_icp,
    nearest_neighbors,
    orthogonal_polar_factor,
    procrustes,
    reference_alignment,
    reference_icp,
    select_best_hypothesis,
    to_homogeneous,
    yaw_hypotheses,
)

F64 = torch.float64


def random_rotation(gen: torch.Generator, dim: int = 3, angle_scale: float = 0.3) -> torch.Tensor:
    """A rotation exp(A) of a random skew matrix A (moderate angles)."""
    a = torch.randn(dim, dim, generator=gen, dtype=F64) * angle_scale
    return torch.linalg.matrix_exp(a - a.T)


def clouds(seed: int, dim: int, batch: int = 4, models: int = 3, n: int = 12, p: int = 80, dtype=F64):
    """Random padded source/target batches with random lengths; the sources overlap the targets."""
    gen = torch.Generator().manual_seed(seed)
    target = torch.randn(models, p, dim, generator=gen, dtype=F64) * 2.0
    source = torch.randn(batch, n, dim, generator=gen, dtype=F64) * 1.5 + 0.2
    slen = torch.randint(dim + 2, n + 1, (batch,), generator=gen)
    slen[0] = n
    tlen = torch.randint(p // 2, p + 1, (models,), generator=gen)
    tlen[0] = p
    return source.to(dtype), target.to(dtype), slen, tlen


def reference_grid(source, target, slen, tlen, **kwargs):
    out = {}
    for b in range(source.shape[0]):
        for m in range(target.shape[0]):
            out[b, m] = reference_icp(
                source[b, : slen[b]].double().numpy(), target[m, : tlen[m]].double().numpy(), **kwargs
            )
    return out


# ----------------------------------------------------------------------------- agreement with the reference


@pytest.mark.parametrize("dim", [3, 4, 5])
@pytest.mark.parametrize("transform", TRANSFORMS)
@pytest.mark.parametrize("seed", [0, 1])
def test_matches_reference_float64(dim, transform, seed):
    source, target, slen, tlen = clouds(seed, dim)
    res = batched_icp(source, target, slen, tlen, transform=transform)
    assert isinstance(res, ICPResult)
    assert res.error.shape == (4, 3) and res.rotation.shape == (4, 3, dim, dim)
    assert res.translation.shape == (4, 3, dim) and res.converged.dtype == torch.bool
    assert res.iterations.dtype == torch.int64
    ref = reference_grid(source, target, slen, tlen, transform=transform)
    for (b, m), r in ref.items():
        assert res.iterations[b, m].item() == r.iterations, (b, m)
        assert res.converged[b, m].item() == r.converged
        assert res.error[b, m].item() == pytest.approx(r.error, rel=1e-5, abs=1e-12)
        np.testing.assert_allclose(res.rotation[b, m].numpy(), r.rotation, atol=1e-6)
        np.testing.assert_allclose(res.translation[b, m].numpy(), r.translation, atol=1e-6)
    # the iterations actually did something on these inputs
    assert (res.iterations > 1).any()


@pytest.mark.parametrize("transform", TRANSFORMS)
def test_float32_close_to_reference(transform):
    source, target, slen, tlen = clouds(3, 4, dtype=torch.float32)
    res = batched_icp(source, target, slen, tlen, transform=transform, relative_tolerance=1e-4)
    assert res.error.dtype == torch.float32
    ref = reference_grid(source, target, slen, tlen, transform=transform, relative_tolerance=1e-4)
    got = res.error.numpy()
    want = np.array([[ref[b, m].error for m in range(3)] for b in range(4)])
    np.testing.assert_allclose(got, want, rtol=1e-3)


def test_init_matches_reference_and_both_forms_agree():
    source, target, slen, tlen = clouds(5, 4)
    gen = torch.Generator().manual_seed(7)
    rot = torch.eye(4, dtype=F64).repeat(3, 1, 1)
    rot[:, :3, :3] = torch.stack([random_rotation(gen) for _ in range(3)])
    trans = torch.randn(3, 4, generator=gen, dtype=F64) * 0.3
    trans[:, 3] = 0
    for transform in TRANSFORMS:
        res_pair = batched_icp(source, target, slen, tlen, transform=transform, init=(rot, trans))  # (M, ...) init
        res_h = batched_icp(source, target, slen, tlen, transform=transform, init=to_homogeneous(rot, trans))
        torch.testing.assert_close(res_pair.error, res_h.error)
        for b in range(4):
            for m in range(3):
                r = reference_icp(
                    source[b, : slen[b]].numpy(),
                    target[m, : tlen[m]].numpy(),
                    transform=transform,
                    init=(rot[m].numpy(), trans[m].numpy()),
                )
                assert res_pair.iterations[b, m].item() == r.iterations
                assert res_pair.error[b, m].item() == pytest.approx(r.error, rel=1e-5, abs=1e-12)


def test_zero_iterations_evaluates_init():
    source, target, slen, tlen = clouds(2, 3)
    res = batched_icp(source, target, slen, tlen, max_iterations=0)
    assert (res.iterations == 0).all() and not res.converged.any()
    torch.testing.assert_close(res.rotation, torch.eye(3, dtype=F64).expand(4, 3, 3, 3))
    for b in range(4):
        for m in range(3):
            d = torch.cdist(source[b, : slen[b]], target[m, : tlen[m]]).min(1).values
            assert res.error[b, m].item() == pytest.approx((d**2).mean().item(), rel=1e-10)


def test_correspondences_match_brute_force():
    source, target, slen, tlen = clouds(4, 4)
    res = batched_icp(source, target, slen, tlen, return_correspondences=True)
    assert res.correspondences.shape == (4, 3, 12)
    for b in range(4):
        for m in range(3):
            x = apply_transform(source[b, : slen[b]], res.rotation[b, m], res.translation[b, m])
            want = torch.cdist(x, target[m, : tlen[m]]).argmin(1)
            assert torch.equal(res.correspondences[b, m, : slen[b]], want)
            assert (res.correspondences[b, m, slen[b] :] == -1).all()
            d2 = ((x - target[m, want]) ** 2).sum(1).mean()
            assert res.error[b, m].item() == pytest.approx(d2.item(), rel=1e-10)


# ----------------------------------------------------------------------------- recovery of known motions


def test_recovers_rigid_motion_3d():
    gen = torch.Generator().manual_seed(11)
    target = torch.rand(1, 400, 3, generator=gen, dtype=F64) * torch.tensor([60.0, 40.0, 30.0], dtype=F64)
    rot = random_rotation(gen, angle_scale=0.05)
    trans = torch.tensor([1.5, -1.0, 0.8], dtype=F64)
    # source = target points moved by the inverse motion: the answer is (rot, trans)
    source = ((target[0, :60] - trans) @ rot).unsqueeze(0)
    res = batched_icp(source, target, transform="se3", max_iterations=100, tolerance=1e-12)
    assert res.error.item() < 1e-12
    torch.testing.assert_close(res.rotation[0, 0], rot, atol=1e-6, rtol=0)
    torch.testing.assert_close(res.translation[0, 0], trans, atol=1e-5, rtol=0)
    assert res.converged.item()
    assert torch.linalg.det(res.rotation[0, 0]).item() == pytest.approx(1.0)


def test_se3_on_4d_leaves_label_untouched():
    gen = torch.Generator().manual_seed(12)
    xyz = torch.rand(300, 3, generator=gen, dtype=F64) * 50
    labels = torch.randint(1, 11, (300, 1), generator=gen).to(F64)
    target = torch.cat([xyz, labels], 1).unsqueeze(0)
    rot = random_rotation(gen, angle_scale=0.04)
    trans = torch.tensor([1.0, 0.5, -0.7], dtype=F64)
    src_xyz = (xyz[:50] - trans) @ rot
    source = torch.cat([src_xyz, labels[:50]], 1).unsqueeze(0)
    res = batched_icp(source, target, transform="se3", max_iterations=100, tolerance=1e-12)
    assert res.error.item() < 1e-12
    r = res.rotation[0, 0]
    torch.testing.assert_close(r[:3, :3], rot, atol=1e-6, rtol=0)
    assert r[3, 3].item() == 1.0 and (r[3, :3] == 0).all() and (r[:3, 3] == 0).all()
    assert res.translation[0, 0, 3].item() == 0.0
    # translation-only ICP leaves the label column alone too
    res_t = batched_icp(source, target, transform="translation")
    assert torch.equal(res_t.rotation[0, 0], torch.eye(4, dtype=F64)) and res_t.translation[0, 0, 3].item() == 0.0


def test_paper_transform_recovers_4d_orthogonal_motion():
    gen = torch.Generator().manual_seed(13)
    target = (torch.rand(1, 400, 4, generator=gen, dtype=F64) * 20).contiguous()
    rot = random_rotation(gen, dim=4, angle_scale=0.03)  # mixes the label axis, as the paper allows
    trans = torch.tensor([0.5, -0.4, 0.3, 0.2], dtype=F64)
    source = ((target[0, :80] - trans) @ rot).unsqueeze(0)
    res = batched_icp(source, target, transform="paper", max_iterations=100, tolerance=1e-12)
    assert res.error.item() < 1e-12
    torch.testing.assert_close(res.rotation[0, 0], rot, atol=1e-6, rtol=0)
    torch.testing.assert_close(res.translation[0, 0], trans, atol=1e-5, rtol=0)


def test_paper_transform_allows_reflection():
    """No reflection fix: a mirrored 3D match is solved exactly by 'paper' but not by 'se3'."""
    gen = torch.Generator().manual_seed(14)
    p = torch.randn(1, 30, 3, generator=gen, dtype=F64)
    q = p * torch.tensor([1.0, 1.0, -1.0], dtype=F64)
    r, t = procrustes(p, q, transform="paper")
    assert torch.linalg.det(r).item() == pytest.approx(-1.0)
    torch.testing.assert_close(apply_transform(p, r, t), q)
    r3, _ = procrustes(p, q, transform="se3")
    assert torch.linalg.det(r3).item() == pytest.approx(1.0)


def test_alignment_matches_reference_alignment():
    gen = torch.Generator().manual_seed(15)
    for transform in TRANSFORMS:
        for n in (1, 2, 3, 10):  # includes rank-deficient cases (canonical null space)
            p = torch.randn(n, 4, generator=gen, dtype=F64)
            q = torch.randn(n, 4, generator=gen, dtype=F64)
            r, t = procrustes(p, q, transform=transform)
            r_ref, t_ref = reference_alignment(p.numpy(), q.numpy(), transform)
            np.testing.assert_allclose(r.numpy(), r_ref, atol=1e-9)
            np.testing.assert_allclose(t.numpy(), t_ref, atol=1e-9)


@pytest.mark.parametrize("compiled", [False, True])
def test_alignment_from_moments_matches_reference_alignment(compiled, monkeypatch):
    """The moment form used by the fused engine gives the reference solution (incl. 1-3 point sets)."""
    from iclap_torch.registration import _fused_nn
    from iclap_torch.registration.alignment import procrustes_from_moments

    if compiled and not _fused_nn.available():
        assert not _compiler_expected()
        pytest.skip(f"compiled kernel unavailable: {_fused_nn.unavailable_reason()}")
    method = "compiled" if compiled else "newton"
    gen = torch.Generator().manual_seed(29)
    for dim in (3, 4):
        for transform in TRANSFORMS:
            for n in (1, 2, 3, 4, 10):
                p = torch.randn(30, n, dim, generator=gen, dtype=F64)
                q = p @ random_rotation(gen, dim).T + torch.randn(30, n, dim, generator=gen, dtype=F64) * 0.3
                p_bar, q_bar = p.mean(1), q.mean(1)
                cov = (q - q_bar.unsqueeze(1)).mT @ (p - p_bar.unsqueeze(1))
                r, t = procrustes_from_moments(p_bar, q_bar, cov, transform, method=method)
                for i in range(30):
                    r_ref, t_ref = reference_alignment(p[i].numpy(), q[i].numpy(), transform)
                    np.testing.assert_allclose(r[i].numpy(), r_ref, atol=1e-9)
                    np.testing.assert_allclose(t[i].numpy(), t_ref, atol=1e-9)


# ----------------------------------------------------------------------------- batch independence, padding, memory


def test_batch_equals_each_pair_alone():
    source, target, slen, tlen = clouds(21, 4, batch=5, models=4)
    for transform in TRANSFORMS:
        res = batched_icp(source, target, slen, tlen, transform=transform)
        for b in range(5):
            for m in range(4):
                one = batched_icp(source[b : b + 1, : slen[b]], target[m : m + 1, : tlen[m]], transform=transform)
                assert one.iterations.item() == res.iterations[b, m].item()
                assert one.error.item() == pytest.approx(res.error[b, m].item(), rel=1e-6, abs=1e-12)
                torch.testing.assert_close(one.rotation[0, 0], res.rotation[b, m], atol=1e-6, rtol=0)


def test_padding_values_do_not_matter():
    source, target, slen, tlen = clouds(22, 4)
    res = batched_icp(source, target, slen, tlen, transform="paper")
    s2, t2 = source.clone(), target.clone()
    for b in range(s2.shape[0]):
        s2[b, slen[b] :] = float("nan")
    for m in range(t2.shape[0]):
        t2[m, tlen[m] :] = -1e6  # would be the nearest point for everything if it were used
    res2 = batched_icp(s2, t2, slen, tlen, transform="paper")
    for field in ("error", "rotation", "translation", "iterations", "converged"):
        torch.testing.assert_close(getattr(res2, field), getattr(res, field), atol=0, rtol=0)


def test_tiny_memory_budget_gives_same_result():
    source, target, slen, tlen = clouds(23, 4, batch=6, models=3, p=120)
    res = batched_icp(source, target, slen, tlen, transform="se3")
    tiny = batched_icp(source, target, slen, tlen, transform="se3", memory_budget_mb=0.002)  # ~2 KB
    assert torch.equal(tiny.iterations, res.iterations)
    torch.testing.assert_close(tiny.error, res.error, atol=1e-12, rtol=1e-9)
    torch.testing.assert_close(tiny.rotation, res.rotation, atol=1e-9, rtol=0)


def test_nearest_neighbors_chunked_matches_cdist():
    gen = torch.Generator().manual_seed(24)
    q = torch.randn(300, 4, generator=gen) * 30 + 100  # far from the origin: centring matters in float32
    t = torch.randn(500, 4, generator=gen) * 30 + 100
    want_d, want_i = torch.cdist(q.double(), t.double()).min(1)
    for budget in (512.0, 0.01):
        d, i = nearest_neighbors(q, t, memory_budget_mb=budget)
        assert (i == want_i).float().mean().item() > 0.99
        chosen = ((q.double() - t.double()[i]) ** 2).sum(1)
        torch.testing.assert_close(chosen, want_d**2, rtol=1e-5, atol=1e-3)
        torch.testing.assert_close(d.double(), chosen, rtol=1e-5, atol=1e-4)


# ----------------------------------------------------------------------------- hypotheses


def test_yaw_hypotheses_and_best_selection():
    gen = torch.Generator().manual_seed(25)
    target = torch.rand(1, 400, 3, generator=gen, dtype=F64) * torch.tensor([80.0, 20.0, 10.0], dtype=F64)
    part = target[0, :60]
    c = part.mean(0)
    half_turn = torch.tensor([[-1.0, 0, 0], [0, -1.0, 0], [0, 0, 1.0]], dtype=F64)
    source = ((part - c) @ half_turn.T + c).unsqueeze(0)  # the part turned 180 deg about z through its centroid
    k = 4
    rot, trans = yaw_hypotheses(source.mean(1), k)
    assert rot.shape == (1, k, 3, 3) and trans.shape == (1, k, 3)
    moved = apply_transform(source[0], rot[0], trans[0])  # (K, N, 3)
    torch.testing.assert_close(moved.mean(1), c.expand(k, 3))  # rotation about the centroid
    torch.testing.assert_close(moved[2], part)  # hypothesis 2 = 180 degrees undoes the turn
    res = batched_icp(source.repeat_interleave(k, 0), target, init=(rot.reshape(k, 1, 3, 3), trans.reshape(k, 1, 3)))
    best, index = select_best_hypothesis(res, k)
    assert best.error.shape == (1, 1) and index.item() == int(res.error[:, 0].argmin())
    assert best.error.item() == pytest.approx(res.error.min().item())
    assert best.error.item() < 1e-12
    assert res.error.max().item() > 1.0  # the identity start alone does not find it


# ----------------------------------------------------------------------------- gradients


@pytest.mark.parametrize("transform", TRANSFORMS)
def test_gradcheck_batched_icp(transform):
    gen = torch.Generator().manual_seed(31)
    target = torch.randn(2, 14, 4, generator=gen, dtype=F64)
    source = (target[:, :6] + 0.05 * torch.randn(2, 6, 4, generator=gen, dtype=F64)).clone()
    source.requires_grad_(True)
    target.requires_grad_(True)

    def fn(s, t):
        return batched_icp(
            s,
            t,
            torch.tensor([6, 5]),
            torch.tensor([14, 11]),
            transform=transform,
            max_iterations=8,
            tolerance=0.0,
            relative_tolerance=0.0,
        ).error

    assert torch.autograd.gradcheck(fn, (source, target), atol=1e-6, rtol=1e-4)


@pytest.mark.parametrize("transform", TRANSFORMS)
def test_gradcheck_procrustes(transform):
    gen = torch.Generator().manual_seed(32)
    p = torch.randn(3, 7, 4, generator=gen, dtype=F64, requires_grad=True)
    q = torch.randn(3, 7, 4, generator=gen, dtype=F64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda a, b: procrustes(a, b, transform=transform), (p, q))


@pytest.mark.parametrize("special", [False, True])
def test_gradcheck_polar_factor(special):
    m = torch.randn(4, 3, 3, dtype=F64, generator=torch.Generator().manual_seed(33), requires_grad=True)
    assert torch.autograd.gradcheck(lambda x: orthogonal_polar_factor(x, special), (m,))


def test_a_second_derivative_through_the_rotation_raises():
    """The SVD backward is not differentiable; a Hessian through batched_icp's error used to come out silently
    wrong (R's Jacobian taken as constant: 0.16-0.30 off against finite differences, found by an audit), so
    building the graph of a first derivative through it (create_graph=True) raises."""
    gen = torch.Generator().manual_seed(0)
    tgt = torch.randn(1, 8, 3, dtype=F64, generator=gen) * 3
    src = (tgt[:, :5] + 0.3 * torch.randn(1, 5, 3, dtype=F64, generator=gen)).requires_grad_()
    with pytest.raises(RuntimeError, match="second derivatives are not supported"):
        torch.autograd.grad(
            batched_icp(src, tgt, transform="se3", max_iterations=1).error.sum(), src, create_graph=True
        )
    # translation only has no rotation: its second derivative stays available
    (g,) = torch.autograd.grad(batched_icp(src, tgt, transform="translation").error.sum(), src, create_graph=True)
    assert torch.autograd.grad(g.sum(), src)[0].shape == src.shape


def test_gradient_of_error_matches_finite_difference_direction():
    """d error / d source by autograd vs a central difference of the whole ICP."""
    gen = torch.Generator().manual_seed(34)
    target = torch.randn(1, 40, 4, generator=gen, dtype=F64)
    source = (target[:, :8] + 0.1 * torch.randn(1, 8, 4, generator=gen, dtype=F64)).requires_grad_(True)
    err = batched_icp(source, target, transform="se3").error.sum()
    (grad,) = torch.autograd.grad(err, source)
    direction = torch.randn(source.shape, generator=gen, dtype=F64)
    h = 1e-6
    with torch.no_grad():
        up = batched_icp(source + h * direction, target, transform="se3").error.sum()
        down = batched_icp(source - h * direction, target, transform="se3").error.sum()
    assert (grad * direction).sum().item() == pytest.approx(((up - down) / (2 * h)).item(), rel=1e-4)


DEGENERATE = {
    "single_point": torch.tensor([[[1.0, 2.0, 3.0, 4.0]]], dtype=F64),
    "identical_points": torch.tensor([[[1.0, 2.0, 3.0, 4.0]] * 5], dtype=F64),
    "collinear": torch.tensor([[[t, 2 * t, -t, 1.0] for t in (0.0, 1.0, 2.0, 3.5)]], dtype=F64),
}


@pytest.mark.parametrize("case", sorted(DEGENERATE))
@pytest.mark.parametrize("transform", TRANSFORMS)
def test_degenerate_inputs_give_finite_results_and_gradients(case, transform):
    gen = torch.Generator().manual_seed(35)
    source = DEGENERATE[case].clone().requires_grad_(True)
    targets = {
        "generic": torch.randn(1, 30, 4, generator=gen, dtype=F64) * 3,
        "identical": torch.ones(1, 6, 4, dtype=F64),
        "collinear": torch.tensor([[[t, -t, 0.5 * t, 2.0] for t in range(6)]], dtype=F64),
    }
    for name, tgt in targets.items():
        target = tgt.clone().requires_grad_(True)
        res = batched_icp(source, target, transform=transform)
        for field in ("error", "rotation", "translation"):
            assert torch.isfinite(getattr(res, field)).all(), (name, field)
        gs, gt = torch.autograd.grad(res.error.sum() + res.rotation.sum() + res.translation.sum(), (source, target))
        assert torch.isfinite(gs).all() and torch.isfinite(gt).all(), name
        # R stays orthogonal; the reference agrees on the error
        r = res.rotation[0, 0].detach()
        torch.testing.assert_close(r @ r.T, torch.eye(4, dtype=F64), atol=1e-9, rtol=0)
        ref = reference_icp(source[0].detach().numpy(), target[0].detach().numpy(), transform=transform)
        assert res.error.item() == pytest.approx(ref.error, rel=1e-6, abs=1e-9), name
    if case in ("single_point", "identical_points") and transform != "paper":
        # a single (repeated) point is moved exactly onto the x, y, z of a target point; only the label differs
        x = apply_transform(source[0].detach(), res.rotation[0, 0].detach(), res.translation[0, 0].detach())
        xyz_gap = torch.cdist(x[:, :3], target[0, :, :3].detach()).min(1).values
        assert xyz_gap.max().item() < 1e-9


def test_single_point_rotation_is_identity():
    for transform in TRANSFORMS:
        res = batched_icp(DEGENERATE["single_point"], torch.randn(1, 9, 4, dtype=F64), transform=transform)
        torch.testing.assert_close(res.rotation[0, 0], torch.eye(4, dtype=F64))


def test_no_grad_mode_returns_plain_tensors():
    source, target, slen, tlen = clouds(40, 3)
    source.requires_grad_(True)
    with torch.no_grad():
        res = batched_icp(source, target, slen, tlen)
    assert not res.error.requires_grad
    res_g = batched_icp(source, target, slen, tlen)
    assert res_g.error.requires_grad
    torch.testing.assert_close(res_g.error.detach(), res.error, atol=1e-12, rtol=1e-10)


# ----------------------------------------------------------------------------- bad inputs


def _bad_cases():
    s = torch.randn(2, 5, 4)
    t = torch.randn(3, 7, 4)
    nan_s = s.clone()
    nan_s[0, 1, 2] = float("nan")
    inf_t = t.clone()
    inf_t[1, 0, 0] = float("inf")
    return [
        (dict(source=torch.randn(2, 0, 4), target=t), "source"),
        (dict(source=s, target=torch.randn(3, 0, 4)), "target"),
        (dict(source=s, target=t, source_lengths=torch.tensor([5, 0])), "source_lengths"),
        (dict(source=s, target=t, source_lengths=torch.tensor([6, 5])), "source_lengths"),
        (dict(source=s, target=t, target_lengths=torch.tensor([7, 8, 1])), "target_lengths"),
        (dict(source=s, target=t, target_lengths=torch.tensor([7, 7])), "target_lengths"),
        (dict(source=s, target=t, source_lengths=torch.tensor([1.0, 2.0])), "source_lengths"),
        (dict(source=nan_s, target=t), "source"),
        (dict(source=s, target=inf_t), "target"),
        (dict(source=s, target=torch.randn(3, 7, 3)), "target"),
        (dict(source=torch.randn(5, 4), target=t), "source"),
        (dict(source=s, target=t.double()), "target"),
        (dict(source=s.int(), target=t), "source"),
        (dict(source=s, target=t, transform="affine"), "transform"),
        (dict(source=s[..., :2], target=t[..., :2], transform="se3"), "transform"),
        (dict(source=s, target=t, max_iterations=-1), "max_iterations"),
        (dict(source=s, target=t, max_iterations=2.5), "max_iterations"),
        (dict(source=s, target=t, tolerance=-1.0), "tolerance"),
        (dict(source=s, target=t, tolerance=float("nan")), "tolerance"),
        (dict(source=s, target=t, relative_tolerance=-0.1), "relative_tolerance"),
        (dict(source=s, target=t, memory_budget_mb=0), "memory_budget_mb"),
        (dict(source=s, target=t, init=torch.eye(4)), "init"),
        (dict(source=s, target=t, init=(torch.eye(4), torch.zeros(2, 3, 3))), "init"),
        (dict(source=s, target=t, init=torch.full((5, 5), float("nan"))), "init"),
    ]


@pytest.mark.parametrize("kwargs,name", _bad_cases())
def test_bad_inputs_raise_value_error_naming_argument(kwargs, name):
    with pytest.raises(ValueError, match=rf"^{name}:"):
        batched_icp(**kwargs)


def test_reference_bad_inputs():
    with pytest.raises(ValueError, match="^source:"):
        reference_icp(np.zeros((0, 3)), np.zeros((4, 3)))
    with pytest.raises(ValueError, match="^target:"):
        reference_icp(np.zeros((2, 3)), np.zeros((4, 4)))
    with pytest.raises(ValueError, match="^transform:"):
        reference_icp(np.zeros((2, 3)), np.zeros((4, 3)), transform="nope")


def test_empty_batches_give_empty_results():
    res = batched_icp(torch.randn(0, 5, 3), torch.randn(2, 6, 3))
    assert res.error.shape == (0, 2) and res.rotation.shape == (0, 2, 3, 3)
    assert math.prod(res.iterations.shape) == 0


def test_fused_kernel_matches_torch_path():
    import shutil

    from iclap_torch.registration import _fused_nn
    from iclap_torch.registration.knn import nearest_indices, prepare_target

    gen = torch.Generator().manual_seed(26)
    import os

    if (shutil.which("cc") or shutil.which("gcc")) and not os.environ.get("ICLAP_TORCH_NO_FUSED"):
        assert _fused_nn.available(), _fused_nn.unavailable_reason()
    if not _fused_nn.available():
        with pytest.raises(ValueError, match="^fused:"):
            nearest_indices(torch.randn(3, 3), prepare_target(torch.randn(5, 3)), 1.0, fused=True)
        pytest.skip(f"compiled kernel unavailable: {_fused_nn.unavailable_reason()}")
    for dtype in (torch.float32, torch.float64):
        for dim in (1, 2, 3, 4):
            q = torch.randn(2000 + dim, dim, generator=gen).to(dtype) * 20
            t = torch.randn(300 + 7 * dim, dim, generator=gen).to(dtype) * 20  # not a multiple of the block
            prep = prepare_target(t)
            fused = nearest_indices(q, prep, 512.0, fused=True)
            plain = nearest_indices(q, prep, 512.0, fused=False)
            assert (fused == plain).float().mean().item() > 0.999
            exact = torch.cdist(q.double(), t.double()).min(1).values ** 2
            chosen = ((q.double() - t.double()[fused]) ** 2).sum(1)
            torch.testing.assert_close(chosen, exact, rtol=1e-4, atol=1e-3)
    # exact ties (duplicated target points) go to the lowest index, as with argmin
    t = torch.tensor([[0, 1.0, 0], [1.0, 0, 0], [5.0, 5.0, 5.0], [1.0, 0, 0]])
    q = torch.tensor([[0.9, 0.1, 0.0]]).repeat(5, 1)
    for fused in (True, False):
        assert (nearest_indices(q, prepare_target(t), 1.0, fused=fused) == 1).all()


@pytest.mark.parametrize("compiled", [False, True])
def test_fast_rotation_path_matches_svd_path(compiled):
    """The forward-only Newton solve used inside the iterations (torch, or compiled in C with the
    cofactor shift for det <= 0 / rank 2) equals the SVD solution (incl. fallbacks)."""
    from iclap_torch.registration import _fused_nn
    from iclap_torch.registration.alignment import _special_rotation_fast

    if compiled and not _fused_nn.available():
        assert not _compiler_expected()
        pytest.skip(f"compiled kernel unavailable: {_fused_nn.unavailable_reason()}")
    gen = torch.Generator().manual_seed(27)
    for dtype, atol in ((F64, 1e-12), (torch.float32, 1e-5)):
        m = torch.randn(400, 3, 3, generator=gen, dtype=F64)
        m[:5] = 0.0  # rank 0
        m[5:10, :, 2] = 0.0  # rank 2
        m[10:15] = m[10:15, :, :1] * torch.ones(1, 1, 3, dtype=F64)  # rank 1
        m[15:20] = torch.diag(torch.tensor([1.0, 1e-3, 1e-6], dtype=F64))  # ill-conditioned, det > 0
        m[20:30] = torch.randn(10, 3, 2, generator=gen, dtype=F64) @ torch.randn(10, 2, 3, generator=gen, dtype=F64)
        m[30:35] = -torch.eye(3, dtype=F64)  # det < 0, all singular values equal
        m[35:60] = torch.randn(25, 3, 1, generator=gen, dtype=F64) @ torch.randn(25, 1, 3, generator=gen, dtype=F64)
        m = m.to(dtype)
        fast = _special_rotation_fast(m, compiled=compiled)
        slow = orthogonal_polar_factor(m, special=True)
        torch.testing.assert_close(fast, slow, atol=atol, rtol=0)
        torch.testing.assert_close(_det3(fast), torch.ones(400, dtype=dtype), atol=atol * 10, rtol=0)


def _compiler_expected() -> bool:
    import os
    import shutil

    return bool(shutil.which("cc") or shutil.which("gcc")) and not os.environ.get("ICLAP_TORCH_NO_FUSED")


def _det3(r):
    return torch.linalg.det(r)


@pytest.mark.parametrize("dim", [4, 5])
@pytest.mark.parametrize("transform", TRANSFORMS)
@pytest.mark.parametrize("dtype", [F64, torch.float32])
def test_compiled_and_torch_engines_agree(transform, dtype, dim):
    """The compiled per-pair C step and the torch engine (chunked addmm search, torch Newton) give the same
    ICP results; skipped where the kernel cannot be built (there would be nothing to compare)."""
    from iclap_torch.registration import _fused_nn

    if not _fused_nn.available():
        assert not _compiler_expected()
        pytest.skip(f"compiled kernel unavailable: {_fused_nn.unavailable_reason()}")
    source, target, slen, tlen = clouds(28, dim, batch=5, models=4, dtype=dtype)
    fast = batched_icp(source, target, slen, tlen, transform=transform, engine="compiled", return_correspondences=True)
    plain = batched_icp(source, target, slen, tlen, transform=transform, engine="torch", return_correspondences=True)
    assert torch.equal(fast.iterations, plain.iterations)
    assert torch.equal(fast.converged, plain.converged)
    tol = {"rtol": 1e-9, "atol": 1e-12} if dtype == F64 else {"rtol": 1e-4, "atol": 1e-6}
    torch.testing.assert_close(fast.error, plain.error, **tol)
    torch.testing.assert_close(fast.rotation, plain.rotation, rtol=0, atol=1e-9 if dtype == F64 else 1e-4)
    if dtype == F64:
        assert torch.equal(fast.correspondences, plain.correspondences)


def test_engine_auto_picks_compiled_where_it_applies():
    from iclap_torch.registration import _fused_nn
    from iclap_torch.registration.icp import resolve_engine

    x = torch.zeros(2, 5, 4)
    if _fused_nn.available():
        assert resolve_engine("auto", x) == "compiled"
        assert resolve_engine("compiled", x) == "compiled"
    assert resolve_engine("torch", x) == "torch"
    if _fused_nn.available():  # D = 5: x, y, z and the 2-D labels of labels="pca"
        assert resolve_engine("auto", torch.zeros(2, 5, 5)) == "compiled"
    assert resolve_engine("auto", torch.zeros(2, 5, 6)) == "torch"  # D > 5: the torch engine's domain, no warning
    with pytest.raises(ValueError, match="^engine: 'compiled' is not available: point dimension D=6"):
        resolve_engine("compiled", torch.zeros(2, 5, 6))
    with pytest.raises(ValueError, match="^engine: expected one of"):
        batched_icp(torch.zeros(1, 2, 3), torch.zeros(1, 2, 3), engine="fast")


@pytest.fixture
def kernel_unavailable(monkeypatch):
    """The kernel state of a process where the build failed (restored afterwards)."""
    from iclap_torch.registration import _fused_nn, icp

    monkeypatch.setattr(_fused_nn, "_TRIED", True)
    monkeypatch.setattr(_fused_nn, "_LIB", None)
    monkeypatch.setattr(_fused_nn, "_REASON", "no C compiler found (test)")
    monkeypatch.setattr(icp, "_fallback_warned", False)
    return _fused_nn


def test_auto_fallback_warns_once_saying_why(kernel_unavailable):
    import warnings

    from iclap_torch.registration.icp import CompiledKernelUnavailableWarning

    source, target, slen, tlen = clouds(30, 4)
    with pytest.warns(CompiledKernelUnavailableWarning, match=r"no C compiler found \(test\)") as record:
        res = batched_icp(source, target, slen, tlen)
    assert len(record) == 1
    assert "test_registration.py" in record[0].filename  # points at the caller
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        again = batched_icp(source, target, slen, tlen)  # warned once per process
        explicit = batched_icp(source, target, slen, tlen, engine="torch")
    assert torch.equal(res.iterations, again.iterations) and torch.equal(res.error, explicit.error)
    with pytest.raises(ValueError, match=r"^engine: 'compiled' is not available: no C compiler found \(test\)"):
        batched_icp(source, target, slen, tlen, engine="compiled")


def test_build_failure_is_reported_not_swallowed(tmp_path, monkeypatch):
    from iclap_torch.registration import _fused_nn

    false = shutil.which("false")
    if false is None:
        pytest.skip("no 'false' program to act as a failing compiler")
    monkeypatch.setenv("ICLAP_TORCH_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv("CC", false)
    monkeypatch.delenv("ICLAP_TORCH_NO_FUSED", raising=False)
    lib, reason = _fused_nn._load()
    assert lib is None and reason.startswith(f"compiling with {false} failed")
    assert not _fused_nn.library_path().exists()
    assert sorted(p.name for p in (tmp_path / "cache").iterdir()) == [
        _fused_nn.library_path().with_suffix(".lock").name
    ]
    monkeypatch.setenv("ICLAP_TORCH_NO_FUSED", "1")
    assert _fused_nn._load() == (None, "disabled by the environment variable ICLAP_TORCH_NO_FUSED")


_FIRST_USE = """
import sys, time, torch
from iclap_torch.registration import _fused_nn, batched_icp
_fused_nn.FLAGS = ("-O0", "-fPIC", "-shared")  # the install logic under test is the same; -O0 builds ~20x faster
while time.time() < float(sys.argv[1]):  # both processes start their first use together
    time.sleep(0.001)
assert _fused_nn.available(), _fused_nn.unavailable_reason()
g = torch.Generator().manual_seed(0)
res = batched_icp(torch.randn(3, 6, 4, generator=g), torch.randn(2, 40, 4, generator=g), engine="compiled")
print(res.error.sum().item())
"""


def _FIRST_USE_CLOUDS():
    g = torch.Generator().manual_seed(0)
    return torch.randn(3, 6, 4, generator=g), torch.randn(2, 40, 4, generator=g)


def test_atomic_install_under_two_concurrent_first_uses(tmp_path):
    """Two processes building the kernel at once into an empty cache: both load a complete library (the file
    appears only whole, through os.replace under a lock), get the same results, and leave no temporary files."""
    import os
    import subprocess
    import sys
    import time

    from iclap_torch.registration import _fused_nn

    if not _compiler_expected():
        pytest.skip("no C compiler (or ICLAP_TORCH_NO_FUSED set): nothing is built")
    cache = tmp_path / "cache"
    env = {**os.environ, "ICLAP_TORCH_CACHE": str(cache)}
    go = time.time() + 1.5
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", _FIRST_USE, str(go)],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for _ in range(2)
    ]
    sizes = set()
    old_flags = _fused_nn.FLAGS
    _fused_nn.FLAGS = ("-O0", "-fPIC", "-shared")
    try:
        lib = cache / _fused_nn.library_path().name
    finally:
        _fused_nn.FLAGS = old_flags
    deadline = time.time() + 240
    while any(p.poll() is None for p in procs) and time.time() < deadline:
        if lib.exists():
            sizes.add(lib.stat().st_size)
        time.sleep(0.002)
    outs = [p.communicate(timeout=max(1.0, deadline - time.time())) for p in procs]
    for p, (_out, err) in zip(procs, outs):
        assert p.returncode == 0, err
    assert outs[0][0] == outs[1][0]
    final = lib.stat().st_size
    with_default = batched_icp(*_FIRST_USE_CLOUDS(), engine="compiled").error.sum().item()
    assert float(outs[0][0]) == pytest.approx(with_default, rel=1e-5)
    assert final > 0 and sizes <= {final}  # never seen partially written
    assert sorted(p.name for p in cache.iterdir()) == sorted([lib.name, lib.with_suffix(".lock").name])


def test_pool_shutdown_and_restart():
    from iclap_torch.registration import _fused_nn

    pool = _fused_nn._pool(2)
    assert pool.submit(lambda: 3).result() == 3
    _fused_nn.shutdown()
    assert _fused_nn._POOL is None
    with pytest.raises(RuntimeError):
        pool.submit(lambda: 3)
    assert _fused_nn._pool(2).submit(lambda: 4).result() == 4


@pytest.mark.parametrize("method", ["newton", "compiled"])
def test_procrustes_methods_agree_with_svd(method):
    from iclap_torch.registration import _fused_nn

    if method == "compiled" and not _fused_nn.available():
        pytest.skip(f"compiled kernel unavailable: {_fused_nn.unavailable_reason()}")
    gen = torch.Generator().manual_seed(31)
    p = torch.randn(2, 20, 8, 4, generator=gen, dtype=F64)
    q = p @ random_rotation(gen, 4).T + 0.1 * torch.randn(2, 20, 8, 4, generator=gen, dtype=F64)
    for transform in TRANSFORMS:
        r_svd, t_svd = procrustes(p, q, transform=transform, method="svd")
        r, t = procrustes(p, q, transform=transform, method=method)
        torch.testing.assert_close(r, r_svd, atol=1e-10, rtol=0)
        torch.testing.assert_close(t, t_svd, atol=1e-10, rtol=0)
    with pytest.raises(ValueError, match="^method: 'newton' is forward only"):
        procrustes(p.requires_grad_(), q, method="newton")
    with pytest.raises(ValueError, match="^method: expected one of"):
        procrustes(p, q, method="qr")
