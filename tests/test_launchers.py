"""Sweep launchers: every preset composes with Hydra's compose API, and a real 2 x 1 sweep runs on
the local Ray preset, on the cluster preset joined to a loopback `ray start --head`, and on
Submitit's local executor, with per-job results identical to the basic launcher's and summarize.py
reading each sweep. Every socket any Ray process listens on is checked to be on loopback; every
run is bounded in time; Ray is stopped afterwards and checked gone. The SLURM preset is checked
through the sbatch script Submitit writes for it (no SLURM here).

Needs the ``launchers`` extra (hydra-ray-launcher, hydra-submitit-launcher), which the ``test`` extra
includes: a missing plugin fails these tests (it is not skipped).
"""

from __future__ import annotations

import importlib
import importlib.util
import ipaddress
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import psutil
import pytest
import yaml
from hydra import compose, initialize_config_dir
from hydra.core.hydra_config import HydraConfig
from omegaconf import OmegaConf

from iclap_torch.data import save_dataset
from iclap_torch.evaluation import EvaluationResult
from iclap_torch.runtime import load_script as load_script_file

# One xdist worker runs this whole module (pyproject: --dist loadgroup): the sweeps fixture is
# module-scoped, and two workers would each run every sweep.
pytestmark = pytest.mark.xdist_group("launchers")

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
        assert init.address == "local" and init._node_ip_address == "127.0.0.1" and init.include_dashboard is False
        assert cfg.hydra.callbacks.ray_loopback._target_ == "launch_callbacks.RayLoopback"  # keeps 127.0.0.1
        assert init.runtime_env.env_vars.OMP_WAIT_POLICY == "PASSIVE" and launcher.ray.remote.num_cpus == 1
    if preset == "ray_cluster":
        init = launcher.ray.init
        assert init.address == "auto" and "object_store_memory" in init and init.object_store_memory is None
        assert "ray_loopback" not in (cfg.hydra.callbacks or {})  # a cluster node needs its outward address
    if preset == "slurm":
        assert launcher.cpus_per_task == 4 and "export OMP_WAIT_POLICY=PASSIVE" in launcher.setup
        assert launcher.array_parallelism == 64


class Submitted(Exception):
    """Raised instead of running sbatch: carries the sbatch script and the executor's parameters."""


def no_task(cfg):  # the sweep's task function (pickled into the job files; never run here)
    return None


def test_slurm_preset_writes_the_sbatch_script_its_fields_say(tmp_path, monkeypatch):
    """The real SlurmLauncher.launch on a 2-job sweep, stopped where Submitit would run sbatch:
    the preset's fields (and command-line overrides) reach the sbatch script as SLURM flags.
    (No SLURM here: Submitit's check for srun is answered yes, sbatch is not run.)"""
    need("hydra_plugins.hydra_submitit_launcher")
    from hydra.core.utils import setup_globals
    from hydra.types import HydraContext
    from submitit.slurm.slurm import SlurmExecutor

    monkeypatch.setattr(SlurmExecutor, "affinity", classmethod(lambda cls: 2))  # "srun is installed"

    def submit(self, command):
        raise Submitted(self._make_submission_file_text(command, "uid"), dict(self.parameters))

    monkeypatch.setattr(SlurmExecutor, "_submit_command", submit)
    sweep = tmp_path / "sweep"
    overrides = [
        "hydra/launcher=slurm",
        "hydra.launcher.partition=cpu",
        "hydra.launcher.account=mylab",
        "hydra.launcher.timeout_min=90",
        "hydra.launcher.cpus_per_task=8",
        "hydra.launcher.gpus_per_node=1",
        'hydra.launcher.setup=["export OMP_WAIT_POLICY=PASSIVE","module load cuda"]',  # replaces the whole list
        f"hydra.sweep.dir={sweep}",
    ]
    texts = {}
    for name, extra in (("defaults", overrides[:1]), ("overridden", overrides)):
        cfg = compose_with_hydra(extra if name == "overridden" else [*extra, f"hydra.sweep.dir={sweep}"])
        setup_globals()
        HydraConfig.instance().set_config(cfg)
        try:
            params = OmegaConf.to_container(cfg.hydra.launcher, resolve=True)
            module_name, _, class_name = params.pop("_target_").rpartition(".")
            launcher = getattr(importlib.import_module(module_name), class_name)(**params)
            launcher.setup(
                hydra_context=HydraContext(config_loader=None, callbacks=None), task_function=no_task, config=cfg
            )
            with pytest.raises(Submitted) as sub:
                launcher.launch([["descriptor=hu"], ["descriptor=raw"]], initial_job_idx=0)
        finally:
            HydraConfig.instance().cfg = None
        texts[name] = sub.value.args
    text, params = texts["defaults"]
    flags = {
        line.split("=", 1)[0]: line.split("=", 1)[1] if "=" in line else True
        for line in text.splitlines()
        if line.startswith("#SBATCH")
    }
    assert flags["#SBATCH --time"] == "60" and flags["#SBATCH --cpus-per-task"] == "4"
    assert (
        flags["#SBATCH --mem"] == "16GB"
        and flags["#SBATCH --nodes"] == "1"
        and flags["#SBATCH --ntasks-per-node"] == "1"
    )
    assert flags["#SBATCH --array"] == "0-1%2"  # one array job, 2 tasks, at most min(2, array_parallelism) at once
    assert params["array_parallelism"] == 64
    assert not any(k in flags for k in ("#SBATCH --partition", "#SBATCH --account", "#SBATCH --gpus-per-node"))
    assert flags["#SBATCH --output"] == f"{sweep}/.submitit/%A_%a/%A_%a_0_log.out"  # logs under the sweep folder
    lines = text.splitlines()
    setup = lines.index("export OMP_WAIT_POLICY=PASSIVE")  # the preset's setup line, before the job runs
    run = next(i for i, line in enumerate(lines) if line.startswith("srun "))
    assert setup < run and "-m submitit.core._submit" in lines[run] and str(sweep / ".submitit") in lines[run]
    text, params = texts["overridden"]
    assert "#SBATCH --partition=cpu" in text and "#SBATCH --account=mylab" in text
    assert "#SBATCH --time=90" in text and "#SBATCH --cpus-per-task=8" in text and "#SBATCH --gpus-per-node=1" in text
    lines = text.splitlines()
    run = next(i for i, line in enumerate(lines) if line.startswith("srun "))
    assert lines.index("export OMP_WAIT_POLICY=PASSIVE") < lines.index("module load cuda") < run


def test_presets_do_not_shadow_plugin_configs():
    names = {p.stem for p in (CONF / "hydra" / "launcher").glob("*.yaml")}
    plugin_names = {"basic", "joblib", "ray", "ray_aws", "submitit_local", "submitit_slurm"}
    assert not names & plugin_names, names & plugin_names


def test_ray_loopback_callback_sets_the_variable_and_refuses_a_contrary_one(monkeypatch):
    callbacks = load_script("launch_callbacks")
    var = callbacks.RAY_CLUSTER_ENV
    assert var == "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"
    constants = sys.modules.get("ray._private.ray_constants")
    if constants is not None:  # ray imported by an earlier test in this process (not the sweep's case)
        monkeypatch.setattr(constants, "ENABLE_RAY_CLUSTER", False)
    monkeypatch.setenv(var, "")  # recorded, so that the value the callback sets is undone afterwards
    monkeypatch.delenv(var)
    callbacks.RayLoopback()
    assert os.environ[var] == "0"
    monkeypatch.setenv(var, "1")
    with pytest.raises(RuntimeError, match=var):
        callbacks.RayLoopback()
    if constants is not None:
        monkeypatch.delenv(var)
        monkeypatch.setattr(constants, "ENABLE_RAY_CLUSTER", True)
        with pytest.raises(RuntimeError, match="imported before"):
            callbacks.RayLoopback()


def test_is_loopback_known_answers():
    for ip in ("127.0.0.1", "::1", "::ffff:127.0.0.1", "127.0.0.2"):
        assert is_loopback(ip), ip
    for ip in ("0.0.0.0", "::", "192.0.2.2", "::ffff:192.0.2.2", "fe80::1%eth0"):
        assert not is_loopback(ip), ip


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
            frames = np.floor(np.clip(3000 * blob + rng.normal(0, 30, blob.shape) + 100, 0, 4095))  # counts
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


def run_sweep(tmp, launcher_args, name, timeout=600, sweep_dir=None, env=None, watch=None):
    """Run experiments/recognize.py -m on the tiny dataset in tmp; returns (sweep dir, wall s, output).

    The sweep folder is given relative (multirun/<name>, made absolute by recognize.py) unless
    sweep_dir. ``env``: extra environment variables. ``watch``: a RayWatch polled while the
    sweep runs. Killed (its process group, then what ``watch`` saw) after ``timeout`` s.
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
    env = dict(os.environ, PYTHONPATH=str(ROOT), RAY_USAGE_STATS_ENABLED="0", **(env or {}))
    t0 = time.perf_counter()
    with tempfile.TemporaryFile("w+") as log:
        proc = subprocess.Popen(cmd, cwd=tmp, env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        if watch is not None:
            watch.roots.append(proc.pid)
        try:
            while proc.poll() is None:
                if watch is not None:
                    watch.poll()
                if time.perf_counter() - t0 > timeout:
                    os.killpg(proc.pid, signal.SIGKILL)
                    proc.wait()
                    if watch is not None:
                        watch.stop()
                    log.seek(0)
                    pytest.fail(f"sweep {name} ran past {timeout} s: killed\n{log.read()[-6000:]}")
                time.sleep(1.0)
        finally:
            if proc.poll() is None:  # an error in the loop: stop what this test started
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
        log.seek(0)
        out = log.read()
    assert proc.returncode == 0, out[-8000:]
    return (sweep_dir or tmp / "multirun" / name), time.perf_counter() - t0, out


def is_loopback(ip: str) -> bool:
    addr = ipaddress.ip_address(ip.split("%", 1)[0])
    if isinstance(addr, ipaddress.IPv6Address) and addr.ipv4_mapped is not None:
        addr = addr.ipv4_mapped  # ::ffff:127.0.0.1 (an IPv6 socket bound to IPv4 loopback)
    return addr.is_loopback


class RayWatch:
    """The processes of one Ray instance and every socket they listen on.

    Ray's processes are the process trees of ``roots`` (the sweep's driver) and of every process
    whose command line names ``marker`` (the instance's own temp folder: GCS, raylet, agents,
    monitor, dashboard head; workers are the raylet's children). ``poll`` records each listening
    TCP socket and each bound UDP socket as (process, address, port).
    """

    def __init__(self, marker: str):
        self.marker = marker
        self.roots: list[int] = []
        self.seen: dict[int, psutil.Process] = {}
        self.listening: set[tuple[str, str, int]] = set()
        self._marked: dict[int, psutil.Process] = {}
        self._scanned = -1e9

    @staticmethod
    def label(p: psutil.Process) -> str:
        try:
            cmd = p.cmdline()
        except (psutil.NoSuchProcess, psutil.AccessDenied, psutil.ZombieProcess):
            return f"pid {p.pid}"
        for part in cmd[:3]:
            for name in ("gcs_server", "raylet", "monitor.py", "dashboard.py", "log_monitor.py", "recognize.py"):
                if part.endswith(name):
                    return name
        return cmd[0].strip() if cmd and cmd[0].startswith("ray::") else " ".join(cmd[:3])[-60:]

    def processes(self) -> list[psutil.Process]:
        now = time.monotonic()
        if now - self._scanned > 5:  # a scan of every process's command line: every 5 s only
            self._scanned = now
            for p in psutil.process_iter(["cmdline"]):
                try:
                    if p.pid != os.getpid() and any(self.marker in c for c in (p.info["cmdline"] or [])):
                        self._marked.setdefault(p.pid, p)
                except (psutil.NoSuchProcess, psutil.AccessDenied):
                    pass
        tops = list(self._marked.values())
        for pid in self.roots:
            try:
                tops.append(psutil.Process(pid))
            except psutil.NoSuchProcess:
                pass
        found = {}
        for top in tops:
            try:
                for p in [top, *top.children(recursive=True)]:
                    found[p.pid] = p
            except psutil.NoSuchProcess:
                pass
        return list(found.values())

    def poll(self) -> None:
        for p in self.processes():
            try:
                self.seen.setdefault(p.pid, p)
                conns = p.net_connections(kind="inet")
                label = self.label(p)
            except (psutil.NoSuchProcess, psutil.AccessDenied, psutil.ZombieProcess):
                continue
            for c in conns:
                if c.status == psutil.CONN_LISTEN or (c.type == socket.SOCK_DGRAM and not c.raddr):
                    self.listening.add((label, c.laddr.ip, c.laddr.port))

    def offenders(self) -> list[tuple[str, str, int]]:
        return sorted(entry for entry in self.listening if not is_loopback(entry[1]))

    def alive(self) -> list[psutil.Process]:
        out = []
        for p in self.seen.values():
            try:
                if p.is_running() and p.status() != psutil.STATUS_ZOMBIE:
                    out.append(p)
            except psutil.NoSuchProcess:
                pass
        return out

    def stop(self, grace: float = 10.0) -> list[str]:
        """Stop every Ray process seen (SIGTERM, then SIGKILL after ``grace`` s); returns their labels."""
        self._scanned = -1e9  # a last full scan
        self.poll()
        left = self.alive()
        labels = []
        for p in left:
            try:
                labels.append(self.label(p))
                p.terminate()
            except psutil.NoSuchProcess:
                pass
        _, alive = psutil.wait_procs(left, timeout=grace)
        for p in alive:
            try:
                p.kill()
            except psutil.NoSuchProcess:
                pass
        psutil.wait_procs(alive, timeout=grace)
        return labels


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class LoopbackHead:
    """``ray start --head`` on 127.0.0.1, as docs/experiments.md#ray says; started in the background."""

    def __init__(self, ray_tmp: str, env: dict):
        self.port = free_port()
        self.cmd = [
            str(Path(sys.executable).with_name("ray")),
            "start",
            "--head",
            "--node-ip-address=127.0.0.1",
            f"--port={self.port}",
            "--num-cpus=2",
            "--include-dashboard=false",
            "--disable-usage-stats",
            f"--temp-dir={ray_tmp}",
        ]
        self.ray_tmp, self.env = ray_tmp, env
        self.log = tempfile.TemporaryFile("w+")
        self.proc: subprocess.Popen | None = None

    def start(self) -> None:
        self.t0 = time.perf_counter()
        self.proc = subprocess.Popen(
            self.cmd, env=self.env, cwd=self.ray_tmp, stdout=self.log, stderr=subprocess.STDOUT
        )

    def wait(self, watch: RayWatch, timeout: float = 300) -> int:
        """The head's GCS port, once `ray start` has returned (fails after ``timeout`` s from start)."""
        assert self.proc is not None
        try:
            self.proc.wait(timeout=max(1.0, timeout - (time.perf_counter() - self.t0)))
        except subprocess.TimeoutExpired:
            pytest.fail(f"ray start --head ran past {timeout} s")
        self.wall = time.perf_counter() - self.t0
        self.log.seek(0)
        assert self.proc.returncode == 0, self.log.read()[-5000:]
        watch.poll()
        return self.port

    def close(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        self.log.close()


@pytest.fixture(scope="module")
def sweeps(tmp_path_factory):
    need("hydra_plugins.hydra_ray_launcher")
    need("hydra_plugins.hydra_submitit_launcher")
    tmp = tmp_path_factory.mktemp("launchers")
    save_dataset(tiny_dataset(), tmp / "ds")
    token = tmp / "ray_auth_token"  # Ray >= 2.5x: token authentication; this test's own token, not ~/.ray's
    token.write_text(secrets.token_hex(32))
    ray_env = {"RAY_AUTH_TOKEN_PATH": str(token)}
    out = {"basic": run_sweep(tmp, ["num_threads=1"], "basic")}

    # ray_local: the sweep starts Ray (loopback only: the preset's RayLoopback callback) and stops it.
    # Ray's session folder (sockets) must have a short path; its name marks the processes Ray starts.
    ray_tmp = tempfile.mkdtemp(prefix="iclr", dir="/tmp")
    watch = RayWatch(ray_tmp)
    try:
        for attempt in (1, 2, 3):  # Ray gives its raylet a fixed 30 s to start (node.py): retries on a loaded machine
            try:
                out["ray_local"] = run_sweep(
                    tmp,
                    [
                        "hydra/launcher=ray_local",
                        "hydra.launcher.ray.init.num_cpus=2",
                        f"+hydra.launcher.ray.init._temp_dir={ray_tmp}",
                    ],
                    "ray_local",
                    env=ray_env,
                    watch=watch,
                )
                break
            except AssertionError as exc:
                if attempt == 3 or "timed out during startup" not in str(exc):
                    raise
                watch.stop()
                shutil.rmtree(tmp / "multirun" / "ray_local", ignore_errors=True)
        deadline = time.time() + 30
        while watch.alive() and time.time() < deadline:  # the driver's exit stops its Ray instance
            time.sleep(0.5)
        out["ray_local_left"] = [watch.label(p) for p in watch.alive()]
    finally:
        watch.stop()  # ours (started by this test's sweep): stopped; reported by the tests below
        shutil.rmtree(ray_tmp, ignore_errors=True)
    out["ray_local_watch"] = watch

    # ray_cluster: a loopback "cluster" started with `ray start --head` (in the background, while the
    # submitit_local sweep runs: it mostly waits), then joined at its address
    ray_tmp = tempfile.mkdtemp(prefix="iclc", dir="/tmp")
    watch = RayWatch(ray_tmp)
    cluster_env = {**ray_env, "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}  # keeps 127.0.0.1 (docs: loopback)
    head = LoopbackHead(ray_tmp, dict(os.environ, PYTHONPATH=str(ROOT), RAY_USAGE_STATS_ENABLED="0", **cluster_env))
    try:
        head.start()
        out["submitit_local"] = run_sweep(
            tmp,
            ["hydra/launcher=submitit_local", "hydra.launcher.cpus_per_task=1", "hydra.launcher.timeout_min=10"],
            "submitit_local",
        )
        for attempt in (1, 2, 3):  # Ray's raylet has a fixed 30 s to register (node.py): retries on a loaded machine
            try:
                port = head.wait(watch)
                break
            except AssertionError as exc:
                if attempt == 3 or "timed out during startup" not in str(exc):
                    raise
                watch.stop()
                head.close()
                head = LoopbackHead(ray_tmp, head.env)
                head.start()
        out["ray_cluster"] = run_sweep(
            tmp,
            [
                "hydra/launcher=ray_cluster",
                f"hydra.launcher.ray.init.address=127.0.0.1:{port}",
                "hydra.launcher.ray.remote.num_cpus=1",
            ],
            "ray_cluster",
            env=cluster_env,
            watch=watch,
        )
    finally:
        head.close()
        out["ray_cluster_stopped"] = watch.stop()  # the head outlives the sweep: this test stops it
        out["ray_cluster_left"] = [watch.label(p) for p in watch.alive()]
        shutil.rmtree(ray_tmp, ignore_errors=True)
    out["ray_cluster_watch"] = watch
    print(f"ray start --head: {head.wall:.1f} s wall (beside the submitit_local sweep)")
    for name in ("basic", "ray_local", "ray_cluster", "submitit_local"):
        print(f"{name}: {out[name][1]:.1f} s wall (load {os.getloadavg()[0]:.1f})")
    return out


def jobs_of(sweep_dir: Path) -> dict:
    return {
        p.name: EvaluationResult.from_json(p / "results.json")
        for p in sorted(sweep_dir.iterdir())
        if (p / "results.json").is_file()
    }


DISTRIBUTED = ["ray_local", "ray_cluster", "submitit_local"]


@pytest.mark.slow
@pytest.mark.parametrize("launcher", DISTRIBUTED)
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
        assert ("ray_launcher" if launcher.startswith("ray") else "submitit_launcher") in rt["launcher"]
        overrides = yaml.safe_load((sweep_dir / job / ".hydra" / "overrides.yaml").read_text())
        assert f"descriptor={res.methods[0].split('/')[1]}" in overrides
        if launcher.startswith("ray"):
            assert rt["ray_node_ip"] == "127.0.0.1"  # the job ran on a node whose address is loopback
    if launcher == "submitit_local":
        assert not (sweep_dir / ".submitit" / "%j").exists() or not any((sweep_dir / ".submitit" / "%j").iterdir())
        assert any((sweep_dir / ".submitit").glob("*/*_log.out"))  # Submitit's per-job logs


@pytest.mark.slow
@pytest.mark.parametrize("launcher", ["ray_local", "ray_cluster"])
def test_every_ray_server_listens_on_loopback_only_and_ray_is_stopped(sweeps, launcher):
    """Every TCP socket that any process of the Ray instance listened on while the sweep ran
    (and every bound UDP socket) is on a loopback address; no Ray process is left afterwards."""
    watch = sweeps[f"{launcher}_watch"]
    labels = {label for label, _, _ in watch.listening}
    # the watch saw Ray's own servers, the driver's and a worker's core-worker server
    assert {"gcs_server", "raylet", "recognize.py"} <= labels, sorted(watch.listening)
    assert any(label.startswith("ray::") for label in labels), sorted(watch.listening)
    assert len(watch.listening) >= 8, sorted(watch.listening)
    print(f"{launcher}: {len(watch.listening)} listening sockets of", sorted(labels))
    assert watch.offenders() == [], f"Ray sockets not on loopback: {watch.offenders()}"
    if launcher == "ray_local":  # the sweep's driver stops the instance it started, by itself
        assert sweeps["ray_local_left"] == [], f"Ray processes left running by the sweep: {sweeps['ray_local_left']}"
    else:  # the head outlives the sweep (a cluster); this test stopped it
        assert {"gcs_server", "raylet"} <= set(sweeps["ray_cluster_stopped"]), sweeps["ray_cluster_stopped"]
    assert [watch.label(p) for p in watch.alive()] == [], "Ray processes left running"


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
@pytest.mark.parametrize("launcher", DISTRIBUTED)
def test_summarize_reads_the_distributed_sweep(sweeps, launcher, tmp_path):
    sweep_dir = sweeps[launcher][0]
    files = summarize.summarize(sweep_dir, tmp_path)
    text = files["summary.md"].read_text()
    assert "2 jobs" in text and text.count("Hu's moment") == 1 and text.count("Raw moment") == 1
    rows = (tmp_path / "summary.csv").read_text().strip().splitlines()
    assert len(rows) == 1 + 2 * 2 * 2  # header + jobs x methods x touches
