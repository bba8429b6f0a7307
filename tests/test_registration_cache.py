"""The engine's cache of validated and packed targets (``icp.PACKED_CACHE_SIZE``): reused only for the same,
unchanged target tensor with the same lengths (and, for the packed form, the same index settings), and never
changing a result."""

from __future__ import annotations

import pytest
import torch

from iclap_torch.registration import _fused_nn, batched_icp
from iclap_torch.registration import icp as icp_mod


@pytest.fixture(autouse=True)
def _need_kernel():
    if not _fused_nn.available():
        pytest.skip(f"compiled kernel unavailable: {_fused_nn.unavailable_reason()}")


@pytest.fixture
def packs(monkeypatch):
    """Counts the PackedTargets the engine builds (an empty cache to start with)."""
    built = []
    real = _fused_nn.PackedTargets

    def counting(prepared, **kwargs):
        built.append(real(prepared, **kwargs))
        return built[-1]

    monkeypatch.setattr(_fused_nn, "PackedTargets", counting)
    monkeypatch.setattr(icp_mod, "_TARGETS", type(icp_mod._TARGETS)())
    return built


def _clouds(dim=4, seed=0):
    gen = torch.Generator().manual_seed(seed)
    target = torch.randn(3, 200, dim, generator=gen) * 20
    tlen = torch.tensor([200, 150, 90])
    source = target[0, torch.randint(0, 90, (5, 12), generator=gen)] + torch.randn(5, 12, dim, generator=gen)
    return source, target, torch.tensor([12, 1, 5, 9, 12]), tlen


def _same(a, b):
    return all(torch.equal(getattr(a, f), getattr(b, f)) for f in ("error", "rotation", "translation", "iterations"))


def test_same_target_is_packed_once(packs):
    source, target, slen, tlen = _clouds()
    first = batched_icp(source, target, slen, tlen, engine="compiled")
    again = batched_icp(source[:2], target, slen[:2], tlen, engine="compiled")
    assert len(packs) == 1
    assert _same(first, batched_icp(source, target, slen, tlen, engine="compiled")) and len(packs) == 1
    assert torch.equal(again.error, first.error[:2])


def test_changed_target_lengths_or_settings_are_packed_anew(packs, monkeypatch):
    source, target, slen, tlen = _clouds()
    base = batched_icp(source, target, slen, tlen, engine="compiled")
    batched_icp(source, target, slen, torch.tensor([200, 150, 80]), engine="compiled")  # other lengths
    assert len(packs) == 2
    batched_icp(source, target.clone(), slen, tlen, engine="compiled")  # an equal but other tensor
    assert len(packs) == 3
    monkeypatch.setattr(_fused_nn, "TREE_LEAF", 128)  # fixed (under "auto" a first tree calibrates, packing its own)
    monkeypatch.setattr(_fused_nn, "INDEX_MIN_POINTS", 1)  # the index settings are part of the key
    assert _same(batched_icp(source, target, slen, tlen, engine="compiled"), base)
    assert len(packs) == 4 and packs[-1].trees[0] is not None and packs[-1].leaf == 128
    monkeypatch.setattr(_fused_nn, "TREE_LEAF", 32)  # and so is the leaf size
    assert _same(batched_icp(source, target, slen, tlen, engine="compiled"), base)
    assert len(packs) == 5 and packs[-1].trees[0].leaf == 32
    monkeypatch.setattr(_fused_nn, "INDEX_MIN_POINTS", None)
    target[1, :10] += 5.0  # changed in place: its version counter moves on
    changed = batched_icp(source, target, slen, tlen, engine="compiled")
    assert len(packs) == 6
    fresh = batched_icp(source, target.clone(), slen, tlen, engine="compiled")
    assert _same(changed, fresh) and not torch.equal(changed.error, base.error)


def test_a_cached_target_is_still_checked_for_nan(packs):
    source, target, slen, tlen = _clouds()
    batched_icp(source, target, slen, tlen, engine="compiled")
    target[0, 3, 1] = float("nan")  # in place: a new version, checked again
    with pytest.raises(ValueError, match="target: valid points contain NaN"):
        batched_icp(source, target, slen, tlen, engine="compiled")


def test_cache_size_bounds_and_zero_turns_it_off(packs, monkeypatch):
    source, target, slen, tlen = _clouds(dim=3)
    others = [target + k for k in range(icp_mod.PACKED_CACHE_SIZE + 1)]
    for t in others:
        batched_icp(source, t, slen, tlen, engine="compiled")
    assert len(icp_mod._TARGETS) == icp_mod.PACKED_CACHE_SIZE
    batched_icp(source, others[0], slen, tlen, engine="compiled")  # the oldest was dropped
    assert len(packs) == len(others) + 1
    monkeypatch.setattr(icp_mod, "PACKED_CACHE_SIZE", 0)
    n = len(packs)
    batched_icp(source, others[-1], slen, tlen, engine="compiled")
    batched_icp(source, others[-1], slen, tlen, engine="compiled")
    assert len(packs) == n + 2


def test_targets_that_require_grad_or_are_inference_tensors_are_not_cached(packs):
    source, target, slen, tlen = _clouds()
    leaf = target.clone().requires_grad_(True)
    batched_icp(source, leaf, slen, tlen, engine="compiled")
    batched_icp(source, leaf, slen, tlen, engine="compiled")
    assert len(packs) == 2 and not icp_mod._TARGETS
    with torch.inference_mode():
        frozen = target.clone()
        batched_icp(source, frozen, slen, tlen, engine="compiled")
        batched_icp(source, frozen, slen, tlen, engine="compiled")
    assert len(packs) == 4 and not icp_mod._TARGETS
