"""Sweep launchers: every preset composes with Hydra's compose API, and a real 2 x 1 sweep runs on
the local Ray preset (loopback only, bounded in time, Ray stopped afterwards) and on Submitit's local
executor, with per-job results identical to the basic launcher's and summarize.py reading each sweep.

Needs the ``launchers`` extra (hydra-ray-launcher, hydra-submitit-launcher), which the ``test`` extra
includes: a missing plugin fails these tests (it is not skipped).
"""

from __future__ import annotations

import importlib
import importlib.util
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from hydra import compose, initialize_config_dir
from hydra.core.hydra_config import HydraConfig
from omegaconf import OmegaConf

from iclap_torch.data import save_dataset
from iclap_torch.evaluation import EvaluationResult
from iclap_torch.runtime import load_script as load_script_file

ROOT = Path(__file__).resolve().parents[1]
CONF = ROOT / "conf"


def load_script(name: str):
    """The module of experiments/<name>.py (scripts are not a package; no sys.path change)."""
    return load_script_file(ROOT / "experiments" / f"{name}.py", f"experiments_{name}")


recognize = load_script("recognize")
summarize = load_script("summarize")


def need(module: str):
    if importlib.util.find_spec(module) is None:
        pytest.fail(f"{module} is not installed: pip install -e '.[test]' (it includes the launchers extra)")


# -- every preset composes ---------------------------------------------------------------
PRESETS = {  # hydra/launcher option: (plugin module, launcher class, per-job threads with num_threads=auto)
    "basic": ("hydra", "BasicLauncher", None),
    "joblib": ("hydra_plugins.hydra_joblib_launcher", "JoblibLauncher", 1),  # n_jobs=-1: one job per core
    "local_parallel": ("hydra_plugins.hydra_joblib_launcher", "JoblibLauncher", max(1, (os.cpu_count() or 1) // 2)),
    "ray_local": ("hydra_plugins.hydra_ray_launcher", "RayLauncher", 1),
    "ray_cluster": ("hydra_plugins.hydra_ray_launcher", "RayLauncher", 2),
    "slurm": ("hydra_plugins.hydra_submitit_launcher", "SlurmLauncher", 4),
    "submitit_local": ("hydra_plugins.hydra_submitit_launcher", "LocalLauncher", 1),
}


def compose_with_hydra(overrides):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose(config_name="config", overrides=list(overrides), return_hydra_config=True)


@pytest.mark.parametrize("preset", list(PRESETS))
def test_every_launcher_preset_composes_and_instantiates(preset):
    module, cls, expect_threads = PRESETS[preset]
    need(module)
    cfg = compose_with_hydra([f"hydra/launcher={preset}"])
    launcher = cfg.hydra.launcher
    assert launcher._target_.endswith("." + cls)
    HydraConfig.instance().set_config(cfg)  # as in a job: ${hydra:...} resolves, job_threads reads the launcher
    try:
        params = OmegaConf.to_container(launcher, resolve=True)
        sweep_dir = Path(cfg.hydra.sweep.dir)
        threads = recognize.job_threads(cfg)
    finally:
        HydraConfig.instance().cfg = None
    module_name, _, class_name = params.pop("_target_").rpartition(".")
    obj = getattr(importlib.import_module(module_name), class_name)(**params)  # the plugin accepts every key
    assert type(obj).__name__ == cls
    assert threads == expect_threads
    assert sweep_dir.is_absolute()  # one sweep folder: absolute on the submitting machine
    if preset == "ray_local":
        init = launcher.ray.init
        assert init.address is None and init._node_ip_address == "127.0.0.1" and init.include_dashboard is False
        assert init.runtime_env.env_vars.OMP_WAIT_POLICY == "PASSIVE" and launcher.ray.remote.num_cpus == 1
    if preset == "ray_cluster":
        init = launcher.ray.init
        assert init.address == "auto" and "object_store_memory" in init and init.object_store_memory is None
    if preset == "slurm":
        assert launcher.cpus_per_task == 4 and "export OMP_WAIT_POLICY=PASSIVE" in launcher.setup
        assert launcher.array_parallelism == 64


def test_presets_do_not_shadow_plugin_configs():
    names = {p.stem for p in (CONF / "hydra" / "launcher").glob("*.yaml")}
    plugin_names = {"basic", "joblib", "ray", "ray_aws", "submitit_local", "submitit_slurm"}
    assert not names & plugin_names, names & plugin_names


def test_relative_sweep_dir_on_the_command_line_becomes_absolute(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    argv = ["-m", "hydra.sweep.dir=multirun/x", "descriptor=hu,raw", "hydra.sweep.subdir=${hydra.job.num}"]
    assert recognize.absolute_sweep_dir(argv) == [
        "-m",
        f"hydra.sweep.dir={tmp_path / 'multirun/x'}",
        "descriptor=hu,raw",
        "hydra.sweep.subdir=${hydra.job.num}",
    ]
    assert recognize.absolute_sweep_dir(["hydra.sweep.dir=/abs/y"]) == ["hydra.sweep.dir=/abs/y"]


# -- a real distributed sweep --------------------------------------------------------------
def tiny_dataset():
    from iclap_torch.data import WTS_0614_34A, Exploration, ObjectInfo, TactileDataset

    rng = np.random.default_rng(0)
    objs = [ObjectInfo(i + 1, f"obj{i + 1}") for i in range(3)]
    rr, cc = np.mgrid[0:14, 0:6]
    exps = []
    for o in objs:
        for k in range(3):
            T = 8 + int(rng.integers(0, 3))
            pos = rng.normal(0, 3.0, (T, 3)) + np.array([10.0 * o.id, 0, 0])
            r0, c0 = rng.uniform(3, 10, T), rng.uniform(1.5, 4.5, T)
            blob = np.exp(-((rr[None] - r0[:, None, None]) ** 2 + (cc[None] - c0[:, None, None]) ** 2) / (0.8 * o.id))
            frames = np.clip(3000 * blob + rng.normal(0, 30, blob.shape) + 100, 0, 4095)
            exps.append(Exploration(o.id, k, frames, pos, baseline=np.full((14, 6), 100)))
    return TactileDataset(WTS_0614_34A, objs, exps)


SWEEP = [
    "descriptor=hu,raw",
    "eval.touches=[1,3]",
    "eval.repeats=2",
    "icp.max_iterations=10",
    "codebook.k=3",
    "codebook.n_init=1",
    "tensorboard.enabled=false",
    "confusion.enabled=false",
    "progress=false",
    "~methods.icp",
]


def run_sweep(tmp, launcher_args, name, timeout=600, sweep_dir=None):
    """Run experiments/recognize.py -m on the tiny dataset in tmp; returns (sweep dir, wall s, output).

    The sweep folder is given relative (multirun/<name>, made absolute by recognize.py) unless sweep_dir.
    """
    cmd = [
        sys.executable,
        str(ROOT / "experiments" / "recognize.py"),
        "-m",
        *launcher_args,
        "dataset=recorded",
        f"dataset.path={tmp / 'ds'}",
        *SWEEP,
        f"hydra.sweep.dir={sweep_dir if sweep_dir is not None else 'multirun/' + name}",
    ]
    env = dict(os.environ, PYTHONPATH=str(ROOT), RAY_USAGE_STATS_ENABLED="0")
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=tmp, env=env, capture_output=True, text=True, timeout=timeout)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-6000:]
    return (sweep_dir or tmp / "multirun" / name), time.perf_counter() - t0, out


def ray_processes(marker: str) -> list:
    import psutil

    found = []
    for p in psutil.process_iter(["cmdline"]):
        try:
            if any(marker in part for part in (p.info["cmdline"] or [])):
                found.append(p)
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            pass
    return found


@pytest.fixture(scope="module")
def sweeps(tmp_path_factory):
    need("hydra_plugins.hydra_ray_launcher")
    need("hydra_plugins.hydra_submitit_launcher")
    tmp = tmp_path_factory.mktemp("launchers")
    save_dataset(tiny_dataset(), tmp / "ds")
    out = {"basic": run_sweep(tmp, ["num_threads=1"], "basic")}
    # Ray's session folder (sockets) must have a short path; its name marks the processes Ray starts
    ray_tmp = tempfile.mkdtemp(prefix="iclr", dir="/tmp")
    try:
        for attempt in (1, 2):  # Ray gives its raylet a fixed 30 s to start: one retry on a very loaded machine
            try:
                out["ray_local"] = run_sweep(
                    tmp,
                    [
                        "hydra/launcher=ray_local",
                        "hydra.launcher.ray.init.num_cpus=2",
                        f"+hydra.launcher.ray.init._temp_dir={ray_tmp}",
                    ],
                    "ray_local",
                )
                break
            except AssertionError as exc:
                if attempt == 2 or "timed out during startup" not in str(exc):
                    raise
                shutil.rmtree(tmp / "multirun" / "ray_local", ignore_errors=True)
        deadline = time.time() + 30
        while ray_processes(ray_tmp) and time.time() < deadline:  # the driver's exit stops its Ray instance
            time.sleep(0.5)
        left = ray_processes(ray_tmp)
        out["ray_left"] = [" ".join(p.cmdline()[:2]) for p in left]
        for p in left:  # ours (started by this test's sweep): stop them, and fail below
            p.kill()
    finally:
        shutil.rmtree(ray_tmp, ignore_errors=True)
    out["submitit_local"] = run_sweep(
        tmp,
        ["hydra/launcher=submitit_local", "hydra.launcher.cpus_per_task=1", "hydra.launcher.timeout_min=10"],
        "submitit_local",
    )
    for name in ("basic", "ray_local", "submitit_local"):
        print(f"{name}: {out[name][1]:.1f} s wall (load {os.getloadavg()[0]:.1f})")
    return out


def jobs_of(sweep_dir: Path) -> dict:
    return {
        p.name: EvaluationResult.from_json(p / "results.json")
        for p in sorted(sweep_dir.iterdir())
        if (p / "results.json").is_file()
    }


@pytest.mark.slow
@pytest.mark.parametrize("launcher", ["ray_local", "submitit_local"])
def test_distributed_sweep_matches_the_basic_launcher(sweeps, launcher):
    sweep_dir, _, _ = sweeps[launcher]
    basic, other = jobs_of(sweeps["basic"][0]), jobs_of(sweep_dir)
    assert sorted(other) == sorted(basic) and len(other) == 2  # one sweep folder, the same job folders
    assert [n.split("_", 1)[0] for n in sorted(other)] == ["0", "1"]
    assert (sweep_dir / "multirun.yaml").is_file()
    for job, res in other.items():
        ref = basic[job]
        assert res.methods == ref.methods and res.touches == ref.touches
        assert res.rates() == ref.rates()
        a, b = res.to_dict(), ref.to_dict()
        for key in ("classes", "folds", "draws", "predictions", "scores", "settings", "skipped"):
            assert a[key] == b[key], key  # every draw, prediction and score, exactly
        rt = res.meta["runtime"]
        assert rt["num_threads"] == 1 and rt["OMP_WAIT_POLICY"] == "PASSIVE"  # applied inside the job process
        assert ("ray_launcher" if launcher == "ray_local" else "submitit_launcher") in rt["launcher"]
        overrides = yaml.safe_load((sweep_dir / job / ".hydra" / "overrides.yaml").read_text())
        assert f"descriptor={res.methods[0].split('/')[1]}" in overrides
    if launcher == "ray_local":
        assert sweeps["ray_left"] == [], f"Ray processes left running: {sweeps['ray_left']}"
        # Ray 2.61 reports the machine's address for the node even with _node_ip_address=127.0.0.1
        # (docs/experiments.md#ray): recorded, not enforced
        assert all(res.meta["runtime"].get("ray_node_ip") for res in other.values())
    else:
        assert not (sweep_dir / ".submitit" / "%j").exists() or not any((sweep_dir / ".submitit" / "%j").iterdir())
        assert any((sweep_dir / ".submitit").glob("*/*_log.out"))  # Submitit's per-job logs


@pytest.mark.slow
def test_rerun_with_skip_done_runs_only_the_missing_job(sweeps, tmp_path):
    """After a failed job (here: its results.json removed), rerunning the sweep into its folder with
    skip_done=true runs that job only and leaves the finished one untouched."""
    src = sweeps["submitit_local"][0]
    sweep = tmp_path / "multirun" / "rerun"
    shutil.copytree(src, sweep)
    jobs = sorted(p for p in sweep.iterdir() if (p / "results.json").is_file())
    kept, lost = jobs
    before = (kept / "results.json").stat().st_mtime_ns
    reference = EvaluationResult.from_json(lost / "results.json").to_dict()
    (lost / "results.json").unlink()
    _, _, out = run_sweep(src.parent.parent, ["num_threads=1", "skip_done=true"], "rerun", sweep_dir=sweep)
    assert (kept / "results.json").stat().st_mtime_ns == before
    assert out.count("skip_done:") == 1 and kept.name in out
    again = EvaluationResult.from_json(lost / "results.json").to_dict()
    for key in ("draws", "predictions", "scores"):
        assert again[key] == reference[key], key


@pytest.mark.slow
@pytest.mark.parametrize("launcher", ["ray_local", "submitit_local"])
def test_summarize_reads_the_distributed_sweep(sweeps, launcher, tmp_path):
    sweep_dir = sweeps[launcher][0]
    files = summarize.summarize(sweep_dir, tmp_path)
    text = files["summary.md"].read_text()
    assert "2 jobs" in text and text.count("Hu's moment") == 1 and text.count("Raw moment") == 1
    rows = (tmp_path / "summary.csv").read_text().strip().splitlines()
    assert len(rows) == 1 + 2 * 2 * 2  # header + jobs x methods x touches
