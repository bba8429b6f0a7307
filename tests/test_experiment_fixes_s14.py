"""Fixes of experiments/paired_compare.py (clusters of several worlds), experiments/summarize.py (each job's
``stats`` settings) and experiments/sensitivity.py (one order of the placements for the figure and TensorBoard)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from iclap_torch.evaluation import EvaluationResult, paired_differences
from iclap_torch.runtime import load_script

ROOT = Path(__file__).resolve().parents[1]


def _script(name):
    return load_script(ROOT / "experiments" / f"{name}.py", name)


paired_compare = _script("paired_compare")
summarize = _script("summarize")
sensitivity = _script("sensitivity")


def _grid_result(methods, accuracy, worlds=1, folds=5, objects=20, repeats=3, touches=(10,), seed=0, world_ids=None):
    """Every (world, fold, object, m, repeat) one draw; method k right with probability accuracy[k]."""
    w, f, o, t, r = (
        a.ravel()
        for a in np.meshgrid(
            np.arange(worlds),
            np.arange(folds),
            np.arange(objects),
            np.asarray(touches),
            np.arange(repeats),
            indexing="ij",
        )
    )
    rng = np.random.default_rng(seed)
    preds = {k: np.where(rng.random(len(f)) < acc, o, (o + 1) % objects) for k, acc in zip(methods, accuracy)}
    world_ids = list(range(worlds)) if world_ids is None else list(world_ids)
    return EvaluationResult(
        methods=list(methods),
        classes=np.arange(objects),
        class_names=[f"obj{i}" for i in range(objects)],
        touches=list(touches),
        folds=list(range(folds)),
        fold=f,
        object_id=o,
        m=t,
        repeat=r,
        size=t.copy(),
        predictions=preds,
        world=np.asarray(world_ids)[w],
    )


# -- paired_compare: one cluster per held-out exploration of every world --------------------------
def test_paired_bootstrap_clusters_are_world_fold_object_cells(tmp_path, capsys):
    res = _grid_result(["a", "b"], [0.7, 0.5], worlds=2, folds=5, objects=20, repeats=3, world_ids=[3, 8])
    r = paired_compare.paired_bootstrap(res, "a", "b", 10, n_boot=500)
    assert r["clusters"] == 2 * 5 * 20 and r["draws"] == 2 * 5 * 20 * 3 and r["worlds"] == 2
    # the same draws with each (world, fold) as a fold of one world: the same clusters, the same interval
    flat = EvaluationResult(
        methods=res.methods,
        classes=res.classes,
        class_names=res.class_names,
        touches=res.touches,
        folds=list(range(10)),
        fold=np.searchsorted([3, 8], res.world) * 5 + res.fold,
        object_id=res.object_id,
        m=res.m,
        repeat=res.repeat,
        size=res.size,
        predictions=res.predictions,
    )
    assert paired_compare.paired_bootstrap(flat, "a", "b", 10, n_boot=500) == {**r, "worlds": 1}
    # one world of it: 100 clusters
    assert paired_compare.paired_bootstrap(res.world_result(3), "a", "b", 10, n_boot=500)["clusters"] == 100
    # the command line reports the clusters
    path = res.to_json(tmp_path / "results.json")
    rows = paired_compare.main([str(path), "--baseline", "b", "--json", str(tmp_path / "rows.json")])
    out = capsys.readouterr().out
    assert "600 draws in 200 held-out explorations" in out and "2 world(s)" in out
    assert json.loads((tmp_path / "rows.json").read_text())[0]["clusters"] == 200 == rows[0]["clusters"]


# -- summarize: each job's stats settings -----------------------------------------------------------
METHODS = ["bow/hu", "icp", "iclap/hu"]


def _job(sweep, name, stats, seed):
    res = _grid_result(METHODS, [0.6, 0.5, 0.75], worlds=2, folds=3, objects=4, repeats=4, touches=(5, 10), seed=seed)
    res.meta["config"] = {"stats": stats, "seed": seed}
    res.meta["overrides"] = [f"seed={seed}"]
    job = sweep / name
    res.to_json(job / "results.json")
    (job / ".hydra").mkdir(parents=True)
    (job / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump([f"seed={seed}"]))
    return res


def _diff_rows(path):
    return list(csv.DictReader(open(path)))


def test_summarize_uses_each_jobs_stats_settings(tmp_path):
    stats = {
        "n_boot": 300,
        "level": 0.9,
        "levels": ["draw"],
        "seed": 5,
        "touches": [10],
        "pairs": [["bow/hu", "icp"]],
    }
    res = _job(tmp_path / "sweep", "0_seed=1", stats, seed=1)
    _job(tmp_path / "sweep", "1_seed=2", stats, seed=2)
    summarize.summarize(tmp_path / "sweep", tmp_path / "out")
    rows = [r for r in _diff_rows(tmp_path / "out" / "differences.csv") if r["job"] == "0_seed=1"]
    # the Table I pairs and the job's extra pair, with the job's levels / n_boot / level / seed
    want = paired_differences(
        res,
        [("iclap/hu", "icp"), ("iclap/hu", "bow/hu"), ("bow/hu", "icp")],
        n_boot=300,
        level=0.9,
        levels=("draw",),
        seed=5,
    )
    assert [(r["method_a"], r["method_b"], int(r["m"])) for r in rows] == [
        (a, b, t) for (a, b) in want for t in (5, 10)
    ]
    for r in rows:
        w = want[(r["method_a"], r["method_b"])].at(int(r["m"]))
        for key in ("mean", "ci_low", "ci_high", "p_value"):
            assert float(r[key]) == pytest.approx(w[key], abs=1e-12), (r, key)
        assert r["significant"] == str(int(w["significant"]))
        assert (r["levels"], float(r["level"]), int(r["n_boot"])) == ("draw", 0.9, 300)
    md = (tmp_path / "out" / "summary.md").read_text()
    assert "90 % paired bootstrap interval over draw, 300 replicates" in md and "worlds/folds/draws" not in md
    assert "bow/hu − icp" in md and "m=10" in md and "m=5 " not in md  # stats.touches = [10]
    # --n-boot / --level replace the jobs' settings; the rest (levels, seed, pairs) stay the jobs'
    summarize.main([str(tmp_path / "sweep"), "--out", str(tmp_path / "out2"), "--n-boot", "200", "--level", "0.8"])
    rows = _diff_rows(tmp_path / "out2" / "differences.csv")
    assert {(r["levels"], r["level"], r["n_boot"]) for r in rows} == {("draw", "0.8", "200")}
    assert {(r["method_a"], r["method_b"]) for r in rows} >= {("bow/hu", "icp")}


def test_summarize_words_the_intervals_of_jobs_with_different_stats(tmp_path):
    _job(tmp_path / "sweep", "0_seed=1", {"levels": ["fold", "draw"], "n_boot": 100}, seed=1)
    res = _job(tmp_path / "sweep", "1_seed=2", {}, seed=2)  # the defaults of recognize.py
    summarize.summarize(tmp_path / "sweep", tmp_path / "out")
    md = (tmp_path / "out" / "summary.md").read_text()
    assert "0_seed=1: 95 % paired bootstrap interval over fold/draw, 100 replicates" in md
    assert "1_seed=2: 95 % paired bootstrap interval over world/fold/draw, 2000 replicates" in md
    rows = _diff_rows(tmp_path / "out" / "differences.csv")
    assert {r["levels"] for r in rows if r["job"] == "0_seed=1"} == {"fold/draw"}
    want = paired_differences(res, n_boot=2000)[("iclap/hu", "icp")].at(10)
    got = next(
        r for r in rows if (r["job"], r["method_a"], r["method_b"], r["m"]) == ("1_seed=2", "iclap/hu", "icp", "10")
    )
    assert float(got["ci_low"]) == pytest.approx(want["ci_low"]) and float(got["ci_high"]) == pytest.approx(
        want["ci_high"]
    )


# -- sensitivity: the placements in one order for the figure and TensorBoard --------------------------
@pytest.mark.filterwarnings("ignore:No artists with labels:UserWarning")  # no iCLAP - BoW pair here
def test_sensitivity_placement_steps_follow_the_figure_not_the_config_order(tmp_path, monkeypatch):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    import iclap_torch.evaluation.plots as plots

    conds = sensitivity.conditions(
        {
            "position_noise_mm": [0.5, 0.0],
            "placement": [[10.0, 20.0], [3.0, 5.0], [0.0, 0.0]],  # not in ascending order
            "base_noise_mm": 0.5,
            "base_placement": [3.0, 5.0],
        }
    )
    assert [(c["placement_mm"], c["placement_deg"]) for c in conds] == [(3, 5), (3, 5), (10, 20), (0, 0)]
    diff_rows, rows = [], []
    for c in conds:  # a value that tells the placement (and the noise) apart
        value = c["placement_mm"] / 100 + c["position_noise_mm"] / 1000
        base = {"method_a": "iclap/zernike", "method_b": "icp", "m": 5, "p_value": 0.5, "significant": False}
        diff_rows.append({**c, **base, "mean": value, "ci_low": value - 0.01, "ci_high": value + 0.01})
        rows.append({**c, "method": "icp", "m": 5, "rate": value, "ci_low": value, "ci_high": value})
    figures, new_figure = [], plots.new_figure

    def keep(*args, **kwargs):  # the figure of plot_sensitivity, to read its axes back
        fig, ax = new_figure(*args, **kwargs)
        figures.append(fig)
        return fig, ax

    monkeypatch.setattr(plots, "new_figure", keep)
    sensitivity.plot_sensitivity(diff_rows, tmp_path / "sensitivity.png", [5], 0.5, (3.0, 5.0))
    ax = figures[0].axes[1]  # iCLAP - ICP against the placement
    labels = [t.get_text() for t in ax.get_xticklabels()]
    assert labels == ["0 / 0", "3 / 5", "10 / 20"]
    (line,) = ax.get_lines()[:1]
    figure = dict(zip(line.get_xdata().tolist(), (line.get_ydata() / 100).tolist()))
    sensitivity.write_sensitivity_tensorboard(diff_rows, rows, tmp_path / "tb", 0.5, (3.0, 5.0), conds)
    ea = EventAccumulator(str(tmp_path / "tb"), size_guidance={"scalars": 0})
    ea.Reload()
    for tag in ("sensitivity_placement/iclap_zernike_vs_icp/m5", "sensitivity_rate_placement/icp/m5"):
        board = {e.step: e.value for e in ea.Scalars(tag)}
        assert board == pytest.approx({0: 0.0005, 1: 0.0305, 2: 0.1005}), tag
        assert board == pytest.approx(figure), tag  # step k in TensorBoard is x = k in sensitivity.png
    board = {e.step: e.value for e in ea.Scalars("sensitivity_noise/iclap_zernike_vs_icp/m5")}
    assert board == pytest.approx({0: 0.03, 50: 0.0305})  # the noise in 0.01 mm, as the figure's x in mm
    # the function that assigns both (from the conditions, or the rows of the figure)
    assert sensitivity.placement_steps(conds) == {(0.0, 0.0): 0, (3.0, 5.0): 1, (10.0, 20.0): 2}
    assert sensitivity.placement_steps(diff_rows) == sensitivity.placement_steps(conds)
