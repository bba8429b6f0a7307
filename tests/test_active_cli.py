"""CLI flags of the active live loop: recognize --suggest, emulate-wts --follow."""

import pytest

from iclap_torch.cli import build_parser, main
from iclap_torch.sensors.follow import SuggestionFile, suggestion_file


def test_recognize_suggest_and_emulate_follow_flags_parse():
    p = build_parser()
    a = p.parse_args(["recognize", "--model", "m.npz", "--sensor", "/dev/pts/9", "--poses", "sim", "--suggest"])
    assert a.suggest and a.suggest_file is None
    b = p.parse_args(["emulate-wts", "--simulate", "paper20", "--object", "scissors 1", "--follow"])
    assert b.follow and b.patience_steps == 25


def test_follow_needs_a_simulated_object(capsys, tmp_path):
    from iclap_torch.data import save_dataset
    from iclap_torch.sim import ExplorationConfig, simulate_dataset

    ds = simulate_dataset(
        "paper20", explorations=1, seed=0, object_ids=[11], config=ExplorationConfig(min_readings=5, max_readings=5)
    )
    save_dataset(ds, tmp_path / "d")
    rc = main(["emulate-wts", "--dataset", str(tmp_path / "d"), "--object", "wooden cuboid 1", "--follow"])
    assert rc == 2 and "--follow" in capsys.readouterr().err


def test_suggestion_file_round_trip(tmp_path):
    from iclap_torch.active import Touch

    ch = SuggestionFile(tmp_path / "s.json")
    assert ch.get() is None
    ch.put(Touch([1.0, 2.0, 3.0], [0.0, 0.0, 1.0], 0.5))
    ch.put(Touch([4.0, 5.0, 6.0], [0.0, 1.0, 0.0], 0.25))
    doc = ch.get()
    assert doc["id"] == 2 and doc["point"] == [4.0, 5.0, 6.0] and doc["angle"] == 0.25
    assert suggestion_file("/dev/pts/7").name == "iclap-wts-emulator-dev_pts_7.suggest.json"
    with pytest.raises(ValueError, match="suggestions"):
        from iclap_torch.sensors.follow import FollowScript

        FollowScript(None, None, object())


def test_recognize_surfaces_and_posterior_flags(capsys, tmp_path):
    from iclap_torch.data import save_dataset
    from iclap_torch.recognizers import ICPRecognizer
    from iclap_torch.sim import ExplorationConfig, simulate_dataset

    p = build_parser()
    a = p.parse_args(["recognize", "--model", "m.npz", "--sensor", "s", "--poses", "sim", "--suggest"])
    assert a.surfaces is None and a.posterior == "recognizer"
    ds = simulate_dataset(
        "paper20", explorations=2, seed=0, object_ids=[3, 11], config=ExplorationConfig(min_readings=6, max_readings=6)
    )
    save_dataset(ds, tmp_path / "d")
    model = ICPRecognizer().fit(ds).save(tmp_path / "m.npz")
    base = ["recognize", "--model", str(model), "--sensor", "/nonexistent/tty", "--poses", "sim"]
    # the surfaces and the policy's posterior belong to the suggesting policy
    assert main([*base, "--surfaces", str(tmp_path / "d")]) == 2
    assert "need --suggest" in capsys.readouterr().err
    assert main([*base, "--posterior", "policy"]) == 2
    assert "need --suggest" in capsys.readouterr().err
    assert main([*base, "--suggest", "--surfaces", str(tmp_path / "nowhere")]) == 2
    assert "--surfaces" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        p.parse_args([*base, "--posterior", "both"])


def test_suggestion_file_of_a_symlinked_device_is_the_devices(tmp_path):
    """recognize --suggest on a symlink to the emulator's pty must write where the emulator reads."""
    target = tmp_path / "pts_3"
    target.write_text("")
    (tmp_path / "wts").symlink_to(target)
    assert suggestion_file(str(tmp_path / "wts")) == suggestion_file(str(target))
    assert suggestion_file("/no/such/device").name == "iclap-wts-emulator-no_such_device.suggest.json"


def test_emulate_wts_names_an_unknown_object(capsys):
    rc = main(["emulate-wts", "--simulate", "paper20", "--object", "mug"])
    err = capsys.readouterr().err
    assert rc == 2 and "--object: no object 'mug' in paper20" in err and "scissors 1" in err
    rc = main(["emulate-wts", "--simulate", "paper20", "--object", "99"])
    assert rc == 2 and "an id 1..20" in capsys.readouterr().err
