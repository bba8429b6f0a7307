"""experiments/paired_compare.py (paired cluster bootstrap) and experiments/ablate_simulator.py (MI, small run)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from iclap_torch.evaluation import EvaluationResult
from iclap_torch.runtime import load_script


def _script(name):
    return load_script(Path(__file__).resolve().parents[1] / "experiments" / f"{name}.py", name)


ablate_simulator = _script("ablate_simulator")
paired_compare = _script("paired_compare")


def _result(pred_a, pred_b, truth, fold):
    n = len(truth)
    return EvaluationResult(
        methods=["a", "b"],
        classes=np.array([1, 2]),
        class_names=["x", "y"],
        touches=[10],
        folds=sorted(set(fold)),
        fold=np.asarray(fold),
        object_id=np.asarray(truth),
        m=np.full(n, 10),
        repeat=np.arange(n) % 3,
        size=np.full(n, 10),
        predictions={"a": np.asarray(pred_a), "b": np.asarray(pred_b)},
    )


def test_paired_bootstrap_known_answers():
    rng = np.random.default_rng(0)
    truth = np.repeat([1, 2], 30)
    fold = np.tile(np.repeat([0, 1, 2], 10), 2)
    same = rng.choice([1, 2], 60)
    r = paired_compare.paired_bootstrap(_result(same, same, truth, fold), "a", "b", 10)
    assert r["diff"] == 0 and r["lo"] == 0 and r["hi"] == 0  # identical methods: no difference, no spread
    r = paired_compare.paired_bootstrap(_result(truth, 3 - truth, truth, fold), "a", "b", 10)
    assert r["diff"] == 1 and r["lo"] == 1 and r["hi"] == 1 and r["clusters"] == 6
    # a small random difference: the interval covers the observed difference and is not degenerate
    b = np.where(rng.random(60) < 0.2, 3 - truth, truth)
    r = paired_compare.paired_bootstrap(_result(truth, b, truth, fold), "a", "b", 10)
    assert r["lo"] < r["diff"] < r["hi"] and r["diff"] == pytest.approx(np.mean(b != truth))
    with pytest.raises(ValueError, match="method"):
        paired_compare.paired_bootstrap(_result(truth, b, truth, fold), "a", "c", 10)
    with pytest.raises(ValueError, match="m:"):
        paired_compare.paired_bootstrap(_result(truth, b, truth, fold), "a", "b", 5)


def test_mutual_information_known_answers():
    objects = np.repeat(np.arange(4), 500)
    # words equal to objects: I = H(object) = 2 bits; words independent of objects: I ~ 0
    assert ablate_simulator.mutual_information_bits(objects, objects, k=4) == pytest.approx(2.0, abs=0.01)
    rng = np.random.default_rng(0)
    assert abs(ablate_simulator.mutual_information_bits(rng.integers(0, 4, 2000), objects, k=4)) < 0.01


def test_ablation_runs_at_small_size(tmp_path):
    rows = ablate_simulator.main(
        [
            "--explorations",
            "2",
            "--objects",
            "2",
            "--variants",
            "default,rigid",
            "--descriptors",
            "hu",
            "--k",
            "8",
            "--n-boot",
            "50",
            "--plot",
            str(tmp_path / "a.png"),
            "--json",
            str(tmp_path / "a.json"),
        ]
    )
    assert [r["variant"] for r in rows] == ["default", "rigid"]
    for r in rows:
        assert 0.0 <= r["hu_rate"] <= 1.0 and -0.1 < r["hu_mi_bits"] <= np.log2(2) + 0.1
        assert r["hu_rate_lo"] <= r["hu_rate"] <= r["hu_rate_hi"]  # the cluster-bootstrap interval
    assert (tmp_path / "a.json").exists() and (tmp_path / "a.png").stat().st_size > 0


def test_ablation_variants_name_real_switches():
    # every variant's settings are accepted by the simulator (no typo silently ignored)
    from dataclasses import replace

    from iclap_torch.sim import SensorModel, paper20_objects
    from iclap_torch.sim.simulator import ExplorationConfig

    for name, (_what, cfg, sm, switches) in ablate_simulator.VARIANTS.items():
        replace(ExplorationConfig(), **cfg)
        replace(SensorModel(), **sm)
        assert len(paper20_objects(**switches)) == 20, name


def test_bench_live_active_has_a_help_and_checks_its_arguments(capsys):
    """--help used to run the whole benchmark (the script had no argument parser)."""
    mod = load_script(Path(__file__).resolve().parents[1] / "experiments" / "bench_live_active.py")
    with pytest.raises(SystemExit) as ei:
        mod.parse_args(["--help"])
    assert ei.value.code == 0 and "--explorations" in capsys.readouterr().out
    args = mod.parse_args(["--touches", "3"])
    assert (args.explorations, args.touches, args.threads) == (10, 3, 2)
    with pytest.raises(SystemExit):
        mod.parse_args(["--touches", "0"])
    assert "--touches: must be >= 1" in capsys.readouterr().err
