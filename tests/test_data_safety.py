"""Data safety: the dataset write lock, concurrent writers, kill -9 at every write step, orphans, `iclap check`.

Everything here is counted, never timed: processes are killed at a chosen write
step (the fault-injection hook of iclap_torch.data.durable), not after a delay.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import numpy as np
import pytest

from iclap_torch.data import (
    DatasetLock,
    DatasetLockedError,
    Exploration,
    OrphanFilesWarning,
    SensorSpec,
    append_exploration,
    load_dataset,
    save_dataset,
)
from iclap_torch.data.check import check_dataset
from iclap_torch.data.durable import WRITE_STEPS, set_fault_hook
from iclap_torch.data.lock import lock_holder

SPEC = SensorSpec("WTS 0614-34A", 14, 6, (3.4, 3.4), 4095)
REPO = Path(__file__).resolve().parents[1]

# A writer process: `python -c WRITER DIR TAG OPS...`; ops "a:NAME:K" append exploration K of
# object NAME, "s:K" save a one-exploration dataset over DIR. After each op returns it prints
# one line ("a TAG K OID IDX" / "s TAG K") and flushes, so the parent knows what returned.
_OPS = textwrap.dedent(
    """
    import os, signal, sys
    import numpy as np
    from iclap_torch.data import Exploration, ObjectInfo, SensorSpec, TactileDataset, append_exploration, save_dataset

    def exploration(tag, k):
        rng = np.random.default_rng([tag, k])
        T = 2 + k % 3
        pos = rng.normal(size=(T, 3))
        pos[:, 0] = tag
        pos[:, 1] = k
        return Exploration(0, 0, rng.integers(0, 4096, (T, 14, 6)), pos, np.arange(T) * 0.2)

    def run(root, tag, ops):
        for op in ops:
            kind, *rest = op.split(":")
            if kind == "a":
                name, k = rest[0], int(rest[1])
                oid, idx = append_exploration(root, exploration(tag, k), name, SensorSpec(), lock_timeout_s=None)
                print("a", tag, k, oid, idx, flush=True)
            else:
                k = int(rest[0])
                e = exploration(tag, k)
                ds = TactileDataset(SensorSpec(), [ObjectInfo(9, "saved")], [Exploration(9, 0, e.frames, e.positions, e.timestamps)])
                save_dataset(ds, root, overwrite=True, lock_timeout_s=None)
                print("s", tag, k, flush=True)
    """
)
WRITER = _OPS + "run(sys.argv[1], int(sys.argv[2]), sys.argv[3:])\n"
# One process, one import: forks a child per write step n = 1..S that runs OPS in BASE/kN and
# SIGKILLs itself at its n-th write step (fault hook); prints "n wait-status" per child.
KILL_EVERY_STEP = _OPS + textwrap.dedent(
    """
    from iclap_torch.data import durable
    base, S, ops = sys.argv[1], int(sys.argv[2]), sys.argv[3:]
    for n in range(1, S + 1):
        with open(f"{base}/k{n}.out", "w") as out:
            pid = os.fork()
            if pid == 0:
                count = [0]
                def hook(step, path, n=n):
                    count[0] += 1
                    if count[0] == n:
                        os.kill(os.getpid(), signal.SIGKILL)
                durable.set_fault_hook(hook)
                sys.stdout = out
                run(f"{base}/k{n}", 0, ops)
                os._exit(0)
        print(n, os.waitpid(pid, 0)[1], flush=True)
    """
)


def _env(**extra) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("ICLAP_FAULT")}
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    env.update({k: str(v) for k, v in extra.items()})
    return env


def _writer(root, tag, ops, **env) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-c", WRITER, str(root), str(tag), *ops],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=_env(**env),
    )


def _returned(out: str) -> list[tuple]:
    return [
        tuple(int(x) if x.lstrip("-").isdigit() else x for x in line.split())
        for line in out.splitlines()
        if line.strip()
    ]


def _load(root):
    """load_dataset, collecting orphan warnings (allowed after a crash)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        ds = load_dataset(root)
    others = [w for w in caught if not issubclass(w.category, OrphanFilesWarning)]
    assert not others, [str(w.message) for w in others]
    return ds, [w for w in caught if issubclass(w.category, OrphanFilesWarning)]


def _tags(ds) -> list[tuple[int, int]]:
    """(writer tag, k) of every exploration, from the positions the writer encoded."""
    return [(int(e.positions[0, 0]), int(e.positions[0, 1])) for e in ds.explorations]


def _exploration(seed: int, T: int = 3) -> Exploration:
    rng = np.random.default_rng(seed)
    return Exploration(0, 0, rng.integers(0, 4096, (T, 14, 6)), rng.normal(size=(T, 3)), np.arange(T) * 0.2)


# ---------------------------------------------------------------- the lock


def test_lock_times_out_naming_the_holder_and_is_reentrant(tmp_path):
    code = "import sys; from iclap_torch.data import DatasetLock\nwith DatasetLock(sys.argv[1], purpose='hold'):\n    print('locked', flush=True); sys.stdin.read()"
    holder = subprocess.Popen(
        [sys.executable, "-c", code, str(tmp_path)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        env=_env(),
    )
    try:
        assert holder.stdout.readline().strip() == "locked"
        info = lock_holder(tmp_path)
        assert info["pid"] == holder.pid and info["command"].startswith("hold")
        with pytest.raises(DatasetLockedError, match=rf"locked by pid {holder.pid} on .*hold.*gave up after"):
            append_exploration(tmp_path, _exploration(0), "mug", lock_timeout_s=0.05)
        with pytest.raises(DatasetLockedError, match=f"pid {holder.pid}"):
            check_dataset(tmp_path, lock_timeout_s=0)
        assert not (tmp_path / "dataset.json").exists()
    finally:
        holder.stdin.close()
        holder.wait(30)
    # released at exit: the same writer now goes through; the lock is re-entrant in one thread
    with DatasetLock(tmp_path, timeout_s=0):
        with DatasetLock(tmp_path, timeout_s=0):
            assert append_exploration(tmp_path, _exploration(0), "mug", lock_timeout_s=0) == (1, 0)
        assert lock_holder(tmp_path)["pid"] == os.getpid()
    with pytest.raises(ValueError, match="timeout_s"):
        DatasetLock(tmp_path, timeout_s=-1)


def test_lock_is_released_when_the_holder_is_killed(tmp_path):
    code = "import sys; from iclap_torch.data import DatasetLock\nwith DatasetLock(sys.argv[1]):\n    print('locked', flush=True); sys.stdin.read()"
    holder = subprocess.Popen(
        [sys.executable, "-c", code, str(tmp_path)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        env=_env(),
    )
    assert holder.stdout.readline().strip() == "locked"
    with pytest.raises(DatasetLockedError):
        DatasetLock(tmp_path, timeout_s=0).__enter__()
    holder.kill()
    holder.wait(30)
    with DatasetLock(tmp_path, timeout_s=0):  # no stale lock after kill -9
        pass


# ---------------------------------------------------------------- concurrent writers


def test_concurrent_appends_give_exactly_n_times_k_even_with_writers_killed_mid_write(tmp_path):
    """N writers x K appends at once, plus writers that kill -9 themselves at a write step."""
    root = tmp_path / "ds"
    N, K = 4, 6
    ops = lambda tag: [f"a:{'mug' if (tag + k) % 2 else 'pen'}:{k}" for k in range(K)]  # noqa: E731 - objects are created in the race too
    procs = [_writer(root, tag, ops(tag)) for tag in range(N)]
    # killed writers: at a step of their 1st, 3rd and 4th append (npz temp, index temp, after the npz rename)
    kill_at = {10: 3, 11: 27, 12: 38}
    procs += [_writer(root, tag, ops(tag), ICLAP_FAULT_KILL_AT=n) for tag, n in kill_at.items()]
    outs = {}
    for tag, p in zip(list(range(N)) + list(kill_at), procs):
        out, err = p.communicate(timeout=300)
        outs[tag] = (p.returncode, _returned(out), err)
    for tag in range(N):
        assert outs[tag][0] == 0, outs[tag][2]
        assert len(outs[tag][1]) == K
    for tag in kill_at:
        assert outs[tag][0] == -signal.SIGKILL, outs[tag][2]
    ds, orphan_warnings = _load(root)
    tags = _tags(ds)
    keys = [(e.object_id, e.index) for e in ds.explorations]
    assert len(set(keys)) == len(keys) and len(set(tags)) == len(tags)  # no duplicates
    survivors = [t for t in tags if t[0] < N]
    assert sorted(survivors) == [(tag, k) for tag in range(N) for k in range(K)]  # exactly N x K
    for tag in kill_at:
        returned = {(tag, r[2]) for r in outs[tag][1]}
        got = {t for t in tags if t[0] == tag}
        assert returned <= got and len(got - returned) <= 1  # every returned append; at most the one in flight
    # every append that returned names where it was stored, and that is where it is
    by_key = {(e.object_id, e.index): (int(e.positions[0, 0]), int(e.positions[0, 1])) for e in ds.explorations}
    for _tag, (_, rows, _) in outs.items():
        for _, t, k, oid, idx in rows:
            assert by_key[(oid, idx)] == (t, k)
    # indices are dense per object; a writer killed between the two writes leaves an orphan that is only reported
    for _oid, exps in ds.by_object().items():
        assert sorted(e.index for e in exps) == list(range(len(exps)))
    report = check_dataset(root, repair=True)
    assert {p.kind for p in report.problems} <= {"orphan", "temp"} and report.ok
    assert report.explorations == len(ds.explorations)
    assert not _load(root)[1]  # no orphan left after the repair
    print(
        f"{N} writers x {K} appends + {len(kill_at)} killed: {len(ds.explorations)} explorations, "
        f"{len(report.problems)} orphan/temp files repaired, {len(orphan_warnings)} orphan warning(s)"
    )


# ---------------------------------------------------------------- crash consistency


def _steps_of(root, ops) -> list[str]:
    log = root.parent / f"{root.name}.steps"
    p = _writer(root, 0, ops, ICLAP_FAULT_LOG=log)
    out, err = p.communicate(timeout=120)
    assert p.returncode == 0, err
    return log.read_text().splitlines()


def test_write_steps_are_ordered_npz_then_index_each_synced_and_renamed(tmp_path):
    steps = _steps_of(tmp_path / "ds", ["a:mug:0", "a:mug:1"])
    names = [s.split()[1:] for s in steps]
    per_file = [step for step, _ in names]
    assert per_file == (list(WRITE_STEPS) * 2 + ["stale-removed"]) + list(WRITE_STEPS) * 2
    files = [f for _, f in names]
    assert files[:5] == ["o001_e00.npz"] * 5 and files[5:10] == ["dataset.json"] * 5
    assert files[11:16] == ["o001_e01.npz"] * 5 and files[16:21] == ["dataset.json"] * 5


def test_kill9_at_every_write_step_leaves_a_loadable_dataset_with_every_returned_append(tmp_path):
    """SQLite-style crash test: one run per write step of 3 appends and an overwriting save, killed there."""
    ops = ["a:mug:0", "a:mug:1", "a:pen:2", "s:3"]
    steps = _steps_of(tmp_path / "probe", ops)
    print(f"{len(steps)} write steps, each killed once")
    if hasattr(os, "fork"):  # one child per step, forked from one process (no import per step)
        drv = subprocess.run(
            [sys.executable, "-c", KILL_EVERY_STEP, str(tmp_path), str(len(steps)), *ops],
            capture_output=True,
            text=True,
            env=_env(),
            timeout=600,
        )
        assert drv.returncode == 0, drv.stderr
        status = dict(tuple(map(int, line.split())) for line in drv.stdout.splitlines())
        runs = {
            n: (os.waitstatus_to_exitcode(status[n]), (tmp_path / f"k{n}.out").read_text())
            for n in range(1, len(steps) + 1)
        }
    else:  # pragma: no cover - Windows: no fork, no SIGKILL
        pytest.skip("needs os.fork and SIGKILL")
    for n in range(1, len(steps) + 1):
        root = tmp_path / f"k{n}"
        rc, out = runs[n]
        assert rc == -signal.SIGKILL, (n, rc)
        done = _returned(out)
        where = f"killed at step {n} ({steps[n - 1]}) after {len(done)} returned ops"
        if not (root / "dataset.json").exists():
            assert not done, where
            continue
        ds, _ = _load(root)
        saved = any(r[0] == "s" for r in done)
        tags = _tags(ds)
        if saved or (len(done) == 3 and tags == [(0, 3)]):  # the save returned, or its new index was in place
            assert tags == [(0, 3)] and ds.object_ids == [9], where
        else:
            returned = [(0, r[2]) for r in done]
            assert tags[: len(returned)] == returned and len(tags) <= len(returned) + 1, where
            for e, r in zip(ds.explorations, done):
                assert (e.object_id, e.index) == (r[3], r[4]), where
        # the survivor of any crash is repaired by `check --repair` and takes the next append
        report = check_dataset(root, repair=True)
        assert report.ok and {p.kind for p in report.problems} <= {"orphan", "temp"}, (
            where,
            [str(p) for p in report.problems],
        )
        before = len(ds.explorations)
        append_exploration(root, _exploration(n), "after")
        ds2, orphans = _load(root)
        assert len(ds2.explorations) == before + 1 and not orphans, where


def test_append_next_to_an_orphan_keeps_it_and_load_reports_it(tmp_path):
    append_exploration(tmp_path, _exploration(1), "mug")
    orphan = tmp_path / "o001_e01.npz"  # what a writer killed between its two writes leaves
    orphan.write_bytes((tmp_path / "o001_e00.npz").read_bytes())
    with pytest.warns(OrphanFilesWarning, match="o001_e01.npz"):
        load_dataset(tmp_path)
    assert append_exploration(tmp_path, _exploration(2), "mug") == (1, 1)
    doc = json.loads((tmp_path / "dataset.json").read_text())
    assert doc["explorations"][-1]["file"] == "o001_e01-1.npz"  # the orphan's name is not reused
    ds = _load(tmp_path)[0]
    np.testing.assert_array_equal(ds.explorations[1].frames, _exploration(2).frames)
    report = check_dataset(tmp_path)
    assert [p.kind for p in report.problems] == ["orphan"] and not report.ok
    (tmp_path / ".o001_e02.npz.abc.tmp").write_bytes(b"half")
    report = check_dataset(tmp_path, repair=True)
    assert [p.kind for p in report.problems] == ["orphan", "temp"] and report.ok
    assert (tmp_path / "orphans" / "o001_e01.npz").is_file() and (
        tmp_path / "orphans" / "o001_e02.npz.abc.tmp"
    ).is_file()
    assert not _load(tmp_path)[1]


def test_save_overwrite_never_changes_a_file_the_old_index_lists(tmp_path):
    ds_old = load_dataset(save_dataset(_one(1), tmp_path))
    before = {p.name: p.read_bytes() for p in tmp_path.glob("*.npz")}
    seen = []

    def hook(step, path):
        if step == "tmp-created" and path.name == "dataset.json":  # just before the new index
            seen.append({p.name: p.read_bytes() for p in tmp_path.glob("*.npz") if p.name in before})

    old = set_fault_hook(hook)
    try:
        save_dataset(_one(2), tmp_path, overwrite=True)
    finally:
        set_fault_hook(old)
    assert seen == [before]  # the old index's files are untouched until the new index is in place
    new = load_dataset(tmp_path)
    assert not np.array_equal(new.explorations[0].frames, ds_old.explorations[0].frames)
    assert sorted(p.name for p in tmp_path.glob("*.npz")) == [
        json.loads((tmp_path / "dataset.json").read_text())["explorations"][0]["file"]
    ]


def _one(seed):
    from iclap_torch.data import ObjectInfo, TactileDataset

    e = _exploration(seed)
    return TactileDataset(SPEC, [ObjectInfo(1, "a")], [Exploration(1, 0, e.frames, e.positions, e.timestamps)])


def test_failed_write_leaves_nothing_behind(tmp_path):
    append_exploration(tmp_path, _exploration(1), "mug")
    before = sorted(p.name for p in tmp_path.iterdir())

    def hook(step, path):
        if step == "tmp-written" and path.name == "dataset.json":
            raise OSError(28, "No space left on device")

    old = set_fault_hook(hook)
    try:
        with pytest.raises(OSError, match="No space"):
            append_exploration(tmp_path, _exploration(2), "mug")
    finally:
        set_fault_hook(old)
    # the index is the old one; the new .npz is an orphan (reported, repaired), no temp file is left
    ds, orphans = _load(tmp_path)
    assert len(ds.explorations) == 1 and len(orphans) == 1
    assert not list(tmp_path.glob(".*.tmp"))
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(before + ["o001_e01.npz"])


# ---------------------------------------------------------------- iclap check


def test_iclap_check_command(tmp_path, capsys):
    import argparse

    from iclap_torch import cli
    from iclap_torch.data.cli import register

    assert "iclap_torch.data.cli" in cli._COMMAND_MODULES  # `iclap check` (the full parser imports torch: not here)
    parser = argparse.ArgumentParser(prog="iclap")
    register(parser.add_subparsers(dest="command"))

    def main(argv):
        return cli.dispatch(parser, argv)

    append_exploration(tmp_path, _exploration(1), "mug")
    assert main(["check", str(tmp_path)]) == 0
    assert "1 explorations of 1 objects load; 0 problem(s)" in capsys.readouterr().out
    (tmp_path / "o005_e00.npz").write_bytes((tmp_path / "o001_e00.npz").read_bytes())
    assert main(["check", str(tmp_path)]) == 1
    out = capsys.readouterr().out
    assert "orphan:" in out and "o005_e00.npz" in out and f"iclap check {tmp_path} --repair" in out
    assert main(["check", str(tmp_path), "--repair"]) == 0
    assert "1 repaired, 0 left" in capsys.readouterr().out
    (tmp_path / "o001_e00.npz").write_bytes(b"PK\x03\x04 not really")
    assert main(["check", str(tmp_path), "--repair"]) == 1
    out = capsys.readouterr().out
    assert "file:" in out and "o001_e00.npz" in out and "not repairable" in out
    (tmp_path / "dataset.json").write_text("{")
    assert main(["check", str(tmp_path)]) == 1
    assert "index:" in capsys.readouterr().out
    assert main(["check", str(tmp_path / "nowhere")]) == 2
    assert "not a folder" in capsys.readouterr().err


def test_writes_keep_the_files_readable_as_the_folder_shares_them(tmp_path):
    """mkstemp makes 0600 files: a write used to take the group's and others' read access away."""
    from iclap_torch.data.durable import atomic_write

    shared = tmp_path / "shared"
    shared.mkdir()
    os.chmod(shared, 0o775)
    old = os.umask(0o002)  # a group-shared folder's umask
    try:
        atomic_write(shared / "new", lambda fh: fh.write(b"x"))
        assert (shared / "new").stat().st_mode & 0o777 == 0o664  # a new file: as open() under the umask
        os.umask(0o022)
        atomic_write(shared / "other", lambda fh: fh.write(b"x"))
        assert (shared / "other").stat().st_mode & 0o777 == 0o644
    finally:
        os.umask(old)
    os.chmod(shared / "new", 0o640)
    atomic_write(shared / "new", lambda fh: fh.write(b"y"))
    assert (shared / "new").stat().st_mode & 0o777 == 0o640  # a replaced file keeps its mode
    assert (shared / "new").read_bytes() == b"y"
