"""The iclap command: uncaught interruptions, path errors and unreadable datasets become one line, not a traceback
(found by an audit of every subcommand)."""

from __future__ import annotations

import json

import pytest

from iclap_torch.cli import main


def test_ctrl_c_is_one_line_and_exit_130(monkeypatch, capsys, tmp_path):
    import iclap_torch.sim.simulator as simulator

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(simulator, "simulate_dataset", interrupted)
    assert main(["simulate", "--out", str(tmp_path / "d"), "--num-objects", "1", "--explorations", "1"]) == 130
    assert capsys.readouterr().err.strip() == "iclap simulate: interrupted"
    assert not (tmp_path / "d").exists()


def test_path_errors_and_unreadable_datasets_are_one_line(capsys, tmp_path):
    (tmp_path / "afile").write_text("x")
    assert main(["simulate", "--out", str(tmp_path / "afile" / "x"), "--num-objects", "1", "--explorations", "1"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("iclap simulate: ") and "Not a directory" in err and "Traceback" not in err
    assert main(["features-figure", str(tmp_path / "nonexist")]) == 2
    assert "iclap features-figure: " in capsys.readouterr().err
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "dataset.json").write_text("{not json")
    assert main(["features-figure", str(tmp_path / "bad")]) == 2
    assert "dataset.json" in capsys.readouterr().err


@pytest.mark.parametrize(
    "argv, what",
    [
        (["features-figure", "{d}", "--k", "0"], "--k: expected >= 1 words"),
        (["show", "{d}", "--samples", "--per-object", "1000"], "--per-object: expected 1..50"),
        (["simulate", "--out", "{t}/s", "--sensor", "4x4@1", "--full-scale", "0"], "full_scale must be 1..65535"),
    ],
)
def test_bad_numbers_are_named(argv, what, capsys, tmp_path):
    d = tmp_path / "d"
    assert main(["simulate", "--out", str(d), "--num-objects", "1", "--explorations", "1"]) == 0
    capsys.readouterr()
    assert main([a.format(d=d, t=tmp_path) for a in argv]) == 2
    assert what in capsys.readouterr().err
    if argv[0] == "simulate":  # --full-scale 0 used to become 4095 silently
        assert not (tmp_path / "s").exists()
    assert json.loads((d / "dataset.json").read_text())["format"] == "iclap-tactile"


def test_recognize_refuses_min_touches_above_max_touches(capsys, tmp_path):
    from iclap_torch.recognizers import ICPRecognizer
    from iclap_torch.sim import ExplorationConfig, simulate_dataset

    ds = simulate_dataset(
        "paper20", explorations=2, num_objects=2, config=ExplorationConfig(min_readings=5, max_readings=5)
    )
    model = ICPRecognizer().fit(ds).save(tmp_path / "m.npz")
    argv = ["recognize", "--model", str(model), "--sensor", "/dev/null", "--poses", "sim"]
    assert main(argv + ["--min-touches", "6", "--max-touches", "3"]) == 2
    assert "--min-touches: 6 is above --max-touches 3" in capsys.readouterr().err
    assert main(argv + ["--max-gap", "nan"]) == 2
    assert "--max-gap: expected a finite number" in capsys.readouterr().err


def test_library_argument_names_become_the_flags(capsys):
    from iclap_torch.sensors import cli as sensors_cli

    assert sensors_cli._err("min_taxels: expected an integer >= 1, got 0", sensors_cli._RECORD_FLAGS) == 2
    assert capsys.readouterr().err == "iclap: error: --min-taxels: expected an integer >= 1, got 0\n"
    sensors_cli._err("max_contacts: must be >= 1 or None, got 0", sensors_cli._RECOGNIZE_FLAGS)
    assert capsys.readouterr().err.startswith("iclap: error: --max-touches:")  # recognize's name for it
    sensors_cli._err("something: else")
    assert capsys.readouterr().err == "iclap: error: something: else\n"
