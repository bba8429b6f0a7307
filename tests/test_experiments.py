"""Tests of the Hydra experiment scripts: config composition, the dataset cache, a real
multirun (2 x 2 sweep, joblib launcher) read back with TensorBoard's event reader, and
experiments/summarize.py on that sweep."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from hydra import compose, initialize_config_dir
from sklearn.base import clone

from iclap_torch.data import WTS_0614_34A, Exploration, ObjectInfo, TactileDataset, save_dataset
from iclap_torch.evaluation import EvaluationResult
from iclap_torch.runtime import load_script as load_script_file

ROOT = Path(__file__).resolve().parents[1]
CONF = ROOT / "conf"


def load_script(name: str):
    """The module of experiments/<name>.py (scripts are not a package; no sys.path change)."""
    return load_script_file(ROOT / "experiments" / f"{name}.py", f"experiments_{name}")


recognize = load_script("recognize")


def compose_cfg(overrides=()):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose(config_name="config", overrides=list(overrides))


def small_dataset(num_objects=3, explorations=3, readings=10, seed=0):
    """Objects 10 mm apart with blob-like frames whose size depends on the object."""
    rng = np.random.default_rng(seed)
    objs = [ObjectInfo(i + 1, f"obj{i + 1}") for i in range(num_objects)]
    rr, cc = np.mgrid[0:14, 0:6]
    exps = []
    for o in objs:
        for k in range(explorations):
            T = readings + int(rng.integers(0, 3))
            pos = rng.normal(0, 3.0, (T, 3)) + np.array([10.0 * o.id, 0, 0])
            r0, c0 = rng.uniform(3, 10, T), rng.uniform(1.5, 4.5, T)
            blob = np.exp(-((rr[None] - r0[:, None, None]) ** 2 + (cc[None] - c0[:, None, None]) ** 2) / (0.8 * o.id))
            frames = np.floor(np.clip(3000 * blob + rng.normal(0, 30, blob.shape) + 100, 0, 4095))  # counts
            exps.append(Exploration(o.id, k, frames, pos, baseline=np.full((14, 6), 100)))
    return TactileDataset(WTS_0614_34A, objs, exps)


# -- composition ---------------------------------------------------------------------------
@pytest.mark.parametrize("experiment", ["paper", "paper_learned", "table1", "fig6", "fig7", "fig8"])
def test_experiments_compose_and_instantiate(experiment):
    cfg = compose_cfg([f"experiment={experiment}"])
    recs = recognize.build_recognizers(cfg.methods)
    for est in recs.values():
        clone(est)  # scikit-learn estimators with plain (deep-copyable) params
    names = list(recs)
    if experiment in ("paper", "paper_learned", "table1"):
        paper = [
            "bow/tactile_sift",
            "bow/zernike",
            "bow/hu",
            "bow/raw",
            "icp",
            "iclap/tactile_sift",
            "iclap/zernike",
            "iclap/hu",
            "iclap/raw",
        ]
        assert names[:9] == paper  # the paper's rows, unchanged
        extra = [n for n in names[9:] if n != "iclap/learned"]
        # the learned rows are opt-in (experiment=paper_learned), so the main job stays short
        assert ("iclap/learned" in names) == (experiment == "paper_learned")
        assert recs["iclap/zernike"].get_params()["descriptor_params"] == {"degree": 8}
        # plus the label-geometry controls (issue 12), which Table I leaves out (family iclap-*)
        assert extra == [f"iclap-{g}/{d}" for d in ("tactile_sift", "zernike") for g in ("ordered", "pca")]
        assert recs["iclap-pca/zernike"].get_params()["labels"] == "pca"
        assert recs["iclap-pca/zernike"].get_params()["label_dim"] == 2
        assert recs["iclap-ordered/zernike"].get_params()["label_ordering"] == "spectral"
        assert recs["iclap/zernike"].get_params()["labels"] == "index"
    elif experiment == "fig6":
        assert names == ["bow/tactile_sift", "bow/zernike", "bow/hu", "bow/raw"]
    else:
        d = "tactile_sift" if experiment == "fig7" else "zernike"
        assert names == [f"bow/{d}", "icp", f"iclap/{d}"]
        assert list(cfg.figures[experiment].methods) == ["icp", f"bow/{d}", f"iclap/{d}"]
    if experiment == "paper_learned":  # the learned rows share the ICP and codebook settings of the run
        learned = recs["iclap/learned"].get_params()
        assert type(recs["iclap/learned"]).__name__ == "LearnedICLAPRecognizer"
        assert learned["k"] == 50 and learned["transform"] == "se3" and learned["max_iterations"] == 50
    if experiment in ("paper", "paper_learned"):
        figures = {"fig6", "fig7", "fig8", "labels", "all_methods"} | (
            {"learned"} if experiment == "paper_learned" else set()
        )
        assert {k for k, v in cfg.figures.items() if v is not None} == figures
        from omegaconf import OmegaConf

        assert OmegaConf.to_container(cfg, resolve=False)["publish_dir"] == "${hydra:runtime.cwd}/results/" + experiment
        assert list(cfg.dataset.seeds) == [0, 1, 2]


def test_groups_override_the_estimators():
    cfg = compose_cfg(
        [
            "descriptor=tactile_sift",
            "codebook.k=10",
            "icp=paper",
            "icp.label_scale=2.5",
            "bow.distance=chi2",
            "device=cpu",
            "~methods.icp",
        ]
    )
    recs = recognize.build_recognizers(cfg.methods)
    assert list(recs) == ["bow/tactile_sift", "iclap/tactile_sift"]
    bow, iclap = recs["bow/tactile_sift"].get_params(), recs["iclap/tactile_sift"].get_params()
    assert bow["k"] == 10 and bow["distance"] == "chi2" and bow["descriptor"] == "tactile_sift"
    assert iclap["k"] == 10 and iclap["transform"] == "paper" and iclap["label_scale"] == 2.5
    cfg = compose_cfg(["icp=multi", "methods=icp"])
    assert recognize.build_recognizers(cfg.methods)["icp"].get_params()["init"] == "multi"
    with pytest.raises(ValueError, match="methods"):
        recognize.build_recognizers(compose_cfg(["~methods.bow", "~methods.icp", "~methods.iclap"]).methods)


def test_recorded_dataset_and_bad_kind(tmp_path):
    save_dataset(small_dataset(), tmp_path / "ds")
    cfg = compose_cfg(["dataset=recorded", f"dataset.path={tmp_path / 'ds'}", "dataset.object_ids=[1,3]"])
    ds = recognize.build_dataset(cfg.dataset, cfg.data_dir)
    assert ds.object_ids == [1, 3]
    with pytest.raises(ValueError, match="dataset.kind"):
        recognize.build_dataset({"kind": "imagined"}, tmp_path)


# -- a real multirun ----------------------------------------------------------------------
@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("sweep")
    save_dataset(small_dataset(), tmp / "ds")
    sweep_dir = tmp / "multirun"
    cmd = [
        sys.executable,
        str(ROOT / "experiments" / "recognize.py"),
        "-m",
        "hydra/launcher=joblib",
        "hydra.launcher.n_jobs=2",
        "dataset=recorded",
        f"dataset.path={tmp / 'ds'}",
        "descriptor=hu,raw",
        "codebook.k=3,5",
        "eval.touches=[1,3]",
        "eval.repeats=2",
        "icp.max_iterations=10",
        "codebook.n_init=1",
        "tensorboard.embedding_samples=24",
        "num_threads=1",
        "progress=false",
        f"hydra.sweep.dir={sweep_dir}",
        f"publish_dir={tmp / 'published'}",
    ]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.run(
        cmd, cwd=tmp, env=env, capture_output=True, text=True, timeout=900
    )  # a bound for busy machines
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return sweep_dir


def job_dirs(sweep_dir):
    return sorted(p for p in sweep_dir.iterdir() if (p / "results.json").exists())


def test_multirun_job_folders_and_outputs(sweep):
    jobs = job_dirs(sweep)
    names = [p.name for p in jobs]
    assert len(jobs) == 4
    for d, k in [("hu", 3), ("hu", 5), ("raw", 3), ("raw", 5)]:
        assert any(f"codebook.k={k}" in n and f"descriptor={d}" in n for n in names), names
    assert not any("dataset.path" in n for n in names)  # excluded from the folder names
    for job in jobs:
        overrides = yaml.safe_load((job / ".hydra" / "overrides.yaml").read_text())
        desc = next(o.split("=")[1] for o in overrides if o.startswith("descriptor="))
        res = EvaluationResult.from_json(job / "results.json")
        assert res.methods == [f"bow/{desc}", "icp", f"iclap/{desc}"]
        assert res.touches == [1, 3] and res.settings["repeats"] == 2
        assert res.num_draws == 3 * 3 * 2 * 2  # folds x objects x touches x repeats
        for f in (
            "rates.png",
            "rates.md",
            "rates.csv",
            "table1.md",
            "table1.csv",
            "differences.md",
            "differences.csv",
            "rate_intervals.md",
            f"confusion/bow_{desc}_m3.png",
            "confusion/icp_m3.png",
            f"confusion/iclap_{desc}_m3.png",
        ):
            assert (job / f).stat().st_size > 0, f
        assert "Paper BoW" in (job / "table1.md").read_text()
        assert (job / "done.json").is_file() and (job / "rate_intervals.csv").stat().st_size > 0
        # each job publishes into its own subfolder of publish_dir (they used to overwrite each other)
        pub = sweep.parent / "published" / job.name
        assert EvaluationResult.from_json(pub / "results.json").to_dict()["draws"] == res.to_dict()["draws"]
    assert sorted(p.name for p in (sweep.parent / "published").iterdir()) == names


def test_multirun_tensorboard_events(sweep):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    from tensorboard.plugins.hparams import plugin_data_pb2

    for job in job_dirs(sweep):
        res = EvaluationResult.from_json(job / "results.json")
        desc = res.methods[0].split("/")[1]
        k = res.meta["config"]["codebook"]["k"]
        ea = EventAccumulator(str(job), size_guidance={"scalars": 0, "images": 0, "tensors": 0})
        ea.Reload()
        tags = ea.Tags()
        rates = res.rates()
        for method in res.methods:
            events = ea.Scalars(f"recognition_rate/{method}")
            assert [e.step for e in events] == [1, 3]
            np.testing.assert_allclose([e.value for e in events], [rates[method][1], rates[method][3]], rtol=1e-6)
            assert f"confusion/{method}" in tags["images"]
        diffs = res.paired_differences(n_boot=2000)  # the run's default stats settings
        for (a, b), d in diffs.items():
            tag = f"paired_difference/{a.replace('/', '_')}_vs_{b.replace('/', '_')}"
            np.testing.assert_allclose([e.value for e in ea.Scalars(tag)], d.mean, rtol=1e-6, atol=1e-7)
            np.testing.assert_allclose([e.value for e in ea.Scalars(f"{tag}/ci_low")], d.ci_low, rtol=1e-6, atol=1e-7)
            np.testing.assert_allclose([e.value for e in ea.Scalars(f"{tag}/ci_high")], d.ci_high, rtol=1e-6, atol=1e-7)
        for key in ("bow", "icp", "iclap"):
            assert f"hparam/{key}_rate@3" in tags["scalars"] and f"hparam/{key}_best_rate" in tags["scalars"]
        assert ea.Scalars("hparam/iclap_rate@3")[0].value == pytest.approx(rates[f"iclap/{desc}"][3], rel=1e-6)
        content = ea.PluginTagToContent("hparams")
        ssi = plugin_data_pb2.HParamsPluginData.FromString(content["_hparams_/session_start_info"]).session_start_info
        hp = ssi.hparams
        assert hp["descriptor.name"].string_value == desc
        assert hp["codebook.k"].number_value == k
        assert hp["icp.label_scale"].string_value == "auto" and hp["icp.transform"].string_value == "se3"
        assert hp["dataset.kind"].string_value == "recorded"
        exp = plugin_data_pb2.HParamsPluginData.FromString(content["_hparams_/experiment"]).experiment
        assert {m.name.tag for m in exp.metric_infos} >= {"hparam/iclap_rate@3", "hparam/bow_rate@3"}
        # projector embedding of the descriptors with object labels
        cfg_text = (job / "projector_config.pbtxt").read_text()
        assert f"descriptor_{desc}" in cfg_text
        emb_dir = next(job.glob(f"*/descriptor_{desc}"))
        labels = (emb_dir / "metadata.tsv").read_text().strip().splitlines()
        vectors = (emb_dir / "tensors.tsv").read_text().strip().splitlines()
        assert len(labels) == len(vectors) == 24
        assert {l.split(" ", 1)[1] for l in labels} <= {"obj1", "obj2", "obj3"}


def test_summarize_the_sweep(sweep, tmp_path):
    proc = subprocess.run(
        [sys.executable, str(ROOT / "experiments" / "summarize.py"), str(sweep), "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=300,
        env=dict(os.environ, PYTHONPATH=str(ROOT)),
    )
    assert proc.returncode == 0, proc.stderr
    for f in ("summary.md", "summary.csv", "table1.csv", "differences.csv", "comparison.png"):
        assert (tmp_path / f).stat().st_size > 0
    diffs = list(csv.DictReader(open(tmp_path / "differences.csv")))
    assert len(diffs) == 4 * 2 * 2  # jobs x (iclap-icp, iclap-bow) x touches
    for job in job_dirs(sweep):
        res = EvaluationResult.from_json(job / "results.json")
        rates = res.rates()
        for r in (r for r in diffs if r["job"] == job.name):
            assert float(r["mean"]) == pytest.approx(
                rates[r["method_a"]][int(r["m"])] - rates[r["method_b"]][int(r["m"])]
            )
            assert float(r["ci_low"]) <= float(r["mean"]) + 1e-9 <= float(r["ci_high"]) + 2e-9
            assert r["significant"] == str(int(float(r["ci_low"]) > 0 or float(r["ci_high"]) < 0))
    rows = list(csv.DictReader(open(tmp_path / "summary.csv")))
    assert len(rows) == 4 * 3 * 2  # jobs x methods x touches
    for job in job_dirs(sweep):
        rates = EvaluationResult.from_json(job / "results.json").rates()
        mine = [r for r in rows if r["job"] == job.name]
        assert len(mine) == 6
        for r in mine:
            assert float(r["rate"]) == pytest.approx(rates[r["method"]][int(r["m"])])
            assert r["descriptor"] in ("hu", "raw") and r["codebook.k"] in ("3", "5")
    t1 = list(csv.DictReader(open(tmp_path / "table1.csv")))
    assert len(t1) == 4 and {r["descriptor"] for r in t1} == {"hu", "raw"}
    md = (tmp_path / "summary.md").read_text()
    assert "| job | codebook.k | descriptor |" in md and md.count("Hu's moment") == 2
    empty = tmp_path / "empty"
    empty.mkdir()
    proc = subprocess.run(
        [sys.executable, str(ROOT / "experiments" / "summarize.py"), str(empty)],
        capture_output=True,
        text=True,
        timeout=60,
        env=dict(os.environ, PYTHONPATH=str(ROOT)),
    )
    assert proc.returncode == 1 and "no results.json" in proc.stderr


# -- several worlds ---------------------------------------------------------------------
def test_multi_world_run_concatenates_worlds_and_writes_differences(tmp_path, monkeypatch):
    """dataset.seeds runs the protocol once per world with the same methods; outputs carry the intervals."""
    built = []

    def fake_build(dcfg, data_dir, seed=None):
        built.append(seed)
        return small_dataset(seed=int(seed))

    monkeypatch.setattr(recognize, "build_dataset", fake_build)
    cfg = compose_cfg(
        [
            "descriptor=hu",
            "codebook.k=3",
            "codebook.n_init=1",
            "eval.touches=[1,3]",
            "eval.repeats=2",
            "icp.max_iterations=10",
            "icp.label_scale=1.0",
            "dataset.seeds=[4,7]",
            "progress=false",
            "tensorboard.embedding=false",
            "confusion.enabled=false",
            "stats.n_boot=200",
            "stats.touches=[3]",
        ]
    )
    res = recognize.run(cfg, tmp_path)
    assert built == [4, 7]
    assert res.worlds == [4, 7] and res.num_draws == 2 * 3 * 3 * 2 * 2
    back = EvaluationResult.from_json(tmp_path / "results.json")
    assert back.worlds == [4, 7]
    text = (tmp_path / "differences.md").read_text()
    assert "iclap/hu − icp" in text and "iclap/hu − bow/hu" in text and "2 world(s)" in text
    assert "Paired differences" in (tmp_path / "table1.md").read_text()
    with pytest.raises(ValueError, match="dataset.seeds"):
        recognize.dataset_seeds({"kind": "simulated", "seeds": [1, 1]})
    with pytest.raises(ValueError, match="dataset.seeds"):
        recognize.dataset_seeds({"kind": "recorded", "seeds": [1]})
    assert recognize.dataset_seeds({"kind": "simulated", "seeds": None}) is None


# -- the sensitivity study ---------------------------------------------------------------
def test_sensitivity_tiny_writes_the_csv_figure_and_tensorboard(tmp_path):
    sensitivity = load_script("sensitivity")

    cfg = compose_cfg(
        [
            "experiment=sensitivity",
            "dataset.num_objects=3",
            "dataset.explorations=3",
            "+dataset.exploration.min_readings=12",
            "+dataset.exploration.max_readings=12",
            "eval.touches=[1,3]",
            "eval.repeats=2",
            "codebook.k=3",
            "codebook.n_init=1",
            "icp.max_iterations=10",
            "icp.label_scale=1.0",
            "stats.n_boot=200",
            "sensitivity.seeds=[0]",
            "sensitivity.position_noise_mm=[0.0,1.0]",
            "sensitivity.placement=[[0.0,0.0],[3.0,5.0]]",
            "sensitivity.base_noise_mm=0.0",
            "sensitivity.figure_touches=[1,3]",
            f"data_dir={tmp_path / 'cache'}",
            "publish_dir=null",
            "progress=false",
        ]
    )
    assert [c for c in sensitivity.conditions(cfg.sensitivity)] == [
        {"position_noise_mm": 0.0, "placement_mm": 3.0, "placement_deg": 5.0},
        {"position_noise_mm": 1.0, "placement_mm": 3.0, "placement_deg": 5.0},
        {"position_noise_mm": 0.0, "placement_mm": 0.0, "placement_deg": 0.0},
    ]
    out = sensitivity.run_sensitivity(cfg, tmp_path / "run")
    rows = list(csv.DictReader(open(tmp_path / "run" / "sensitivity.csv")))
    assert list(rows[0]) == [
        "position_noise_mm",
        "placement_mm",
        "placement_deg",
        "method",
        "m",
        "rate",
        "ci_low",
        "ci_high",
    ]
    methods = {"icp", "bow/tactile_sift", "bow/zernike", "iclap/tactile_sift", "iclap/zernike"}
    assert {r["method"] for r in rows} == methods and len(rows) == 3 * 5 * 2
    for r in rows:
        assert 0.0 <= float(r["ci_low"]) <= float(r["rate"]) + 1e-9 <= float(r["ci_high"]) + 2e-9 <= 1.0 + 2e-9
    # BoW does not see positions: its rates are the same at both noise levels (same frames, same draws)
    bow = {
        (r["position_noise_mm"], r["m"]): r["rate"]
        for r in rows
        if r["method"] == "bow/zernike" and r["placement_mm"] == "3.0"
    }
    assert bow[("0.0", "1")] == bow[("1.0", "1")] and bow[("0.0", "3")] == bow[("1.0", "3")]
    diffs = list(csv.DictReader(open(tmp_path / "run" / "sensitivity_differences.csv")))
    assert {(r["method_a"], r["method_b"]) for r in diffs} == {
        ("iclap/tactile_sift", "icp"),
        ("iclap/tactile_sift", "bow/tactile_sift"),
        ("iclap/zernike", "icp"),
        ("iclap/zernike", "bow/zernike"),
    }
    assert (tmp_path / "run" / "sensitivity.png").stat().st_size > 0
    assert "iclap/zernike − icp" in (tmp_path / "run" / "sensitivity.md").read_text()
    res = EvaluationResult.from_json(tmp_path / "run" / "conditions" / "noise1_place3mm5deg" / "results.json")
    assert res.worlds == [0] and res.meta["condition"]["position_noise_mm"] == 1.0
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    ea = EventAccumulator(str(tmp_path / "run"), size_guidance={"scalars": 0})
    ea.Reload()
    events = ea.Scalars("sensitivity_noise/iclap_zernike_vs_icp/m3")
    assert [e.step for e in events] == [0, 100]
    assert out["wall_time_s"] > 0
    with pytest.raises(ValueError, match="design"):
        sensitivity.conditions({"design": "random"})


def test_add_position_noise_statistics_and_zero():
    from iclap_torch.sim.errors import add_position_noise

    ds = small_dataset(readings=200)
    same = add_position_noise(ds, 0.0, seed=1)
    for a, b in zip(ds.explorations, same.explorations):
        np.testing.assert_array_equal(a.positions, b.positions)
        np.testing.assert_array_equal(a.frames, b.frames)
    noisy = add_position_noise(ds, 2.0, seed=1, resolution_mm=None)
    d = np.concatenate([b.positions - a.positions for a, b in zip(ds.explorations, noisy.explorations)])
    np.testing.assert_allclose(d.std(0), 2.0, rtol=0.08)
    assert np.abs(d.mean(0)).max() < 0.2 and noisy.meta["added_position_noise_mm"] == 2.0
    with pytest.raises(ValueError, match="std_mm"):
        add_position_noise(ds, -1.0)


def test_place_explorations_is_a_rigid_placement_per_exploration():
    sensitivity = load_script("sensitivity")

    ds = small_dataset(readings=20)
    assert sensitivity.place_explorations(ds, 0.0, 0.0, seed=1) is ds
    moved = sensitivity.place_explorations(ds, 10.0, 20.0, seed=1)
    shifts = []
    for a, b in zip(ds.explorations, moved.explorations):
        np.testing.assert_array_equal(a.frames, b.frames)
        pa, pb = a.positions, b.positions
        da = np.linalg.norm(pa[:, None] - pa[None], axis=-1)
        db = np.linalg.norm(pb[:, None] - pb[None], axis=-1)
        np.testing.assert_allclose(da, db, atol=1e-9)  # rigid
        np.testing.assert_allclose(pa[:, 2], pb[:, 2])  # on the table: z unchanged
        # recover the rotation about the vertical and the offset (Procrustes in the plane)
        ca, cb = pa[:, :2].mean(0), pb[:, :2].mean(0)
        h = (pa[:, :2] - ca).T @ (pb[:, :2] - cb)
        theta = np.arctan2(h[0, 1] - h[1, 0], h[0, 0] + h[1, 1])
        assert abs(np.rad2deg(theta)) <= 20.0 + 1e-6
        R = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
        t = cb - R @ ca
        assert np.linalg.norm(t) <= 10.0 + 1e-6
        shifts.append(np.linalg.norm(t))
    assert np.std(shifts) > 0.5  # a different placement per exploration
    with pytest.raises(ValueError, match="offset_mm"):
        sensitivity.place_explorations(ds, -1.0, 0.0)


def test_dataset_config_with_another_simulated_sensor(tmp_path, monkeypatch):
    import iclap_torch.sim.simulator as sim
    from iclap_torch.sim import cache

    base = {
        "objects": "paper20",
        "explorations": 2,
        "seed": 3,
        "num_objects": 1,
        "exploration": {"min_readings": 4, "max_readings": 4},
    }
    # no sensor: the settings (and so the cache keys of existing datasets) are unchanged
    assert "sensor" not in cache.simulation_settings(dict(base, sensor=None))
    settings = cache.simulation_settings(dict(base, sensor="16x16@4.7"))
    assert settings["sensor"] == {
        "name": "array 16x16",
        "rows": 16,
        "cols": 16,
        "pitch_mm": [4.7, 4.7],
        "full_scale": 4095,
    }
    seen = {}
    real = sim.simulate_dataset

    def spy(**kw):
        seen.update(kw)
        return real(**kw)

    monkeypatch.setattr(sim, "simulate_dataset", spy)
    ds = cache.cached_simulation(settings, tmp_path)
    assert seen["sensor"].shape == (16, 16) and ds.sensor.shape == (16, 16)
    assert cache.cache_path(settings, tmp_path).name.startswith("paper20_n1_16x16_e2_s3_")
    assert cfg_sensor() == "16x16@4.7"


def cfg_sensor():
    return compose_cfg(["dataset.sensor=16x16@4.7", "descriptor.params=auto"]).dataset.sensor


def test_dataset_config_errors_reach_the_simulator_and_key_the_cache_only_when_set(tmp_path, monkeypatch):
    import iclap_torch.sim.simulator as sim
    from iclap_torch.sim import cache
    from iclap_torch.sim.errors import NO_ERRORS, PositioningErrors

    base = {
        "kind": "simulated",
        "objects": "paper20",
        "explorations": 1,
        "seed": 3,
        "num_objects": 1,
        "exploration": {"min_readings": 4, "max_readings": 4},
    }
    plain = cache.simulation_settings(base)
    assert "errors" not in plain
    for unset in (None, {}, NO_ERRORS.to_dict()):  # unset or all off: the key of a dataset without errors
        assert cache.simulation_settings(dict(base, errors=unset)) == plain
    settings = cache.simulation_settings(dict(base, errors={"calibration_bias_mm": 1.5}))
    assert settings["errors"] == PositioningErrors(calibration_bias_mm=1.5).to_dict()
    assert cache.cache_path(settings, tmp_path) != cache.cache_path(plain, tmp_path)
    with pytest.raises(ValueError, match="dataset.errors"):
        cache.simulation_settings(dict(base, errors={"calibration_bias_mm": -1.0}))
    seen = {}
    real = sim.simulate_dataset

    def spy(**kw):
        seen.update(kw)
        return real(**kw)

    monkeypatch.setattr(sim, "simulate_dataset", spy)
    cfg = compose_cfg(
        [
            f"data_dir={tmp_path}",
            "dataset.num_objects=1",
            "dataset.explorations=1",
            "+dataset.exploration.min_readings=4",
            "+dataset.exploration.max_readings=4",
        ]
    )
    assert cfg.dataset.errors.calibration_bias_mm == 2.0  # conf/dataset: the realistic error model
    ds = recognize.build_dataset(cfg.dataset, cfg.data_dir, seed=5)
    assert PositioningErrors(**seen["errors"]) == PositioningErrors(**dict(cfg.dataset.errors))
    assert seen["seed"] == 5 and ds.meta["errors"] == PositioningErrors(**dict(cfg.dataset.errors)).to_dict()


def _small_run_cfg(extra=()):
    return compose_cfg(
        [
            "descriptor=hu",
            "codebook.k=3",
            "codebook.n_init=1",
            "eval.touches=[2,4]",
            "eval.repeats=1",
            "icp.max_iterations=10",
            "icp.label_scale=1.0",
            "progress=false",
            "tensorboard.embedding=false",
            "confusion.enabled=false",
            "stats.n_boot=100",
            *extra,
        ]
    )


def test_reruns_skip_only_finished_runs_and_keep_no_stale_outputs(tmp_path, monkeypatch):
    """skip_done took a killed run (results.json is written first) as finished; a rerun into a folder kept the
    earlier run's files beside its own; touch counts outside the fixed columns gave empty interval tables."""
    built = []
    monkeypatch.setattr(recognize, "build_dataset", lambda dcfg, d, seed=None: built.append(1) or small_dataset())
    cfg = _small_run_cfg()
    res = recognize.run(cfg, tmp_path)
    assert (tmp_path / "done.json").is_file()
    assert recognize.finished_result(cfg, tmp_path).to_dict()["draws"] == res.to_dict()["draws"]
    text = (tmp_path / "rate_intervals.md").read_text()
    assert "| m=2 | m=4 |" in text  # no column of the fixed 1, 3, 5, ... list was evaluated: every m
    rows = (tmp_path / "rate_intervals.csv").read_text().splitlines()
    assert rows[0] == "method,m,rate,ci_low,ci_high" and len(rows) == 1 + 3 * 2
    assert "| m=2 | m=4 |" in (tmp_path / "differences.md").read_text()
    (tmp_path / "done.json").unlink()  # as after kill -9 between results.json and the end
    assert recognize.finished_result(cfg, tmp_path) is None
    (tmp_path / "recognize.log").write_text("log of the first run\n")
    other = _small_run_cfg(["~methods.bow"])
    recognize.run(other, tmp_path)
    assert EvaluationResult.from_json(tmp_path / "results.json").methods == ["icp", "iclap/hu"]
    assert not (tmp_path / "table1.md").exists()  # a BoW output of the first run: moved aside, not left stale
    prev = tmp_path / "previous_run"
    assert EvaluationResult.from_json(prev / "results.json").methods == ["bow/hu", "icp", "iclap/hu"]
    assert (prev / "table1.md").is_file() and (tmp_path / "recognize.log").is_file()


@pytest.mark.parametrize(
    "override, what",
    [
        ("stats.levels=[worlds]", "stats.levels"),
        ("stats.n_boot=0", "stats.n_boot"),
        ("stats.level=1.5", "stats.level"),
        ("confusion.m=7", "confusion.m"),
    ],
)
def test_settings_used_after_the_evaluation_are_checked_before_it(override, what, tmp_path, monkeypatch):
    built = []
    monkeypatch.setattr(recognize, "build_dataset", lambda dcfg, d, seed=None: built.append(1) or small_dataset())
    cfg = _small_run_cfg([override, "confusion.enabled=true"] if what == "confusion.m" else [override])
    with pytest.raises(ValueError, match=what):
        recognize.run(cfg, tmp_path)
    assert built == []  # nothing was simulated or evaluated


def test_an_unknown_method_in_stats_pairs_is_an_error(tmp_path, monkeypatch):
    built = []
    monkeypatch.setattr(recognize, "build_dataset", lambda dcfg, d, seed=None: built.append(1) or small_dataset())
    with pytest.raises(ValueError, match=r"stats.pairs: \['nope'\] is not a method of this run"):
        recognize.run(_small_run_cfg(["stats.pairs=[[iclap/hu,nope]]"]), tmp_path)  # used to be dropped silently
    assert built == []


def test_stats_settings_of_an_empty_or_missing_stats_group():
    from omegaconf import OmegaConf

    want = {"n_boot": 2000, "level": 0.95, "levels": ("world", "fold", "draw"), "seed": 0, "touches": [5, 10, 20]}
    assert recognize.stats_settings(OmegaConf.create({"stats": {}})) == want  # used to fail inside OmegaConf
    assert recognize.stats_settings(OmegaConf.create({})) == want
