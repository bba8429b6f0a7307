"""The registration fuzzer (experiments/fuzz_registration.py) at CI size, and that its checks can fail."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from iclap_torch.registration.reference import ReferenceICPResult
from iclap_torch.runtime import load_script

fuzz = load_script(Path(__file__).resolve().parents[1] / "experiments" / "fuzz_registration.py", "fuzz_registration")


def test_a_few_dozen_random_problems_pass_every_hard_check():
    res = fuzz.run(seed=11, cases=36)
    assert res["problems"] == 36 and sum(res["by_kind"].values()) == 36
    assert fuzz.hard_failures(res) == {}, res["first_failures"]  # no error, non-finite error or reference mismatch


def test_problems_are_what_the_docstring_says():
    rng = np.random.default_rng(0)
    kinds = set()
    for _ in range(60):
        p = fuzz.draw_problem(rng)
        B, N, D = p["source"].shape
        M, P, _ = p["target"].shape
        assert 1 <= B <= 4 and 1 <= N <= 24 and 1 <= M <= 3 and 1 <= P <= 400 and D in (3, 4, 5)
        for b, n in enumerate(p["source_lengths"]):
            assert np.isfinite(p["source"][b, :n]).all() and np.isnan(p["source"][b, n:]).all()
        if p["kind"] == "lattice":
            valid = p["target"][0, : p["target_lengths"][0], :3]
            assert np.array_equal(valid, np.round(valid))
        kinds.add(p["kind"])
    assert kinds == set(fuzz.KINDS)


def test_a_wrong_reference_or_engine_is_caught(monkeypatch):
    rng = np.random.default_rng(3)
    p = next(q for q in (fuzz.draw_problem(rng) for _ in range(100)) if q["kind"] == "continuous")
    assert fuzz.check_problem(p) == []
    real = fuzz.reference_icp

    def off_by_one(*a, **k):
        r = real(*a, **k)
        return ReferenceICPResult(r.error * 1.01 + 1e-3, r.rotation, r.translation, r.converged, r.iterations)

    monkeypatch.setattr(fuzz, "reference_icp", off_by_one)
    assert fuzz.check_problem(p) == (
        ["reference"] if min(*p["source_lengths"], *p["target_lengths"]) >= 3 else ["reference-degenerate"]
    )
    two = dict(p, target_lengths=np.minimum(p["target_lengths"], 2))  # rank <= 1: the rotation is not unique
    two["target"] = p["target"].copy()
    two["target"][:, 2:] = np.nan
    assert fuzz.check_problem(two) == ["reference-degenerate"]
    assert fuzz.hard_failures({"failures": {"continuous D=3: reference-degenerate": 1, "x: engines": 2}}) == {}
    monkeypatch.setattr(fuzz, "reference_icp", real)
    real_icp = fuzz.batched_icp

    def torch_engine_one_more(*a, **k):
        r = real_icp(*a, **k)
        return r._replace(iterations=r.iterations + 1) if k.get("engine") == "torch" else r

    monkeypatch.setattr(fuzz, "batched_icp", torch_engine_one_more)
    assert "engines" in fuzz.check_problem(p)


def test_bad_arguments():
    with pytest.raises(ValueError, match="seconds / cases"):
        fuzz.run(0)
    with pytest.raises(ValueError, match="cases: must be an integer >= 1"):
        fuzz.run(0, cases=0)
    with pytest.raises(ValueError, match="seconds: must be > 0"):
        fuzz.run(0, seconds=-1.0)
