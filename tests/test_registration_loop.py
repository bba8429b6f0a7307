"""The whole ICP iteration in C (``icp.WHOLE_LOOP``, :func:`_fused_nn.icp_run`) against the per-step loop it
replaces (one C correspondence step per iteration, rotation solved in torch between the steps), and its SVD
rotation solve (:func:`_fused_nn.kabsch3`) against the torch SVD path."""

from __future__ import annotations

import os
import shutil

import pytest
import torch

from iclap_torch.registration import _fused_nn, batched_icp
from iclap_torch.registration import icp as icp_module
from iclap_torch.registration.alignment import _polar_factor_svd

F64 = torch.float64


@pytest.fixture(autouse=True)
def kernel():
    if not _fused_nn.available():
        assert not (shutil.which("cc") or shutil.which("gcc")) or os.environ.get("ICLAP_TORCH_NO_FUSED")
        pytest.skip(f"compiled kernel unavailable: {_fused_nn.unavailable_reason()}")


def degenerate_clouds(seed: int, dim: int, dtype):
    """Sources of every rank: generic, coplanar (rank-2 cross-covariance), collinear (rank 1), a single point,
    duplicated points; integer labels in the extra columns; padded targets of different lengths."""
    gen = torch.Generator().manual_seed(seed)
    models, p, batch, n = 4, 60, 10, 9
    target = torch.randn(models, p, dim, generator=gen, dtype=F64) * 10.0
    if dim > 3:
        target[..., 3:] = torch.randint(0, 4, (models, p, dim - 3), generator=gen).to(F64)
    pick = torch.randint(0, models, (batch,), generator=gen)
    source = target[pick, :n].clone() + torch.randn(batch, n, dim, generator=gen, dtype=F64) * 1.5
    if dim > 3:
        source[..., 3:] = torch.randint(0, 4, (batch, n, dim - 3), generator=gen).to(F64)
    source[1, :, 2] = 3.0  # coplanar
    line = torch.randn(3, generator=gen, dtype=F64)
    source[2, :, :3] = torch.linspace(-5, 5, n, dtype=F64)[:, None] * line + 1.0  # collinear
    source[3, :, :3] = source[3, :1, :3]  # one point, repeated
    source[4, 1::2] = source[4, 0::2][: n // 2]  # duplicated points
    slen = torch.randint(2, n + 1, (batch,), generator=gen)
    slen[0], slen[5] = n, 1  # a full set and a one-point set
    tlen = torch.randint(p // 2, p + 1, (models,), generator=gen)
    return source.to(dtype), target.to(dtype), slen, tlen


def run(loop: bool, monkeypatch, *args, **kwargs):
    monkeypatch.setattr(icp_module, "WHOLE_LOOP", loop)
    return batched_icp(*args, engine="compiled", return_correspondences=True, **kwargs)


@pytest.mark.parametrize("dim", [3, 4, 5])
@pytest.mark.parametrize("transform", ["se3", "translation"])
@pytest.mark.parametrize("dtype", [F64, torch.float32])
@pytest.mark.parametrize("seed", [0, 1])
def test_whole_loop_agrees_with_the_step_loop(seed, dtype, transform, dim, monkeypatch):
    src, tgt, slen, tlen = degenerate_clouds(seed, dim, dtype)
    whole = run(True, monkeypatch, src, tgt, slen, tlen, transform=transform)
    steps = run(False, monkeypatch, src, tgt, slen, tlen, transform=transform)
    assert torch.equal(whole.iterations, steps.iterations)
    assert torch.equal(whole.converged, steps.converged)
    tol = {"rtol": 1e-9, "atol": 1e-9} if dtype == F64 else {"rtol": 1e-4, "atol": 1e-4}
    torch.testing.assert_close(whole.error, steps.error, **tol)
    torch.testing.assert_close(whole.rotation, steps.rotation, **tol)
    torch.testing.assert_close(whole.translation, steps.translation, **tol)
    assert torch.equal(whole.correspondences, steps.correspondences)
    if transform == "translation":  # no rotation solve: the same arithmetic, bit for bit
        assert torch.equal(whole.error, steps.error)


@pytest.mark.parametrize("max_iterations", [0, 1, 2])
def test_whole_loop_iteration_limits_and_init(max_iterations, monkeypatch):
    src, tgt, slen, tlen = degenerate_clouds(3, 4, F64)
    gen = torch.Generator().manual_seed(5)
    B, M, D = src.shape[0], tgt.shape[0], 4
    rot = torch.eye(D, dtype=F64).repeat(B, M, 1, 1)
    a = torch.randn(B, M, 3, 3, generator=gen, dtype=F64) * 0.2
    rot[..., :3, :3] = torch.linalg.matrix_exp(a - a.mT)
    init = (rot, torch.randn(B, M, D, generator=gen, dtype=F64) * torch.tensor([1.0, 1.0, 1.0, 0.0], dtype=F64))
    kw = dict(transform="se3", init=init, max_iterations=max_iterations)
    whole = run(True, monkeypatch, src, tgt, slen, tlen, **kw)
    steps = run(False, monkeypatch, src, tgt, slen, tlen, **kw)
    assert torch.equal(whole.iterations, steps.iterations)
    assert int(whole.iterations.max()) <= max_iterations
    torch.testing.assert_close(whole.error, steps.error, rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(whole.rotation, steps.rotation, rtol=1e-9, atol=1e-9)
    if max_iterations == 0:  # nothing moves: the initial transform and its error
        torch.testing.assert_close(whole.rotation, init[0])
        assert not whole.converged.any()


def test_whole_loop_hands_rank_one_solves_to_the_svd_path(monkeypatch):
    """A line matched to itself reversed (a half turn as the initial transform) gives the rank-1
    cross-covariance -k a a^T, which neither the Newton solve (its Rodrigues case needs u . v > -1/2) nor kabsch3
    decides: those pairs come back to Python for the SVD (null-space rule) and continue in C."""
    calls = []
    real = icp_module.procrustes_from_moments

    def spy(p_bar, q_bar, cov, transform, method="newton"):
        calls.append(method)
        return real(p_bar, q_bar, cov, transform, method)

    monkeypatch.setattr(icp_module, "procrustes_from_moments", spy)
    line = torch.zeros(1, 9, 3, dtype=F64)
    line[0, :, 0] = torch.arange(-4.0, 5.0, dtype=F64) * 2.0
    src, tgt = line.repeat(3, 1, 1), line.clone()
    slen, tlen = torch.tensor([9, 7, 5]), torch.tensor([9])
    half_turn = torch.diag(torch.tensor([-1.0, -1.0, 1.0], dtype=F64)).expand(3, 1, 3, 3)
    init = (half_turn, torch.zeros(3, 1, 3, dtype=F64))
    whole = run(True, monkeypatch, src, tgt, slen, tlen, transform="se3", init=init)
    assert calls and set(calls) == {"svd"}
    calls.clear()
    steps = run(False, monkeypatch, src, tgt, slen, tlen, transform="se3", init=init)
    assert torch.equal(whole.iterations, steps.iterations)
    torch.testing.assert_close(whole.rotation, steps.rotation, rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(whole.error, steps.error, rtol=1e-9, atol=1e-9)


def _matrices(seed: int, n: int, s2_range, s3_range, dtype):
    gen = torch.Generator().manual_seed(seed)
    u = torch.linalg.qr(torch.randn(n, 3, 3, generator=gen, dtype=F64))[0]
    v = torch.linalg.qr(torch.randn(n, 3, 3, generator=gen, dtype=F64))[0]
    s2 = 10 ** torch.empty(n, dtype=F64).uniform_(*s2_range, generator=gen)
    s3 = torch.minimum(10 ** torch.empty(n, dtype=F64).uniform_(*s3_range, generator=gen), s2)
    s = torch.stack([torch.ones(n, dtype=F64), s2, s3], 1)
    s[: n // 5, 2] = 0.0  # exactly rank 2
    return ((u * s[:, None, :]) @ v.mT * 7.0).to(dtype)  # u, v of either determinant sign


@pytest.mark.parametrize("dtype", [F64, torch.float32])
def test_kabsch3_matches_the_svd_solution(dtype):
    m = _matrices(0, 500, (-3, 0), (-12, 0), dtype)
    r, ok = _fused_nn.kabsch3(m)
    assert ok.all()
    ref = _polar_factor_svd(m.to(F64), True)[0]  # torch SVD with the Kabsch sign and null-space rules
    torch.testing.assert_close(r.to(F64), ref, rtol=0, atol=1e-9 if dtype == F64 else 1e-6)
    eye = torch.eye(3, dtype=F64).expand(500, 3, 3)
    torch.testing.assert_close(r.to(F64) @ r.to(F64).mT, eye, rtol=0, atol=1e-12 if dtype == F64 else 1e-6)
    assert (torch.linalg.det(r.to(F64)) > 0).all()


def test_kabsch3_declines_rank_one_and_zero():
    m = _matrices(1, 50, (-14, -12), (-14, -12), F64)  # s2 / s1 below sqrt(eps): rank 1
    m = torch.cat([m, torch.zeros(1, 3, 3, dtype=F64)])
    r, ok = _fused_nn.kabsch3(m)
    assert not ok.any()
    assert not r.any()


def test_build_kernel_command_reports_the_library_or_why_not(capsys, monkeypatch, tmp_path):
    """`iclap build-kernel` builds (or finds) the kernel and names its file, then the k-d tree threshold of this
    machine (measured once, then read back; `--recalibrate` measures again); with the kernel disabled it exits 1
    and says why; build_kernel_in_background leaves the kernel loaded once its thread ends."""
    import os
    import subprocess
    import sys

    from iclap_torch import cli
    from iclap_torch.registration import _fused_nn, build_kernel_in_background, index_tuning

    build_kernel_in_background().join(timeout=600)
    assert _fused_nn._TRIED
    measured = []

    def fake_calibrate(*args, **kwargs):
        measured.append(1)
        return index_tuning.IndexCalibration(4242, (1500, 3000), (2.0, 4.0), (3.0, 2.0), True, 0.0)

    monkeypatch.setattr(index_tuning, "calibrate", fake_calibrate)
    monkeypatch.setattr(index_tuning, "calibration_path", lambda: tmp_path / "k.index.json")
    monkeypatch.setattr(index_tuning, "_CACHED", None)
    code = cli.main(["build-kernel"])
    out = capsys.readouterr().out
    if _fused_nn.available():
        assert code == 0 and str(_fused_nn.library_path()) in out and "ready in" in out
        assert "k-d tree from 4242 points" in out and "1500: x0.67, 3000: x2.00" in out and "measured in" in out
        monkeypatch.setattr(index_tuning, "_CACHED", None)  # a later process reads the file
        assert cli.main(["build-kernel"]) == 0 and f"read from {tmp_path / 'k.index.json'}" in capsys.readouterr().out
        assert measured == [1]
        assert cli.main(["build-kernel", "--recalibrate"]) == 0 and "measured in" in capsys.readouterr().out
        assert measured == [1, 1]
    else:  # a machine without a C compiler: the reason is printed
        assert code == 1 and str(_fused_nn.unavailable_reason()) in out
    env = {**os.environ, "ICLAP_TORCH_NO_FUSED": "1"}
    r = subprocess.run(
        [sys.executable, "-m", "iclap_torch.cli", "build-kernel"], env=env, capture_output=True, text=True, timeout=300
    )
    assert r.returncode == 1 and "disabled by the environment variable ICLAP_TORCH_NO_FUSED" in r.stdout


@pytest.mark.parametrize("dtype", [F64, torch.float32])
def test_polar3_lanes_do_not_depend_on_each_other(dtype):
    """Each lane of the Newton solve stops on its own change: a matrix's rotation is the same bits whether it is
    solved alone or beside matrices that converge faster or slower (the whole loop solves its pairs in lanes)."""
    m = _matrices(3, 64, (-3, 0), (-6, 0), dtype)
    m[::7] = torch.eye(3, dtype=dtype) * 5.0  # converges at once, beside slower lanes
    r, ok = _fused_nn.polar3(m, 12)
    for i in range(0, 64, 5):
        ri, oki = _fused_nn.polar3(m[i : i + 1].clone(), 12)
        assert torch.equal(ri[0], r[i]) and bool(oki[0]) == bool(ok[i])


@pytest.mark.parametrize("dim", [3, 4])
def test_whole_loop_pairs_do_not_depend_on_their_batch(dim, monkeypatch):
    """The whole loop iterates several pairs in lockstep (their rotation solves as lanes); each pair's result is
    bit-identical whichever pairs share its lanes: every source alone against the targets, and the batch."""
    src, tgt, slen, tlen = degenerate_clouds(7, dim, torch.float32)
    full = run(True, monkeypatch, src, tgt, slen, tlen, transform="se3")
    for b in range(src.shape[0]):
        one = run(True, monkeypatch, src[b : b + 1], tgt, slen[b : b + 1], tlen, transform="se3")
        for field in ("error", "rotation", "translation", "iterations", "converged", "correspondences"):
            assert torch.equal(getattr(one, field)[0], getattr(full, field)[b]), (b, field)
