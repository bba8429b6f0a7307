"""experiments/benchmark.py's helpers: the drawn models it reports, and the threads comparison."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from scipy.spatial import cKDTree

from iclap_torch.runtime import load_script

bench = load_script(Path(__file__).resolve().parents[1] / "experiments" / "benchmark.py", "benchmark")


def test_test_sets_come_from_the_reported_models():
    models = bench.make_models(6, 120, seed=0)
    sets, drawn = bench.make_test_sets(models, 30, range(1, 6), seed=1, return_models=True)
    assert drawn.shape == (30,) and set(drawn) <= set(range(6))
    again = bench.make_test_sets(models, 30, range(1, 6), seed=1)  # the same draws without the indices
    assert all(np.array_equal(a, b) for a, b in zip(sets, again))
    trees = [cKDTree(m[:, :3]) for m in models]
    for x, k in zip(sets, drawn):
        # each reading is a model point plus 2 mm of noise: within 5 sigma of its own model
        d, _ = trees[k].query(x[:, :3])
        assert d.max() < 10 * np.sqrt(3) and x.shape[0] in range(1, 6)


def test_threads_comparison_is_identical_and_restores_the_setting():
    models = bench.make_models(4, 60, seed=2)
    sets = bench.make_test_sets(models, 40, range(1, 8), seed=3)
    before = torch.get_num_threads()
    r = bench.time_threads(sets, models, 4, 2, rounds=1)
    assert torch.get_num_threads() == before
    assert r["identical"] and r["pairs"] == 160 and r["threads"] == 2
    assert r["one_thread_s"] > 0 and r["threads_s"] > 0
    assert r["speedup"] == r["one_thread_s"] / r["threads_s"]
