"""Argument validation of the paired bootstrap (iclap_torch.evaluation.stats) and of EvaluationResult."""

from __future__ import annotations

import numpy as np
import pytest
from test_stats import hand_result

from iclap_torch.evaluation import (
    EvaluationResult,
    bootstrap_rates,
    format_differences_markdown,
    paired_difference,
    paired_differences,
    table1_pairs,
)
from iclap_torch.evaluation.stats import format_rate_intervals_markdown


@pytest.fixture(scope="module")
def res() -> EvaluationResult:
    # two folds, method a better than b; m = 1 only
    return hand_result([(0, 0, [1, 0, 1, 1], [0, 0, 1, 0]), (0, 1, [1, 1, 0, 1], [1, 0, 0, 0])])


# ------------------------------------------------------------------ results / other


@pytest.mark.parametrize(
    "bad, what",
    [
        ({"a": None}, r"results: .*got dict"),
        ("a", r"results: .*got str"),
        (b"ab", r"results: .*got bytes"),
        (3, r"results: .*got int"),
        (None, r"results: .*got NoneType"),
        ([1, 2], r"results\[0\]: expected an EvaluationResult, got int"),
    ],
)
def test_bad_results_raise_a_type_error_naming_results(bad, what):
    # strings and mappings used to be iterated (a one-character string recursed without end)
    with pytest.raises(TypeError, match=what):
        paired_difference(bad, "a", "b", n_boot=10)
    with pytest.raises(TypeError, match="results"):
        bootstrap_rates(bad, n_boot=10)


def test_a_mapping_of_results_is_refused_not_recursed(res):
    with pytest.raises(TypeError, match="results: .*dict"):
        paired_difference({"a": res}, "a", "b", n_boot=10)
    with pytest.raises(TypeError, match="results: .*dict"):
        paired_difference({"w0": res}, "a", "b", n_boot=10)


def test_nested_and_empty_lists_are_refused(res):
    with pytest.raises(TypeError, match=r"results\[0\]: .*got list"):
        paired_difference([[res]], "a", "b", n_boot=10)
    with pytest.raises(TypeError, match=r"results\[1\]: .*got str"):
        paired_differences([res, "b"], n_boot=10)
    with pytest.raises(ValueError, match="results: .*empty"):
        bootstrap_rates([], n_boot=10)


def test_bad_other_is_named_other(res):
    with pytest.raises(TypeError, match="other: .*got str"):
        paired_difference(res, "a", "b", other="b", n_boot=10)
    with pytest.raises(TypeError, match=r"other\[0\]"):
        paired_difference(res, "a", "b", other=[{"b": res}], n_boot=10)


def test_a_list_of_one_result_is_the_result_and_two_are_worlds(res):
    one = paired_difference(res, "a", "b", n_boot=200, seed=3)
    listed = paired_difference([res], "a", "b", n_boot=200, seed=3)
    np.testing.assert_array_equal(one.mean, listed.mean)
    np.testing.assert_array_equal(one.ci_low, listed.ci_low)
    two = paired_difference([res, res], "a", "b", n_boot=50)
    assert two.n_worlds == 2
    np.testing.assert_allclose(two.mean, one.mean)


# ------------------------------------------------------------------ method names and pairs


def test_a_single_method_name_is_one_method(res):
    boot = bootstrap_rates(res, "a", n_boot=100, seed=1)
    assert boot.methods == ["a"]  # not the characters of the string
    both = bootstrap_rates(res, ["a", "b"], n_boot=100, seed=1)
    np.testing.assert_array_equal(boot.estimate[0], both.estimate[0])
    assert boot.estimate[0, 0] == pytest.approx(6 / 8)


def test_multi_character_name_is_not_split(res):
    with pytest.raises(ValueError, match="method: 'ab' is not in this result"):
        bootstrap_rates(res, "ab", n_boot=10)


def test_bad_method_lists(res):
    with pytest.raises(TypeError, match=r"methods\[1\]: expected a method name"):
        bootstrap_rates(res, ["a", 3], n_boot=10)
    with pytest.raises(TypeError, match="methods: "):
        bootstrap_rates(res, 5, n_boot=10)
    with pytest.raises(TypeError, match="methods: "):
        bootstrap_rates(res, {"a": 1}, n_boot=10)
    with pytest.raises(ValueError, match=r"methods: duplicate method names \['a'\]"):
        bootstrap_rates(res, ["a", "b", "a"], n_boot=10)


def test_method_a_and_method_b_must_be_names(res):
    with pytest.raises(TypeError, match="method_a: expected a method name"):
        paired_difference(res, 1, "b", n_boot=10)
    with pytest.raises(TypeError, match="method_b: expected a method name"):
        paired_difference(res, "a", ["b"], n_boot=10)
    with pytest.raises(ValueError, match="method_b: compare 'a' with another method"):
        paired_difference(res, "a", "a", n_boot=10)


def test_pairs_must_be_tuples_of_two_names(res):
    with pytest.raises(TypeError, match=r"pairs\[0\]: expected a \(method_a, method_b\) tuple"):
        paired_differences(res, ["ab"], n_boot=10)  # used to read as ("a", "b")
    with pytest.raises(TypeError, match="pairs: expected a sequence"):
        paired_differences(res, "ab", n_boot=10)
    with pytest.raises(TypeError, match=r"pairs\[0\]: "):
        paired_differences(res, [("a", "b", "c")], n_boot=10)
    with pytest.raises(TypeError, match=r"pairs\[0\]\[1\]: "):
        paired_differences(res, [("a", 2)], n_boot=10)
    with pytest.raises(TypeError, match=r"pairs\[0\]: "):
        paired_differences(res, ("a", "b"), n_boot=10)  # one tuple, not a list of them
    diffs = paired_differences(res, [("a", "b")], n_boot=100, seed=0)
    assert list(diffs) == [("a", "b")]
    assert diffs["a", "b"].mean[0] == pytest.approx(6 / 8 - 2 / 8)


def test_table1_pairs_refuses_a_string():
    with pytest.raises(TypeError, match="methods: .*string"):
        table1_pairs("icp")
    assert table1_pairs(["iclap/hu", "icp", "bow/hu"]) == [("iclap/hu", "icp"), ("iclap/hu", "bow/hu")]


# ------------------------------------------------------------------ touches and numbers


def test_touches_string_is_refused_not_read_as_digits(res):
    with pytest.raises(TypeError, match="touches: expected a touch count or a sequence"):
        paired_difference(res, "a", "b", touches="15", n_boot=10)
    with pytest.raises(TypeError, match="touches: "):
        bootstrap_rates(res, touches="1", n_boot=10)
    with pytest.raises(TypeError, match=r"touches\[0\]: expected an integer"):
        bootstrap_rates(res, touches=[1.5], n_boot=10)
    with pytest.raises(TypeError, match=r"touches\[1\]: "):
        bootstrap_rates(res, touches=[1, "5"], n_boot=10)


def test_touches_accepts_ints_and_one_int(res):
    a = bootstrap_rates(res, touches=1, n_boot=50, seed=0)
    b = bootstrap_rates(res, touches=[np.int64(1)], n_boot=50, seed=0)
    assert a.touches == b.touches == [1]
    np.testing.assert_array_equal(a.replicates, b.replicates)


def test_numbers_of_the_bootstrap(res):
    with pytest.raises(TypeError, match="n_boot: "):
        bootstrap_rates(res, n_boot=2.7)  # used to be truncated to 2
    with pytest.raises(TypeError, match="n_boot: "):
        bootstrap_rates(res, n_boot="100")
    with pytest.raises(TypeError, match="level: "):
        bootstrap_rates(res, n_boot=10, level="0.95")
    with pytest.raises(ValueError, match="level: "):
        bootstrap_rates(res, n_boot=10, level=float("nan"))
    with pytest.raises(TypeError, match="seed: "):
        bootstrap_rates(res, n_boot=10, seed=1.5)
    with pytest.raises(TypeError, match="levels: "):
        bootstrap_rates(res, n_boot=10, levels=3)
    with pytest.raises(TypeError, match="correct: "):
        bootstrap_rates(res, n_boot=10, correct=[True] * res.num_draws)
    boot = bootstrap_rates(res, n_boot=np.int64(20), level=np.float64(0.9), seed=np.int64(4), levels="draw")
    assert boot.levels == ("draw",) and boot.replicates.shape == (20, 2, 1)


def test_formatters_refuse_string_touches(res):
    diffs = paired_differences(res, [("a", "b")], n_boot=20)
    with pytest.raises(TypeError, match="touches: "):
        format_differences_markdown(diffs, touches="15")
    assert "m=1" in format_differences_markdown(diffs, touches=[1])
    boot = bootstrap_rates(res, n_boot=20)
    with pytest.raises(TypeError, match="touches: "):
        format_rate_intervals_markdown(boot, touches="1")
    assert "m=1" in format_rate_intervals_markdown(boot, touches=(1, 3))


# ------------------------------------------------------------------ EvaluationResult


def _kwargs(**over):
    n = 4
    kw = dict(
        methods=["a"],
        classes=[1, 2],
        class_names=["one", "two"],
        touches=[1],
        folds=[0],
        fold=np.zeros(n, int),
        object_id=np.array([1, 2, 1, 2]),
        m=np.ones(n, int),
        repeat=np.arange(n),
        size=np.ones(n, int),
        predictions={"a": np.array([1, 2, 2, 2])},
    )
    kw.update(over)
    return kw


def test_result_refuses_duplicate_classes():
    with pytest.raises(ValueError, match=r"classes: duplicate object ids \[1\]"):
        EvaluationResult(**_kwargs(classes=[1, 1], class_names=["one", "uno"]))


def test_result_refuses_true_objects_outside_classes():
    with pytest.raises(ValueError, match=r"object_id: true object ids \[7\] are not in classes"):
        EvaluationResult(**_kwargs(object_id=np.array([1, 2, 7, 2])))


def test_result_refuses_scores_of_another_shape():
    good = np.arange(8.0).reshape(4, 2)
    with pytest.raises(ValueError, match=r"scores\['a'\]: expected shape \(N, C\) = \(4, 2\)"):
        EvaluationResult(**_kwargs(scores={"a": good.T}))  # (2, 4): 8 values, used to be reshaped silently
    with pytest.raises(ValueError, match=r"scores\['a'\]: expected shape"):
        EvaluationResult(**_kwargs(scores={"a": good.ravel()}))
    with pytest.raises(ValueError, match=r"scores\['a'\]: expected shape"):
        EvaluationResult(**_kwargs(scores={"a": np.zeros((4, 3))}))
    with pytest.raises(ValueError, match=r"scores\['a'\]: "):
        EvaluationResult(**_kwargs(scores={"a": [["x", "y"]] * 4}))
    r = EvaluationResult(**_kwargs(scores={"a": good}))
    np.testing.assert_array_equal(r.scores["a"], good)
    np.testing.assert_array_equal(r.confusion("a"), [[1, 1], [0, 2]])


def test_result_round_trips_with_scores_and_without_draws(tmp_path):
    r = EvaluationResult(**_kwargs(scores={"a": np.arange(8.0).reshape(4, 2)}))
    back = EvaluationResult.from_json(r.to_json(tmp_path / "r.json"))
    np.testing.assert_array_equal(back.scores["a"], r.scores["a"])
    empty = EvaluationResult(
        **_kwargs(
            fold=[],
            object_id=[],
            m=[],
            repeat=[],
            size=[],
            predictions={"a": []},
            scores={"a": np.zeros((0, 2))},
        )
    )
    back = EvaluationResult.from_dict(empty.to_dict())
    assert back.scores["a"].shape == (0, 2)
