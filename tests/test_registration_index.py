"""Exactness of the indexed (k-d tree) nearest-neighbour search of the compiled kernel.

The tree search must return exactly the brute-force answer (same expanded distance, ties to the lowest index)
on adversarial clouds, agree with scipy's cKDTree in distance, and leave batched ICP results unchanged.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree

from iclap_torch.registration import _fused_nn, batched_icp
from iclap_torch.registration.knn import prepare_target

F64 = torch.float64
LABEL_SCALES = (0.05, 0.1, 0.2, 0.5, 1.0, 2.0)  # ICLAPRecognizer.label_scale_grid (and the fixed 1.0 default)


@pytest.fixture(autouse=True)
def _need_kernel():
    if not _fused_nn.available():
        pytest.skip(f"compiled kernel unavailable: {_fused_nn.unavailable_reason()}")


def _lattice(n: int, spacing: float = 1.0) -> torch.Tensor:
    g = torch.arange(n, dtype=F64) * spacing
    return torch.cartesian_prod(g, g, g)


def _cases(gen: torch.Generator):
    """(name, target (P, 3 or 4), queries (Q, same D)) adversarial cases, in float64."""
    out = []
    base = torch.randn(400, 3, generator=gen, dtype=F64) * 20
    out.append(("duplicates", base.repeat(3, 1)[torch.randperm(1200, generator=gen)], base[:200] + 0.5))
    lat = _lattice(9)  # integer lattice: points on cell boundaries, queries at midpoints (up to 8-way ties)
    mids = _lattice(8) + 0.5
    out.append(
        ("lattice boundaries and ties", lat, torch.cat([mids, lat[::7], lat[::5] + 0.5 * torch.tensor([1.0, 0, 0])]))
    )
    two = torch.cat(
        [torch.randn(300, 3, generator=gen, dtype=F64), torch.randn(300, 3, generator=gen, dtype=F64) + 500]
    )
    q_two = torch.cat([torch.randn(100, 3, generator=gen, dtype=F64) * 300 + 250, two[::10] + 0.1])
    out.append(("two clusters, empty cells", two, q_two))
    out.append(("one point", torch.tensor([[1.0, 2.0, 3.0]], dtype=F64), torch.randn(50, 3, generator=gen, dtype=F64)))
    out.append(
        (
            "two points",
            torch.tensor([[0.0, 0, 0], [1.0, 0, 0]], dtype=F64),
            torch.tensor([[0.5, 0, 0], [0.5, 3, 0], [2.0, 0, 0], [-1.0, 0, 0]], dtype=F64),
        )
    )
    plane = torch.randn(800, 3, generator=gen, dtype=F64) * torch.tensor([30.0, 30.0, 0.0], dtype=F64)
    out.append(("planar (zero extent in z)", plane, torch.randn(300, 3, generator=gen, dtype=F64) * 30))
    line = torch.zeros(500, 3, dtype=F64)
    line[:, 1] = torch.linspace(-50, 50, 500, dtype=F64)
    out.append(("collinear", line, torch.randn(200, 3, generator=gen, dtype=F64) * 40))
    huge = base * 1e4 + 1e6
    out.append(("huge coordinates", huge, huge[:150] + torch.randn(150, 3, generator=gen, dtype=F64) * 1e3))
    tiny = base * 1e-6
    out.append(("tiny coordinates", tiny, tiny[:150] + torch.randn(150, 3, generator=gen, dtype=F64) * 1e-7))
    far = torch.randn(100, 3, generator=gen, dtype=F64) * 1e4
    out.append(("queries far outside", base, far))
    return out


def _with_labels(points: torch.Tensor, scale: float, gen: torch.Generator, k: int = 50) -> torch.Tensor:
    labels = torch.randint(0, k, (points.shape[0], 1), generator=gen).to(F64)
    return torch.cat([points, scale * (labels + 1)], 1)


def _check(target: torch.Tensor, queries: torch.Tensor, dtype, name: str, leaf: int | None = None) -> None:
    t = target.to(dtype)
    prep = prepare_target(t)
    xc = queries.to(dtype) - prep.center
    tree = _fused_nn.Tree(prep.neg2_qt, prep.sq_norm, leaf)
    brute = _fused_nn.nearest_indices_fused(xc, prep.neg2_qt, prep.sq_norm)
    indexed = _fused_nn.nearest_indices_tree(xc, prep.neg2_qt, prep.sq_norm, tree)
    assert torch.equal(indexed, brute), f"{name} ({dtype}): {int((indexed != brute).sum())} differ"
    # started from any point (as from the previous ICP step's match): the same answer
    gen = torch.Generator().manual_seed(len(name))
    warm = torch.randint(-1, t.shape[0], (xc.shape[0],), generator=gen)
    warm[: min(len(warm), 5)] = brute[: min(len(warm), 5)]  # and from the answer itself
    started = _fused_nn.nearest_indices_tree(xc, prep.neg2_qt, prep.sq_norm, tree, warm=warm)
    assert torch.equal(started, brute), f"{name} ({dtype}), warm start: {int((started != brute).sum())} differ"
    if dtype == F64:
        # and the true nearest distance (cKDTree, float64); ties in the expansion are far below these tolerances
        d_ref, _ = cKDTree(target.numpy()).query(queries.numpy(), k=1)
        d = torch.linalg.vector_norm(queries - target[indexed], dim=1).numpy()
        scale = float(target.abs().max()) + float(queries.abs().max())
        np.testing.assert_allclose(d, d_ref, rtol=1e-9, atol=1e-12 * scale + 1e-300, err_msg=name)


@pytest.mark.parametrize("dtype", [F64, torch.float32])
def test_tree_equals_brute_force_on_adversarial_3d_clouds(dtype):
    gen = torch.Generator().manual_seed(40)
    for name, target, queries in _cases(gen):
        _check(target, queries, dtype, name)


@pytest.mark.parametrize("leaf", [1, 7, 128, 256])
def test_tree_equals_brute_force_at_every_leaf_size(leaf):
    """The leaf size (calibrated per machine, index_tuning.tree_leaf) changes the tree, never an answer."""
    gen = torch.Generator().manual_seed(44)
    for name, target, queries in _cases(gen):
        for dtype in (F64, torch.float32):
            _check(target, queries, dtype, f"{name}, leaf {leaf}", leaf)
    prep = prepare_target(torch.randn(700, 3, generator=gen, dtype=F64))
    tree = _fused_nn.Tree(prep.neg2_qt, prep.sq_norm, leaf)
    sizes = tree.nodes[tree.nodes[:, 2] < 0, 1] - tree.nodes[tree.nodes[:, 2] < 0, 0]
    assert tree.leaf == leaf and int(sizes.max()) <= leaf and int(sizes.max()) > leaf // 2 - 1


@pytest.mark.parametrize("bad", [0, 257, True, 2.5, "many"])
def test_tree_refuses_a_bad_leaf_size(bad):
    prep = prepare_target(torch.randn(50, 3, dtype=F64))
    with pytest.raises(ValueError, match="leaf"):
        _fused_nn.Tree(prep.neg2_qt, prep.sq_norm, bad)


@pytest.mark.parametrize("scale", LABEL_SCALES)
@pytest.mark.parametrize("dtype", [F64, torch.float32])
def test_tree_equals_brute_force_with_label_axis(scale, dtype):
    """4-D (x, y, z, w) with w = label_scale * (label + 1): the tree is over x, y, z, the label axis exact."""
    gen = torch.Generator().manual_seed(41)
    for name, target, queries in _cases(gen):
        _check(_with_labels(target, scale, gen), _with_labels(queries, scale, gen), dtype, f"{name}, scale {scale}")


def test_tree_exact_ties_go_to_the_lowest_index():
    t = torch.tensor([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [5.0, 5.0, 5.0], [1.0, 0.0, 0.0]] * 300)
    q = torch.tensor([[0.9, 0.1, 0.0], [1.0, 0.0, 0.0], [5.0, 5.0, 5.0]]).repeat(5, 1)
    prep = prepare_target(t)
    got = _fused_nn.nearest_indices_tree(q - prep.center, prep.neg2_qt, prep.sq_norm)
    assert got.tolist() == [1, 1, 2] * 5
    # from a later duplicate of the answer: still the lowest index
    warm = torch.tensor([1199, 1197, 1198] * 5)  # duplicates of the answers at the end
    got = _fused_nn.nearest_indices_tree(q - prep.center, prep.neg2_qt, prep.sq_norm, warm=warm)
    assert got.tolist() == [1, 1, 2] * 5


def test_tree_structure():
    gen = torch.Generator().manual_seed(42)
    t = torch.randn(5000, 4, generator=gen, dtype=F64) * 30
    prep = prepare_target(t)
    tree = _fused_nn.Tree(prep.neg2_qt, prep.sq_norm)
    assert torch.equal(torch.sort(tree.perm).values, torch.arange(5000))  # a permutation
    qc = (t - t.mean(0))[:, :3]
    nodes, boxes = tree.nodes, tree.boxes
    leaves = nodes[:, 2] < 0
    assert int((nodes[leaves, 1] - nodes[leaves, 0]).max()) <= tree.leaf
    # the leaves tile the points; every node's box is the exact box of its points; children split the parent
    spans = sorted((int(b), int(e)) for b, e in nodes[leaves, :2])
    assert spans[0][0] == 0 and spans[-1][1] == 5000 and all(x[1] == y[0] for x, y in zip(spans, spans[1:]))
    # each leaf holds its points in increasing index order (the search's first minimum is its lowest index)
    assert all(bool((tree.perm[b + 1 : e] > tree.perm[b : e - 1]).all()) for b, e in spans)
    for k in range(nodes.shape[0]):
        b, e, left, right = (int(v) for v in nodes[k])
        pts = qc[tree.perm[b:e]]
        assert torch.equal(boxes[k, :3], pts.min(0).values) and torch.equal(boxes[k, 3:], pts.max(0).values)
        if left >= 0:
            assert (
                int(nodes[left, 0]) == b and int(nodes[left, 1]) == int(nodes[right, 0]) and int(nodes[right, 1]) == e
            )
    # the leaves' copies are the kernel's values, (D + 1) rows per leaf
    for b, e in spans:
        block = tree.pts[5 * b : 5 * e].view(5, e - b)
        assert torch.equal(block[0], prep.sq_norm[0, tree.perm[b:e]])
        assert torch.equal(block[1:], prep.neg2_qt[:, tree.perm[b:e]])
    one = _fused_nn.Tree(*(lambda p: (p.neg2_qt, p.sq_norm))(prepare_target(torch.ones(1, 3, dtype=F64))))
    assert one.nodes.tolist() == [[0, 1, -1, -1]] and one.perm.tolist() == [0]
    with pytest.raises(ValueError, match="neg2_qt"):
        _fused_nn.Tree(torch.zeros(2, 5, dtype=F64), torch.zeros(1, 5, dtype=F64))


@pytest.mark.parametrize("dtype", [F64, torch.float32])
@pytest.mark.parametrize("dim", [3, 4])
def test_batched_icp_identical_with_and_without_the_index(dim, dtype, monkeypatch):
    """ICP through the tree (forced on every target, warm-started from each step's matches) gives bit-identical
    results to the brute-force search, including NaN in the target padding."""
    gen = torch.Generator().manual_seed(43)
    models, p = 3, 600
    target = torch.randn(models, p, dim, generator=gen, dtype=F64) * 15
    if dim == 4:
        target[..., 3] = 0.5 * (torch.randint(0, 50, (models, p), generator=gen) + 1).to(F64)
    tlen = torch.tensor([p, 1, 350])
    pick = torch.randint(0, 350, (6, 12), generator=gen)
    source = target[0][pick] + torch.randn(6, 12, dim, generator=gen, dtype=F64) * 1.5
    if dim == 4:
        source[..., 3] = target[0][pick][..., 3]
    slen = torch.tensor([12, 1, 3, 7, 12, 5])
    target, source = target.to(dtype), source.to(dtype)
    for m in range(models):
        target[m, tlen[m] :] = float("nan")
    kwargs = dict(transform="se3", engine="compiled", return_correspondences=True)
    monkeypatch.setattr(_fused_nn, "INDEX_MIN_POINTS", None)
    brute = batched_icp(source, target, slen, tlen, **kwargs)
    monkeypatch.setattr(_fused_nn, "INDEX_MIN_POINTS", 1)
    packed = _fused_nn.PackedTargets([prepare_target(target[m, : tlen[m]].contiguous()) for m in range(models)])
    assert all(tr is not None for tr in packed.trees)
    for leaf in ("auto", 16, 256):  # the calibrated leaf size and two others
        monkeypatch.setattr(_fused_nn, "TREE_LEAF", leaf)
        indexed = batched_icp(source, target, slen, tlen, **kwargs)
        for field in ("error", "rotation", "translation", "converged", "iterations", "correspondences"):
            assert torch.equal(getattr(indexed, field), getattr(brute, field)), (leaf, field)


def test_threshold_indexes_large_targets_only(monkeypatch):
    """With a threshold of INDEX_MIN_POINTS the large target gets a tree, the small one not, and ICP equals the
    brute force bit for bit (float32, 3-D and 4-D)."""
    gen = torch.Generator().manual_seed(44)
    lim = 1500
    monkeypatch.setattr(_fused_nn, "INDEX_MIN_POINTS", lim)
    sizes = [lim + 500, max(1, lim // 4)]
    for dim in (3, 4):
        pts = []
        for n in sizes:
            d = torch.randn(n, 3, generator=gen, dtype=F64)
            xyz = 40 * d / d.norm(dim=1, keepdim=True)  # points on a sphere of 40 mm
            cols = [xyz] if dim == 3 else [xyz, 0.1 * (torch.randint(0, 50, (n, 1), generator=gen) + 1).to(F64)]
            pts.append(torch.cat(cols, 1).float())
        packed = _fused_nn.PackedTargets([prepare_target(p) for p in pts])
        assert packed.trees[0] is not None and packed.trees[1] is None
        target = torch.full((2, sizes[0], dim), float("nan"))
        for m, p in enumerate(pts):
            target[m, : len(p)] = p
        tlen = torch.tensor(sizes)
        pick = torch.randint(0, sizes[1], (8, 20), generator=gen)
        source = pts[0][pick] + 2 * torch.randn(8, 20, dim, generator=gen)
        slen = torch.tensor([20, 1, 5, 12, 20, 3, 20, 9])
        kwargs = dict(transform="se3", engine="compiled", return_correspondences=True)
        default = batched_icp(source, target, slen, tlen, **kwargs)
        monkeypatch.setattr(_fused_nn, "INDEX_MIN_POINTS", None)
        brute = batched_icp(source, target, slen, tlen, **kwargs)
        monkeypatch.setattr(_fused_nn, "INDEX_MIN_POINTS", lim)
        for field in ("error", "rotation", "translation", "iterations", "correspondences"):
            assert torch.equal(getattr(default, field), getattr(brute, field)), (dim, field)


@pytest.mark.parametrize("dtype", [F64, torch.float32])
@pytest.mark.parametrize("dim", [1, 2, 3, 4, 5])
def test_brute_force_equals_exact_integer_reference_with_ties_across_lanes(dim, dtype):
    """Small integer coordinates make every expanded value sq_j + x . a_j exact in both dtypes, so the answer
    (smallest value, lowest index among equal ones) is known exactly: the kernel's brute force (lanes, rows per
    pass and the remainder after the last whole lane block, whatever their counts for this D and CPU) equals
    it. Duplicates sit at indices of every residue mod 8 and 16 and in the remainder."""
    gen = torch.Generator().manual_seed(50 + dim)
    for p in (1, 7, 8, 9, 15, 16, 17, 37, 100, 341):
        base = torch.randint(-6, 7, (max(1, p // 3), dim), generator=gen)
        t = base[torch.randint(0, base.shape[0], (p,), generator=gen)]  # many exact duplicates
        q = torch.randint(-7, 8, (61, dim), generator=gen)
        a = (-2 * t.T).to(dtype).contiguous()
        sq = (t * t).sum(1, keepdim=True).T.to(dtype).contiguous()
        got = _fused_nn.nearest_indices_fused(q.to(dtype), a, sq)
        vals = (t * t).sum(1)[None, :] - 2 * q @ t.T  # exact int64 values, (61, p)
        best = vals.min(1, keepdim=True).values
        want = torch.where(vals == best, torch.arange(p), p).min(1).values  # lowest index among the minima
        assert torch.equal(got, want), f"P = {p}: {int((got != want).sum())} of 61 differ"
