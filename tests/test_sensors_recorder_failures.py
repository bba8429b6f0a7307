"""Clean failures of `iclap record`: disk full, I/O error, read-only or vanished folder, lost sensor.

Faults come from fault-injecting journal files (a write budget, then an OSError) and
the dataset write hook, counted in bytes and records, never in time.
"""

from __future__ import annotations

import errno
import shlex
import shutil

import numpy as np
import pytest
from test_sensors_recorder import random_exploration

from iclap_torch.data import SensorSpec, load_dataset
from iclap_torch.data.durable import set_fault_hook
from iclap_torch.sensors import Faults, TouchScript, WTSEmulator, read_journal
from iclap_torch.sensors.cli import main
from iclap_torch.sensors.recorder import EXIT_SENSOR_LOST, EXIT_WRITE_FAILED
from iclap_torch.sensors.recorder import journal as journal_mod
from iclap_torch.sensors.recorder.journal import Journal

SPEC = SensorSpec("WTS 0614-34A", 14, 6, (3.4, 3.4), 4095)


class FaultyFile:
    """A real unbuffered file that takes ``budget`` bytes, then a short write, then raises OSError(code).

    ``on_write(k)`` (optional) runs before the k-th write call (1-based).
    """

    def __init__(self, path, budget: int | None, code: int = errno.ENOSPC, on_write=None) -> None:
        self._f = open(path, "x+b", buffering=0)
        self.budget, self.code, self.on_write, self.calls = budget, code, on_write, 0

    def write(self, data) -> int:
        self.calls += 1
        if self.on_write is not None:
            self.on_write(self.calls)
        if self.budget is None:
            return self._f.write(data)
        if self.budget <= 0:
            raise OSError(self.code, __import__("os").strerror(self.code))
        n = self._f.write(bytes(data[: self.budget]))  # a short write, as a filling disk gives
        self.budget -= n
        return n

    def fileno(self) -> int:
        return self._f.fileno()

    def close(self) -> None:
        self._f.close()

    @property
    def closed(self) -> bool:
        return self._f.closed


def _rig(tmp_path, T=12, seed=3, faults=None):
    e = random_exploration(T=T, seed=seed)
    script = TouchScript(e, step_ms=10)
    pose_file = tmp_path / "poses.csv"
    script.write_pose_csv(pose_file)
    emu = WTSEmulator(script, SPEC, faults=faults)
    return e, script, emu, f"sim:{pose_file}"


def _record(url, poses, out, journal, *extra):
    return main(
        [
            "record",
            "--sensor",
            url,
            "--poses",
            poses,
            "--object",
            "cup",
            "--out",
            str(out),
            "--journal",
            str(journal),
            "--rate",
            "100",
            "--quiet",
            *extra,
        ]
    )


def _one_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    return lines[0]


def _recover_from_message(line: str, capsys) -> int:
    cmd = shlex.split(line.split("once fixed, run: ", 1)[1])
    assert cmd[:2] == ["iclap", "recover"]
    rc = main(cmd[1:])
    capsys.readouterr()
    return rc


def test_journal_is_cut_to_its_last_whole_line_when_a_write_fails(tmp_path):
    path = tmp_path / "j.jsonl"
    jr = Journal(path, {"sensor": SPEC.to_json()}, opener=lambda p: FaultyFile(p, budget=600))
    written = 0
    with pytest.raises(OSError, match="No space"):
        for k in range(100):
            jr.write({"t": k, "h": 0.0, "v": [k % 7] * 84, "p": None, "q": None})
            written += 1
    assert jr.failed is not None and jr.frames == written and 0 < written < 100
    with pytest.raises(OSError):  # nothing is written after a failure
        jr.write({"end": "stopped"})
    jr.close()
    raw = path.read_bytes()
    assert raw.endswith(b"\n") and len(raw) == jr.size  # the short write was cut off
    j = read_journal(path)
    assert not j.truncated and len(j.frames) == written


@pytest.mark.parametrize("code, what", [(errno.ENOSPC, "disk full"), (errno.EIO, "I/O error")])
def test_record_stops_cleanly_on_a_journal_write_failure_and_recover_works(tmp_path, monkeypatch, capsys, code, what):
    e, script, emu, poses = _rig(tmp_path)
    out, journal = tmp_path / "ds", tmp_path / "j" / "rec.wtsj.jsonl"
    budget = 4000 + 20 * 400  # the header, the baseline and about 20 frame records
    monkeypatch.setattr(journal_mod, "_open_exclusive", lambda p: FaultyFile(p, budget=budget, code=code))
    with emu:
        rc = _record(emu.start_url(), poses, out, journal)
    line = _one_line(capsys.readouterr().err)
    assert rc == EXIT_WRITE_FAILED
    j = read_journal(journal)
    assert not j.truncated and j.end is None and len(j.frames) > 5
    assert what in line and f"holds {len(j.frames)} frames" in line
    assert f"iclap recover {journal} --out {out}" in line
    assert not (out / "dataset.json").exists()
    monkeypatch.undo()
    assert _recover_from_message(line, capsys) == 0  # the exact command of the message
    got = load_dataset(out).explorations[0]
    n = len(got)
    assert n >= 1
    np.testing.assert_array_equal(got.frames[: n - 1], e.frames[: n - 1])  # the first touches, exactly


def test_record_into_a_read_only_folder_says_nothing_was_recorded(tmp_path, monkeypatch, capsys):
    _, _, emu, poses = _rig(tmp_path)

    def read_only(path):
        raise OSError(errno.EROFS, "Read-only file system", str(path))

    monkeypatch.setattr(journal_mod, "_open_exclusive", read_only)
    with emu:
        rc = _record(emu.start_url(), poses, tmp_path / "ds", tmp_path / "rec.wtsj.jsonl")
    line = _one_line(capsys.readouterr().err)
    assert rc == EXIT_WRITE_FAILED
    assert "cannot create the journal" in line and "read-only file system" in line and "nothing was recorded" in line
    assert emu.frames_sent == 0  # acquisition never started


def test_dataset_write_failure_after_recording_keeps_the_journal_and_gives_the_command(tmp_path, capsys):
    e, _, emu, poses = _rig(tmp_path, T=6)
    out, journal = tmp_path / "ds", tmp_path / "rec.wtsj.jsonl"

    def hook(step, path):
        if path.suffix == ".npz" and step == "tmp-created":
            raise OSError(errno.EROFS, "Read-only file system", str(path))

    old = set_fault_hook(hook)
    try:
        with emu:
            rc = _record(emu.start_url(), poses, out, journal, "--max-contacts", "6")
    finally:
        set_fault_hook(old)
    line = _one_line(capsys.readouterr().err)
    assert rc == EXIT_WRITE_FAILED and "could not add the exploration" in line and "read-only file system" in line
    assert "holds" in line and "6 contacts" in line
    assert read_journal(journal).end == "contacts" and not (out / "dataset.json").exists()
    assert _recover_from_message(line, capsys) == 0
    np.testing.assert_array_equal(load_dataset(out).explorations[0].frames, e.frames)


def test_output_folder_vanishing_mid_recording_is_detected_and_the_journal_rescued(tmp_path, monkeypatch, capsys):
    e, _, emu, poses = _rig(tmp_path, T=6)
    out = tmp_path / "ds"
    journal = out / "journals" / "rec.wtsj.jsonl"

    def vanish(k):
        if k == 30:  # the 30th journal write: someone removes the output folder
            shutil.rmtree(out)

    monkeypatch.setattr(journal_mod, "_open_exclusive", lambda p: FaultyFile(p, budget=None, on_write=vanish))
    with emu:
        rc = _record(emu.start_url(), poses, out, journal, "--max-contacts", "6")
    line = _one_line(capsys.readouterr().err)
    assert rc == EXIT_WRITE_FAILED and "output folder vanished" in line and "rescued to" in line
    rescued = line.split("rescued to ", 1)[1].split(")", 1)[0]
    j = read_journal(rescued)
    assert not j.truncated and len(j.frames) >= 30 - 3
    monkeypatch.undo()
    try:
        assert _recover_from_message(line, capsys) == 0
        np.testing.assert_array_equal(load_dataset(out).explorations[0].frames[: len(e) - 1], e.frames[: len(e) - 1])
    finally:
        __import__("os").unlink(rescued)


def test_lost_sensor_saves_what_was_received_with_its_own_exit_code(tmp_path, capsys):
    e, _, emu, poses = _rig(tmp_path, T=20, seed=7, faults=Faults(disconnect_after=8 + 6 * 7 + 5))
    out = tmp_path / "ds"
    with emu:
        rc = _record(emu.start_url(), poses, out, tmp_path / "rec.wtsj.jsonl")
    cap = capsys.readouterr()
    line = _one_line(cap.err)
    assert rc == EXIT_SENSOR_LOST and "sensor lost" in line and "what was received is saved" in line
    got = load_dataset(out).explorations[0]
    assert 3 <= len(got) < 20
    np.testing.assert_array_equal(got.frames, e.frames[: len(got)])
