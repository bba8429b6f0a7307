"""The per-machine threshold of the compiled kernel's k-d tree (iclap_torch.registration.index_tuning)."""

from __future__ import annotations

import json
import math

import pytest
import torch

from iclap_torch.registration import _fused_nn, batched_icp, index_tuning
from iclap_torch.registration.knn import prepare_target


@pytest.fixture
def fresh(monkeypatch, tmp_path):
    """A private calibration file, no calibration in memory, the setting at "auto" and no environment override
    (the kernel's own cache directory is left alone: moving it would rebuild the kernel)."""
    monkeypatch.setattr(index_tuning, "calibration_path", lambda: tmp_path / "fused_nn_test.index.json")
    monkeypatch.delenv(index_tuning.ENV, raising=False)
    monkeypatch.setattr(_fused_nn, "INDEX_MIN_POINTS", "auto")
    monkeypatch.setattr(index_tuning, "_CACHED", None)
    monkeypatch.delenv(index_tuning.LEAF_ENV, raising=False)
    monkeypatch.setattr(_fused_nn, "TREE_LEAF", "auto")
    return tmp_path


def _fake(threshold: int, leaf: int = 128) -> index_tuning.IndexCalibration:
    return index_tuning.IndexCalibration(
        threshold, (1500, 3000), (1.0, 2.0), (2.0, 1.0), True, 0.0, leaf=leaf, leaves=(128, 256), leaf_s=(1.0, 1.1)
    )


def _count_calls(monkeypatch, threshold: int, leaf: int = 128) -> list[int]:
    calls: list[int] = []

    def fake_calibrate(*args, **kwargs):
        calls.append(1)
        return _fake(threshold, leaf)

    monkeypatch.setattr(index_tuning, "calibrate", fake_calibrate)
    return calls


def test_choose_threshold_known_answers():
    sizes = (1000, 4000, 16000)
    # the tree wins everywhere: the smallest size (no extrapolation below it); nowhere: twice the largest
    assert index_tuning.choose_threshold(sizes, (2, 2, 2), (1, 1, 1)) == 1000
    assert index_tuning.choose_threshold(sizes, (1, 1, 1), (2, 2, 2)) == 32000
    # 0.5x at 1000 and 2x at 4000: log ratios -log 2 and +log 2 cross at the geometric midpoint 2000
    assert index_tuning.choose_threshold(sizes, (1, 2, 4), (2, 1, 1)) == 2000
    # ratio 1/4 then 2: the crossing at 4000 ** (2/3) * 1000 ** (1/3) (log-log interpolation), rounded up
    expected = math.ceil(math.exp(math.log(1000) + (math.log(4) / math.log(8)) * math.log(4)))
    assert index_tuning.choose_threshold(sizes, (1, 2, 4), (4, 1, 1)) == expected
    # an equal time counts as a win for the tree
    assert index_tuning.choose_threshold(sizes, (1, 1, 1), (2, 1, 1)) == 4000
    # a win below a loss is noise: the threshold is where the tree wins at every larger size
    assert index_tuning.choose_threshold((1000, 2000, 4000, 8000), (2, 1, 2, 2), (1, 2, 1, 1)) == 2829


@pytest.mark.parametrize(
    ("sizes", "brute", "tree", "match"),
    [
        ((), (), (), "sizes: expected a non-empty"),
        ((1, 2), (1.0,), (1.0, 1.0), "equal lengths"),
        ((2, 2), (1.0, 1.0), (1.0, 1.0), "sizes: expected increasing"),
        ((0, 2), (1.0, 1.0), (1.0, 1.0), "sizes: expected increasing"),
        ((1.9, 2.5), (1.0, 1.0), (1.0, 1.0), "sizes: expected a non-empty sequence of integers"),
        ((True, 2), (1.0, 1.0), (1.0, 1.0), "sizes: expected a non-empty sequence of integers"),
        ((1, 2), (1.0, 0.0), (1.0, 1.0), "brute_s: expected positive finite"),
        ((1, 2), (1.0, "1"), (1.0, 1.0), "brute_s: expected positive finite"),
        ((1, 2), (1.0, 1.0), (float("nan"), 1.0), "tree_s: expected positive finite"),
    ],
)
def test_choose_threshold_rejects_bad_input(sizes, brute, tree, match):
    with pytest.raises(ValueError, match=match):
        index_tuning.choose_threshold(sizes, brute, tree)


@pytest.mark.parametrize(
    ("kwargs", "name"), [({"sizes": None}, "sizes"), ({"sizes": "12"}, "sizes"), ({"brute_s": 1.0}, "brute_s")]
)
def test_choose_threshold_rejects_non_sequences(kwargs, name):
    args = {"sizes": (1, 2), "brute_s": (1.0, 1.0), "tree_s": (1.0, 1.0), **kwargs}
    with pytest.raises(TypeError, match=name):
        index_tuning.choose_threshold(**args)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"sizes": (5,)}, "sizes: expected increasing point counts >= 32"),
        ({"sizes": (3000, 1500)}, "sizes: expected increasing"),
        ({"sizes": 1500}, "sizes: expected a sequence"),
        ({"seed": -1}, "seed"),
        ({"seed": 1.5}, "seed"),
        ({"repeats": 0}, "repeats"),
    ],
)
def test_calibrate_rejects_bad_arguments_before_timing(kwargs, match, monkeypatch):
    from iclap_torch.registration import icp

    monkeypatch.setattr(icp, "batched_icp", lambda *a, **k: pytest.fail("timed before the arguments were checked"))
    with pytest.raises((TypeError, ValueError), match=match):
        index_tuning.calibrate(**kwargs)


def test_resolution_order(fresh, monkeypatch):
    if not _fused_nn.available():
        pytest.skip(f"compiled kernel unavailable: {_fused_nn.unavailable_reason()}")
    calls = _count_calls(monkeypatch, 7000)
    # below the floor: no tree and no calibration
    assert index_tuning.index_min_points(index_tuning.AUTO_FLOOR - 1) is None
    assert calls == []
    # at the floor: the calibration, measured once and then kept for the process
    assert index_tuning.index_min_points(index_tuning.AUTO_FLOOR) == 7000
    assert index_tuning.index_min_points() == 7000
    assert calls == [1]
    # the environment variable overrides the calibration, an explicit setting overrides both
    monkeypatch.setenv(index_tuning.ENV, "2500")
    assert index_tuning.index_min_points(10) == 2500
    monkeypatch.setenv(index_tuning.ENV, "off")
    assert index_tuning.index_min_points(10**6) is None
    monkeypatch.setattr(_fused_nn, "INDEX_MIN_POINTS", 300)
    assert index_tuning.index_min_points(10) == 300
    monkeypatch.setattr(_fused_nn, "INDEX_MIN_POINTS", None)
    assert index_tuning.index_min_points(10**6) is None
    # a forced value (what calibrate uses) overrides everything, on this thread, inside the block only
    with index_tuning.forced_index_min_points(1):
        assert index_tuning.index_min_points(10) == 1
        with index_tuning.forced_index_min_points(None):
            assert index_tuning.index_min_points(10**6) is None
        assert index_tuning.index_min_points(10) == 1
    assert index_tuning.index_min_points(10**6) is None
    assert calls == [1]


@pytest.mark.parametrize("bad", ["12x", "-3", "0", "", "1.5", "\u0663"])
def test_bad_environment_value_names_the_variable(fresh, monkeypatch, bad):
    monkeypatch.setenv(index_tuning.ENV, bad)
    with pytest.raises(ValueError, match=index_tuning.ENV):
        index_tuning.index_min_points(5000)


@pytest.mark.parametrize("bad", [0, -1, True, 2.5, "sometimes"])
def test_bad_setting_names_the_setting(fresh, monkeypatch, bad):
    monkeypatch.setattr(_fused_nn, "INDEX_MIN_POINTS", bad)
    with pytest.raises(ValueError, match="INDEX_MIN_POINTS"):
        index_tuning.index_min_points(5000)
    with pytest.raises(ValueError, match="value"):
        with index_tuning.forced_index_min_points(bad):  # type: ignore[arg-type]
            pass


@pytest.mark.parametrize("bad", [-5, 2.5, "abc", True])
def test_index_min_points_rejects_a_bad_size(fresh, bad):
    with pytest.raises(ValueError, match="max_points"):
        index_tuning.index_min_points(bad)


def test_calibration_is_written_once_and_read_back(fresh, monkeypatch):
    calls = _count_calls(monkeypatch, 4321)
    cal = index_tuning.calibration()
    assert cal.threshold == 4321 and calls == [1]
    path = index_tuning.calibration_path()
    assert path.parent == fresh and json.loads(path.read_text())["threshold"] == 4321
    # a new process (nothing in memory) reads the file instead of measuring
    monkeypatch.setattr(index_tuning, "_CACHED", None)
    again = index_tuning.calibration()
    assert again.threshold == 4321 and again.source == str(path) and calls == [1]
    assert again.sizes == cal.sizes and again.brute_s == cal.brute_s and again.tree_s == cal.tree_s
    # refresh measures again; a damaged or foreign file is measured again and replaced
    index_tuning.calibration(refresh=True)
    assert calls == [1, 1]
    assert again.leaf == cal.leaf and again.leaves == cal.leaves and again.leaf_s == cal.leaf_s
    for damaged in ("{not json", json.dumps({"version": 999, "threshold": 5}), _version_1_file()):
        path.write_text(damaged)
        monkeypatch.setattr(index_tuning, "_CACHED", None)
        assert index_tuning.calibration().threshold == 4321
        assert json.loads(path.read_text())["threshold"] == 4321
    assert calls == [1, 1, 1, 1, 1]
    assert not [p for p in fresh.iterdir() if p.suffix == ".tmp"]


def _version_1_file() -> str:
    """A calibration file as the twelfth session wrote it: no leaf size (measured again, with one)."""
    import platform

    return json.dumps(
        {"version": 1, "machine": platform.machine(), "threshold": 5, "sizes": [1500], "brute_s": [1.0],
         "tree_s": [1.0], "identical": True, "measured": 0.0}
    )  # fmt: skip


def test_tree_leaf_resolution_order(fresh, monkeypatch):
    if not _fused_nn.available():
        pytest.skip(f"compiled kernel unavailable: {_fused_nn.unavailable_reason()}")
    calls = _count_calls(monkeypatch, 7000, leaf=256)
    assert index_tuning.tree_leaf() == 256 and calls == [1]  # the calibration's choice
    monkeypatch.setenv(index_tuning.LEAF_ENV, "64")
    assert index_tuning.tree_leaf() == 64  # the environment overrides the calibration
    monkeypatch.setattr(_fused_nn, "TREE_LEAF", 32)
    assert index_tuning.tree_leaf() == 32  # an explicit setting overrides both
    with index_tuning.forced_tree_leaf(8):
        assert index_tuning.tree_leaf() == 8  # and what calibrate forces, inside the block only
    assert index_tuning.tree_leaf() == 32 and calls == [1]
    monkeypatch.setattr(_fused_nn, "available", lambda: False)
    monkeypatch.setattr(_fused_nn, "TREE_LEAF", "auto")
    monkeypatch.delenv(index_tuning.LEAF_ENV)
    monkeypatch.setattr(index_tuning, "_CACHED", None)
    assert index_tuning.tree_leaf() == index_tuning.DEFAULT_LEAF and calls == [1]  # no kernel: nothing measured


@pytest.mark.parametrize("bad", [0, 257, True, 2.5, "sometimes", "300"])
def test_bad_leaf_setting_or_environment_names_it(fresh, monkeypatch, bad):
    monkeypatch.setattr(_fused_nn, "TREE_LEAF", bad)
    with pytest.raises(ValueError, match="TREE_LEAF"):
        index_tuning.tree_leaf()
    monkeypatch.setattr(_fused_nn, "TREE_LEAF", "auto")
    if isinstance(bad, str) or isinstance(bad, int):
        monkeypatch.setenv(index_tuning.LEAF_ENV, str(bad))
        if str(bad).lower() != "true":
            with pytest.raises(ValueError, match=index_tuning.LEAF_ENV):
                index_tuning.tree_leaf()
    with pytest.raises(ValueError, match="value"):
        with index_tuning.forced_tree_leaf(bad):  # type: ignore[arg-type]
            pass


def test_packed_targets_follow_the_resolved_threshold(fresh, monkeypatch):
    _count_calls(monkeypatch, 1200)
    gen = torch.Generator().manual_seed(3)
    small, large = (prepare_target(40 * torch.randn(n, 3, generator=gen)) for n in (400, 1300))
    if not _fused_nn.available():
        pytest.skip(f"compiled kernel unavailable: {_fused_nn.unavailable_reason()}")
    only_small = _fused_nn.PackedTargets([small, small])
    assert only_small.min_points is None and not only_small.has_index  # below the floor: not calibrated
    both = _fused_nn.PackedTargets([small, large])
    assert both.min_points == 1200 and both.trees[0] is None and both.trees[1] is not None
    assert _fused_nn.PackedTargets([small, large], min_points=None).trees == [None, None]
    with pytest.raises(ValueError, match="min_points"):
        _fused_nn.PackedTargets([small], min_points=0)


def test_packed_targets_take_the_calibrated_leaf_only_where_they_build_a_tree(fresh, monkeypatch):
    if not _fused_nn.available():
        pytest.skip(f"compiled kernel unavailable: {_fused_nn.unavailable_reason()}")
    calls = _count_calls(monkeypatch, 1200, leaf=64)
    gen = torch.Generator().manual_seed(4)
    small, large = (prepare_target(40 * torch.randn(n, 3, generator=gen)) for n in (400, 1300))
    assert _fused_nn.PackedTargets([small], min_points=None).leaf is None and calls == []  # no tree, nothing measured
    both = _fused_nn.PackedTargets([small, large])
    assert both.leaf == 64 and both.trees[1].leaf == 64 and calls == [1]
    assert _fused_nn.PackedTargets([large], min_points=1, leaf=200).trees[0].leaf == 200
    # batched_icp caches packed targets per (threshold, leaf): a new leaf setting packs again, same results
    from iclap_torch.registration import icp

    monkeypatch.setattr(icp, "_TARGETS", type(icp._TARGETS)())
    target = 40 * torch.randn(1, 1300, 3, generator=gen)
    source = target[:, :20] + torch.randn(3, 20, 3, generator=gen)
    first = batched_icp(source, target, engine="compiled")
    monkeypatch.setattr(_fused_nn, "TREE_LEAF", 16)
    second = batched_icp(source, target, engine="compiled")
    assert all(torch.equal(getattr(first, f), getattr(second, f)) for f in ("error", "rotation", "iterations"))
    (entry,) = icp._TARGETS.values()
    assert set(entry.packed) == {(1200, 64), (1200, 16)}


def test_calibrate_measures_both_paths_with_identical_results(fresh, monkeypatch):
    if not _fused_nn.available():
        pytest.skip(f"compiled kernel unavailable: {_fused_nn.unavailable_reason()}")
    from iclap_torch.registration import icp

    monkeypatch.setattr(icp, "_TARGETS", type(icp._TARGETS)())
    mine = torch.randn(1, 50, 3)
    batched_icp(torch.randn(1, 5, 3), mine)  # the caller's target, cached
    before = list(icp._TARGETS)
    cal = index_tuning.calibrate(sizes=(150, 600), repeats=1, leaves=(16, 64))
    # the synthetic targets leave the cache as they found it (the caller's target still there, theirs gone)
    assert list(icp._TARGETS) == before and icp._TARGETS[before[0]].origin is mine
    assert cal.identical and cal.sizes == (150, 600)
    assert all(t > 0 for t in (*cal.brute_s, *cal.tree_s))
    assert cal.threshold == index_tuning.choose_threshold(cal.sizes, cal.brute_s, cal.tree_s)
    # the leaf sizes timed (at the largest size: none reaches LEAF_MIN_SIZE), the faster chosen
    assert cal.leaves == (16, 64) and len(cal.leaf_s) == 2 and all(t > 0 for t in cal.leaf_s)
    assert cal.leaf == cal.leaves[cal.leaf_s.index(min(cal.leaf_s))]
    assert "k-d tree from" in cal.summary() and f"{cal.leaf}-point leaves" in cal.summary()
    one = index_tuning.calibrate(sizes=(150,), repeats=1, leaves=(32,))
    assert one.leaf == 32 and one.leaves == () and one.leaf_s == ()  # one leaf size: nothing to time


@pytest.mark.parametrize("leaves", [(), (0,), (128, 300), "128", (True,), (12.0,)])
def test_calibrate_rejects_bad_leaves_before_timing(leaves, monkeypatch):
    monkeypatch.setattr(index_tuning, "_synthetic", lambda *a: pytest.fail("timed before checking"))
    with pytest.raises(ValueError, match="leaves"):
        index_tuning.calibrate(sizes=(150,), leaves=leaves)


def test_auto_threshold_gives_the_brute_force_results(fresh, monkeypatch):
    """Whatever the calibration says, ICP's results are those of the brute force (here a threshold that puts
    a tree on the large target)."""
    if not _fused_nn.available():
        pytest.skip(f"compiled kernel unavailable: {_fused_nn.unavailable_reason()}")
    _count_calls(monkeypatch, 1100)
    gen = torch.Generator().manual_seed(5)
    target = torch.zeros(2, 1400, 3)
    target[0] = 40 * torch.nn.functional.normalize(torch.randn(1400, 3, generator=gen), dim=1)
    target[1, :500] = 30 * torch.nn.functional.normalize(torch.randn(500, 3, generator=gen), dim=1)
    tlen = torch.tensor([1400, 500])
    source = target[0, torch.randint(0, 1400, (6, 20), generator=gen)] + 2 * torch.randn(6, 20, 3, generator=gen)
    slen = torch.tensor([20, 1, 7, 20, 3, 12])
    kwargs = dict(transform="se3", engine="compiled", return_correspondences=True)
    auto = batched_icp(source, target, slen, tlen, **kwargs)
    monkeypatch.setattr(_fused_nn, "INDEX_MIN_POINTS", None)
    brute = batched_icp(source, target, slen, tlen, **kwargs)
    for field in ("error", "rotation", "translation", "iterations", "correspondences"):
        assert torch.equal(getattr(auto, field), getattr(brute, field)), field
