"""The simulated-dataset cache (iclap_torch.sim.cache): keys, one simulation per miss, and
several processes missing the same dataset at once (sweep jobs) simulating it only once."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from iclap_torch.sim import cache

ROOT = Path(__file__).resolve().parents[1]
SMALL = {
    "objects": "paper20",
    "explorations": 2,
    "seed": 3,
    "num_objects": 2,
    "exploration": {"min_readings": 6, "max_readings": 8},
}


def test_cache_simulates_once_and_keys_by_settings(tmp_path, monkeypatch):
    import iclap_torch.sim.simulator as simulator

    settings = cache.simulation_settings(SMALL)
    assert settings == {
        "objects": "paper20",
        "explorations": 2,
        "seed": 3,
        "num_objects": 2,
        "pose_jitter_mm": 3.0,
        "pose_jitter_deg": 5.0,
        "exploration": cache.simulation_settings({"objects": "paper20"})["exploration"]
        | {"min_readings": 6, "max_readings": 8},  # every ExplorationConfig field
    }
    ds = cache.cached_simulation(settings, tmp_path)
    path = cache.cache_path(settings, tmp_path)
    assert (path / "dataset.json").exists() and path.name.startswith("paper20_n2_e2_s3_")
    assert json.loads((path / "settings.json").read_text()) == settings
    assert len(ds.objects) == 2 and ds.exploration_indices() == [0, 1]
    assert all(6 <= len(e) <= 8 for e in ds.explorations)

    def boom(*a, **k):
        raise AssertionError("simulated again instead of loading the cache")

    monkeypatch.setattr(simulator, "simulate_dataset", boom)
    again = cache.cached_simulation(settings, tmp_path)
    for a, b in zip(ds.explorations, again.explorations):
        assert np.array_equal(a.frames, b.frames) and np.array_equal(a.positions, b.positions)
    assert cache.cache_path(dict(settings, seed=4), tmp_path) != path
    assert cache.cache_path(settings, tmp_path / "other").name == path.name  # the key does not depend on the root
    assert not list(path.parent.glob(f".{path.name}.*"))  # no temporary folder left behind


def test_dataset_from_config_kinds_and_errors(tmp_path):
    ds = cache.dataset_from_config({"kind": "simulated", **SMALL, "object_ids": [2]}, tmp_path / "cache")
    assert ds.object_ids == [2]
    from iclap_torch.data import save_dataset

    save_dataset(ds, tmp_path / "rec")
    rec = cache.dataset_from_config({"kind": "recorded", "path": "rec"}, tmp_path / "cache", base_dir=tmp_path)
    assert rec.object_ids == [2] and len(rec.explorations) == len(ds.explorations)
    with pytest.raises(ValueError, match="dataset.kind"):
        cache.dataset_from_config({"kind": "imagined"}, tmp_path)
    with pytest.raises(ValueError, match="dataset.path"):
        cache.dataset_from_config({"kind": "recorded"}, tmp_path)
    with pytest.raises(ValueError, match="dataset.objects"):
        cache.simulation_settings({"explorations": 2})


# Each child process counts its own simulate_dataset calls into a file, then loads through the cache.
CHILD = r"""
import json, sys, time
import iclap_torch.sim.simulator as simulator
from iclap_torch.sim import cache
real = simulator.simulate_dataset
def counted(*a, **k):
    with open(sys.argv[2], "a") as fh:
        fh.write("simulated\n")
    time.sleep(1.0)  # widen the window in which the other process misses the cache too
    return real(*a, **k)
simulator.simulate_dataset = counted
ds = cache.cached_simulation(cache.simulation_settings(json.loads(sys.argv[3])), sys.argv[1])
print(json.dumps([int(e.frames.sum()) for e in ds.explorations]))
"""


def test_concurrent_misses_simulate_once(tmp_path):
    log = tmp_path / "calls.txt"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", CHILD, str(tmp_path / "cache"), str(log), json.dumps(SMALL)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        for _ in range(3)
    ]
    outs = [p.communicate(timeout=240) for p in procs]
    for p, (_out, err) in zip(procs, outs):
        assert p.returncode == 0, err[-2000:]
    assert log.read_text().count("simulated") == 1
    assert len({out.strip() for out, _ in outs}) == 1  # every process got the same dataset
    path = cache.cache_path(cache.simulation_settings(SMALL), tmp_path / "cache")
    assert (path / "dataset.json").exists()


def test_cache_worlds_in_parallel_equal_sequential_simulation(tmp_path):
    """cache_worlds simulates the uncached worlds in worker processes, one object per task: each world is the
    one a sequential run simulates (every field of every exploration, the objects and the meta), and a
    cached world is not simulated again."""
    dcfg = {"kind": "simulated", **SMALL}
    paths = cache.cache_worlds(dcfg, tmp_path / "par", [3, 5], n_jobs=2, progress=True)
    assert [p.name.split("_s")[1].split("_")[0] for p in paths] == ["3", "5"]
    assert all((p / "dataset.json").exists() for p in paths)
    mine = {str(p) for p in paths}
    assert mine <= set(cache._HANDOFF)  # handed to the next load, not read back
    for seed in (3, 5):
        par = cache.dataset_from_config({**dcfg, "seed": seed}, tmp_path / "par")
        again = cache.dataset_from_config({**dcfg, "seed": seed}, tmp_path / "par")  # now read from disk
        for a, b in zip(par.explorations, again.explorations, strict=True):
            for field in dataclasses.fields(a):
                va, vb = getattr(a, field.name), getattr(b, field.name)
                if isinstance(va, np.ndarray):
                    assert va.dtype == vb.dtype and np.array_equal(va, vb), field.name
                else:
                    assert va == vb, field.name
        assert par.meta == again.meta and par.objects == again.objects
        seq = cache.dataset_from_config({**dcfg, "seed": seed}, tmp_path / "seq")
        assert par.objects == seq.objects and par.meta == seq.meta and par.sensor == seq.sensor
        for a, b in zip(par.explorations, seq.explorations, strict=True):
            for field in dataclasses.fields(a):
                va, vb = getattr(a, field.name), getattr(b, field.name)
                if isinstance(va, np.ndarray) or isinstance(vb, np.ndarray):
                    assert va is not None and vb is not None and np.array_equal(va, vb), field.name
                else:
                    assert va == vb, field.name
    assert not mine & set(cache._HANDOFF)  # each handed over once (other tests of this process may hold others)
    stamp = [(p / "dataset.json").stat().st_mtime_ns for p in paths]
    assert cache.cache_worlds(dcfg, tmp_path / "par", [3, 5], n_jobs=2) == paths
    assert [(p / "dataset.json").stat().st_mtime_ns for p in paths] == stamp  # found, not simulated again
    with pytest.raises(ValueError, match="^n_jobs: expected a positive integer or -1"):
        cache.cache_worlds(dcfg, tmp_path, [3], n_jobs=0)
    with pytest.raises(ValueError, match="^dcfg: only a simulated dataset has worlds"):
        cache.cache_worlds({"kind": "recorded", "path": "x"}, tmp_path, [3])


def test_equal_settings_share_a_cache_key_and_different_ones_do_not():
    """6 and 6.0, an explicit default, 20 of 20 objects and the WTS named are the default dataset; found by an
    audit: each used to simulate again under a key of its own."""
    base = {"objects": "paper20", "explorations": 5, "seed": 0}

    def key(**kw):
        return cache.cache_path(cache.simulation_settings({**base, **kw}), "D").name

    same = [
        {},
        {"exploration": {"max_readings": 200}},
        {"exploration": {"force_median_n": 6}},
        {"exploration": {"force_median_n": 6.0, "min_readings": 30.0}},
        {"exploration": {"force_range_n": [1, 20]}},
        {"num_objects": 20},
        {"sensor": "wts"},
    ]
    assert len({key(**kw) for kw in same}) == 1
    different = [{"exploration": {"max_readings": 199}}, {"num_objects": 19}, {"sensor": "14x6@3.5"}, {"seed": 1}]
    assert len({key(**kw) for kw in different} | {key()}) == len(different) + 1
    with pytest.raises(ValueError, match="dataset.exploration: .*unexpected keyword"):
        cache.simulation_settings({**base, "exploration": {"max_reading": 5}})


def test_a_list_of_objects_gets_a_short_folder_name():
    from iclap_torch.sim import PAPER20_NAMES

    settings = cache.simulation_settings({"objects": list(PAPER20_NAMES[1:]), "explorations": 1, "seed": 0})
    name = cache.cache_path(settings, "D").name
    assert name.startswith("list19_e1_s0_") and len(name) < 40  # the repr of the list used to be the name
    other = cache.simulation_settings({"objects": list(PAPER20_NAMES[2:]) + ["key"], "explorations": 1, "seed": 0})
    assert cache.cache_path(other, "D").name != name


def test_the_simulator_digest_covers_the_sensor_specs_outside_sim(tmp_path, monkeypatch):
    """A changed default pitch in data/dataset.py is a changed simulator."""
    import shutil

    pkg = Path(cache.__file__).resolve().parents[1]
    copy = tmp_path / "iclap_torch"
    shutil.copytree(pkg, copy, ignore=shutil.ignore_patterns("__pycache__"))
    before = cache.simulator_digest()
    monkeypatch.setattr(cache, "__file__", str(copy / "sim" / "cache.py"))
    assert cache.simulator_digest() == before  # the same sources, elsewhere
    ds = copy / "data" / "dataset.py"
    ds.write_text(ds.read_text().replace("(3.4, 3.4)", "(4.0, 4.0)"))
    assert cache.simulator_digest() != before
    (copy / "sim" / "cli.py").write_text("# the command line does not change the data\n")
    ds.write_text(ds.read_text().replace("(4.0, 4.0)", "(3.4, 3.4)"))
    assert cache.simulator_digest() == before
