"""Run the paper's leave-one-out experiment with Hydra configs (conf/).

    python experiments/recognize.py                                   # BoW, ICP, iCLAP, Zernike, paper20
    python experiments/recognize.py experiment=paper                  # Figs. 6-8 and Table I in one run
    python experiments/recognize.py -m descriptor=tactile_sift,zernike,hu,raw codebook.k=10,25,50,100 \
        'eval.touches=[1,5,10,20]'                                    # a sweep, one folder per job
    python experiments/recognize.py -m hydra/launcher=joblib ...      # jobs in parallel processes
    python experiments/recognize.py 'dataset.seeds=[0,1,2]'           # three independent simulated worlds
    python experiments/recognize.py experiment=sensitivity            # fusion vs position error and placement

Each run writes into its Hydra output folder: ``results.json`` (every draw and
prediction, :class:`~iclap_torch.evaluation.EvaluationResult`), ``rates.md`` /
``rates.csv``, ``table1.md`` / ``table1.csv`` (when the run has BoW methods),
``differences.md`` / ``differences.csv`` (every Table I pair: iCLAP - ICP and
iCLAP - BoW per descriptor, per m, with a paired hierarchical bootstrap 95 %
interval over worlds, folds and draws; ``*`` where it excludes 0, see
:mod:`iclap_torch.evaluation.stats`), ``rate_intervals.md``,
one PNG per entry of ``figures`` (rate against touches with the spread over
folds), ``confusion/<method>_m<m>.png``, and TensorBoard events (scalars
``recognition_rate/<method>`` at step = touches, an hparams record, confusion
images, a projector embedding of the descriptors). With ``publish_dir`` set the
figures and tables are also copied there.

Simulated datasets are cached under ``data_dir`` keyed by their settings.
With ``dataset.seeds`` set (a list), the same protocol runs on one simulated
dataset ("world") per seed, with the same recognizers (every method of the
``methods`` config, whatever its family), and the results are concatenated
(:meth:`EvaluationResult.concat`): rates average the (world, fold) units and
the intervals resample worlds too.
"""

from __future__ import annotations

if __name__ == "__main__":  # before torch is imported: idle OpenMP threads sleep (iclap_torch.runtime)
    from iclap_torch.runtime import configure_threads

    configure_threads()

import json
import logging
import os
import platform
import shutil
import time
from pathlib import Path
from typing import cast

import hydra
import numpy as np
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from iclap_torch.cli import flag_message
from iclap_torch.data import TactileDataset
from iclap_torch.evaluation import (
    PAPER_TABLE1,
    EvaluationResult,
    bootstrap_rates,
    confusion_images,
    format_differences_markdown,
    format_rate_intervals_markdown,
    format_table1_markdown,
    leave_one_out_many,
    plot_rates,
    save_figure,
    save_image,
    table1_pairs,
    tag_safe,
    write_differences_csv,
    write_rate_intervals_csv,
    write_rates_csv,
    write_table1_csv,
    write_tensorboard,
)
from iclap_torch.evaluation.stats import check_bootstrap_settings
from iclap_torch.profiling import profile, stage
from iclap_torch.registration import build_kernel_in_background
from iclap_torch.runtime import configure_threads
from iclap_torch.sim.cache import cache_worlds, dataset_from_config

log = logging.getLogger("recognize")


# -- dataset and job settings -------------------------------------------------------------
def dataset_seeds(dcfg) -> list[int] | None:
    """The simulator seeds of the independent worlds of a dataset config (``seeds``), or None for one dataset."""
    seeds = dcfg.get("seeds")
    if seeds is None:
        return None
    if isinstance(seeds, (int, str)):
        seeds = [seeds]
    try:
        seeds = [int(s) for s in seeds]
    except (TypeError, ValueError) as exc:
        raise ValueError(f"dataset.seeds: expected a list of integers, got {seeds!r}") from exc
    if not seeds or len(set(seeds)) != len(seeds) or min(seeds) < 0:
        raise ValueError(f"dataset.seeds: expected distinct non-negative integers, got {seeds}")
    if dcfg.get("kind") != "simulated":
        raise ValueError("dataset.seeds: only a simulated dataset has seeds (set it to null)")
    return seeds


def build_dataset(dcfg, data_dir, seed: int | None = None) -> TactileDataset:
    """The dataset of a ``dataset`` config (``kind: simulated`` through the cache, or ``kind: recorded``).

    ``seed`` replaces ``dataset.seed`` of a simulated dataset (one world of ``dataset.seeds``).
    A relative ``dataset.path`` is relative to the directory the run was started in.
    The error model (``dataset.errors``) reaches the simulator through
    :func:`iclap_torch.sim.cache.dataset_from_config`.
    """
    if seed is not None:
        d = OmegaConf.to_container(dcfg, resolve=True) if isinstance(dcfg, DictConfig) else dict(dcfg)
        if d.get("kind") != "simulated":
            raise ValueError("dataset seed: only a simulated dataset has a seed")
        dcfg = {**d, "seed": int(seed)}
    base = hydra.utils.get_original_cwd() if HydraConfig.initialized() else None
    return dataset_from_config(dcfg, data_dir, base_dir=base)


def job_threads(cfg) -> int | None:
    """torch threads of this job: ``num_threads`` if a number; ``auto``: the cores the launcher gives a job.

    ``auto`` reads the launcher config of the running job: Ray ``ray.remote.num_cpus``,
    Submitit (SLURM or local) ``cpus_per_task``, joblib ``cpu_count // n_jobs``;
    the basic launcher (and no Hydra at all) keeps torch's default (None).
    """
    n = cfg.get("num_threads")
    if n is None:
        return None
    if str(n) != "auto":
        if isinstance(n, bool) or int(n) != n or int(n) < 1:
            raise ValueError(f"num_threads: expected a positive int, 'auto' or null, got {n!r}")
        return int(n)
    if not HydraConfig.initialized():
        return None
    launcher = HydraConfig.get().launcher
    target = str(launcher.get("_target_", ""))
    if "ray_launcher" in target:
        return max(1, int(launcher.ray.remote.get("num_cpus") or 1))
    if "submitit_launcher" in target:
        return max(1, int(launcher.get("cpus_per_task") or 1))
    if "joblib_launcher" in target:
        n_jobs = int(launcher.get("n_jobs") or -1)
        cores = os.cpu_count() or 1
        return 1 if n_jobs < 1 else max(1, cores // n_jobs)
    return None


def job_runtime(threads: dict) -> dict:
    """Where and how this job ran: host, pid, torch threads, OpenMP settings, launcher."""
    import sys

    launcher = None
    if HydraConfig.initialized():
        launcher = str(HydraConfig.get().launcher.get("_target_", "")) or None
    out = {
        "host": platform.node(),
        "pid": os.getpid(),
        "launcher": launcher,
        **threads,
        **{v: os.environ.get(v) for v in ("OMP_WAIT_POLICY", "OMP_NUM_THREADS", "SLURM_JOB_ID")},
    }
    ray = sys.modules.get("ray")
    if ray is not None and ray.is_initialized():  # a Ray task: the address of the node that ran it
        out["ray_node_ip"] = ray.util.get_node_ip_address()
    return out


# -- recognizers ------------------------------------------------------------------------
def build_recognizers(mcfg) -> dict:
    """{method name: estimator} from the ``methods`` config (entries set to null are dropped)."""
    out = {}
    for key, entry in mcfg.items():
        if entry is None:
            continue
        name = str(entry.get("name", key))
        if name in out:
            raise ValueError(f"methods.{key}: duplicate method name {name!r}")
        out[name] = instantiate(entry.estimator)
    if not out:
        raise ValueError("methods: no recognizer selected")
    return out


def descriptor_embedding(dataset: TactileDataset, recognizers: dict, samples: int, seed: int):
    """Descriptors of a random subsample of readings for the projector, per distinct descriptor.

    Returns:
        {descriptor name: (features (n, D), labels n strings "id name", images (n, 1, rows, cols) in [0, 1])}.
    """
    from iclap_torch.features import describe, get_descriptor

    specs = {}
    for est in recognizers.values():
        params = est.get_params(deep=False)
        if isinstance(params.get("descriptor"), str):
            dp = params.get("descriptor_params")
            # "auto" parameters are chosen per fold; the projector shows the sensor-rule defaults
            dp = {} if isinstance(dp, str) else {k: v for k, v in (dp or {}).items() if v != "auto"}
            specs[params["descriptor"]] = dp
    if not specs:
        return {}
    rng = np.random.default_rng(seed)
    sizes = np.array([len(e) for e in dataset.explorations])
    total = int(sizes.sum())
    pick = np.sort(rng.choice(total, size=min(int(samples), total), replace=False))
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    subsets, labels = [], []
    for e, s in zip(dataset.explorations, starts):
        idx = pick[(pick >= s) & (pick < s + len(e))] - s
        if len(idx):
            subsets.append(e.subset(idx))
            labels += [f"{e.object_id} {dataset.object_name(e.object_id)}"] * len(idx)
    images = np.concatenate([e.baseline_corrected() for e in subsets])[:, None] / float(dataset.sensor.full_scale)
    out = {}
    for name, params in specs.items():
        desc = get_descriptor(name, **params)
        with torch.no_grad():
            feats = describe(desc, subsets, full_scale=dataset.sensor.full_scale)
        out[name] = (feats.float().numpy(), labels, np.clip(images, 0, 1).astype(np.float32))
    return out


# -- outputs ------------------------------------------------------------------------------
def protocol_settings(cfg: DictConfig) -> dict:
    """The ``leave_one_out`` keyword arguments of ``cfg.eval`` (touches, repeats, seed, sampling, too_short,
    folds) and ``cfg.progress``; ``n_jobs`` is the caller's."""
    ev = cfg.eval
    return {
        "touches": list(ev.touches),
        "repeats": int(ev.repeats),
        "seed": int(ev.seed),
        "sampling": str(ev.sampling),
        "too_short": str(ev.too_short),
        "folds": None if ev.folds is None else list(ev.folds),
        "progress": bool(cfg.progress),
    }


def stats_settings(cfg: DictConfig) -> dict:
    """Keyword arguments of the bootstrap (``stats`` config) and the m of its tables."""
    raw = cfg.get("stats")
    st = cast(dict, OmegaConf.to_container(raw, resolve=True)) if OmegaConf.is_config(raw) else dict(raw or {})
    return {
        "n_boot": int(st.get("n_boot", 2000)),
        "level": float(st.get("level", 0.95)),
        "levels": tuple(st.get("levels", ("world", "fold", "draw"))),
        "seed": int(st.get("seed", 0)),
        "touches": [int(t) for t in st.get("touches", (5, 10, 20))],
    }


def comparisons(result: EvaluationResult, cfg: DictConfig):
    """(BootstrapRates of every method, {(a, b): PairedDifference} of the Table I pairs and ``stats.pairs``)."""
    st = stats_settings(cfg)
    boot = bootstrap_rates(result, n_boot=st["n_boot"], level=st["level"], levels=st["levels"], seed=st["seed"])
    pairs = table1_pairs(result.methods)
    pairs += [p for p in extra_pairs(cfg, result.methods) if p not in pairs]
    return boot, {(a, b): boot.difference(a, b) for a, b in pairs}


def extra_pairs(cfg: DictConfig, methods) -> list[tuple[str, str]]:
    """The (method_a, method_b) pairs of ``stats.pairs`` (e.g. ``[[learned/x, icp]]``).

    Raises:
        ValueError: naming ``stats.pairs`` when a method is not among ``methods`` (those of the run).
    """
    out = []
    for p in (cfg.get("stats") or {}).get("pairs") or []:
        a, b = str(p[0]), str(p[1])
        missing = [x for x in (a, b) if x not in methods]
        if missing:
            raise ValueError(f"stats.pairs: {missing} is not a method of this run; the methods are {list(methods)}")
        out.append((a, b))
    return out


def write_outputs(
    result: EvaluationResult, cfg: DictConfig, out_dir: Path, boot=None, diffs=None, images: dict | None = None
) -> list[Path]:
    """results.json, rates/table1/differences markdown + CSV, figures and confusion PNGs; returns the files.

    ``images``, when given, receives {method: RGBA pixels} of the confusion matrices at the largest m
    (drawn once, for the PNG and TensorBoard).
    """
    files = [result.to_json(out_dir / "results.json")]
    (out_dir / "rates.md").write_text(result.rates_markdown())
    files += [out_dir / "rates.md", write_rates_csv(result, out_dir / "rates.csv")]
    st = stats_settings(cfg)
    worlds = (
        f"{len(result.worlds)} independent simulated datasets (seeds {result.worlds})"
        if len(result.worlds) > 1
        else "one dataset"
    )
    if boot is not None:
        (out_dir / "rate_intervals.md").write_text(
            f"Recognition rate (%) with its {100 * st['level']:.0f} % bootstrap interval over "
            f"{'/'.join(st['levels'])}; {worlds}.\n\n" + format_rate_intervals_markdown(boot)
        )
        files += [out_dir / "rate_intervals.md", write_rate_intervals_csv(boot, out_dir / "rate_intervals.csv")]
    diff_text = ""
    if diffs:
        diff_text = format_differences_markdown(
            diffs, touches=[t for t in st["touches"] if t in result.touches] or result.touches
        )
        (out_dir / "differences.md").write_text(f"Paired differences of the Table I pairs; {worlds}.\n\n" + diff_text)
        files += [out_dir / "differences.md", write_differences_csv(diffs, out_dir / "differences.csv")]
    rows = result.table1()
    if rows:
        paper = {r["descriptor"]: PAPER_TABLE1[r["descriptor"]] for r in rows if r["descriptor"] in PAPER_TABLE1}
        text = (
            "Recognition rates of simulated data (leave-one-out, best over m); "
            "the paper's numbers (real WTS + Phantom data) for reference.\n\n"
            + format_table1_markdown(rows, paper=paper)
        )
        if diff_text:
            text += "\nPaired differences at fixed m (a finding only where marked *):\n\n" + diff_text
        (out_dir / "table1.md").write_text(text)
        files += [out_dir / "table1.md", write_table1_csv(rows, out_dir / "table1.csv")]
    for stem, fig_cfg in (cfg.get("figures") or {}).items():
        if fig_cfg is None:
            continue
        methods = fig_cfg.get("methods")
        methods = list(result.methods) if methods is None else [m for m in methods if m in result.methods]
        if not methods:
            log.warning("figures.%s: none of its methods ran; skipped", stem)
            continue
        fig = plot_rates(result, methods, title=fig_cfg.get("title"), spread="std")
        files.append(save_figure(fig, out_dir / f"{stem}.png"))
    if cfg.confusion.enabled:
        m = cfg.confusion.m if cfg.confusion.m is not None else result.touches[-1]
        for method, img in confusion_images(result, m=m).items():  # = render_figure(plot_confusion(...))
            files.append(save_image(img, out_dir / "confusion" / f"{tag_safe(method)}_m{m}.png"))
            if images is not None and m == result.touches[-1]:
                images[method] = img
    return files


def hparams_of(cfg: DictConfig) -> dict:
    """The run settings recorded in TensorBoard's hparams (nested; flattened by the writer)."""
    keep = ["dataset", "descriptor", "codebook", "icp", "bow", "eval", "seed", "device", "dtype"]
    c = OmegaConf.to_container(cfg, resolve=True)
    out = {k: c[k] for k in keep if k in c}
    if "descriptors" in c:
        out["descriptor"] = {"name": "+".join(c["descriptors"])}
    out["methods"] = ",".join(str(v["name"]) for v in c.get("methods", {}).values() if v)
    if isinstance(out.get("eval"), dict):
        out["eval"]["touches"] = (
            f"{min(c['eval']['touches'])}..{max(c['eval']['touches'])} ({len(c['eval']['touches'])})"
        )
    return out


def run(cfg: DictConfig, out_dir: str | os.PathLike) -> EvaluationResult:
    """The whole experiment for a composed config, writing into ``out_dir``.

    Every stage is timed (:mod:`iclap_torch.profiling`): the per-stage table is logged at the end and
    written to ``profile.md`` (and ``result.meta["profile"]``, the evaluation's stages).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    check_settings(cfg)  # before anything is evaluated: a bad stats / confusion key would lose the evaluation
    set_aside_previous(out)
    with profile() as prof:
        result = _run(cfg, out_dir, prof)
    table = prof.markdown(skip=1, min_share=0.005)
    per_method = prof.markdown(skip=0, min_share=0.01)
    head = (
        f"Stage profile of this run ({prof.cpu_s:.1f} s CPU, {prof.wall_s:.1f} s wall, load average "
        f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}; self seconds, i.e. without the nested stages"
    )
    (Path(out_dir) / "profile.md").write_text(
        f"{head}; `fit / ...` rows summed over methods and folds).\n\n{table}\nPer method:\n\n{per_method}"
    )
    log.info("%s, summed over methods and folds):\n%s", head, table)
    (out / DONE).write_text(json.dumps({"results": "results.json", "finished": time.time()}) + "\n")  # last
    return result


DONE = "done.json"
"""Written when every output of a run is (``skip_done`` takes only such runs: a killed one is run again)."""

PREVIOUS = "previous_run"


def set_aside_previous(out_dir: Path) -> Path | None:
    """Move the outputs of an earlier run in ``out_dir`` (its results, tables, figures, TensorBoard events) into
    ``out_dir/previous_run/`` (replacing an older one), so that a rerun's folder holds only its own outputs
    (nothing is deleted but the run before the previous one); the Hydra folder and logs stay. Returns the
    folder, or None when there was nothing to move."""
    keep = {".hydra", PREVIOUS}
    entries = [p for p in out_dir.iterdir() if p.name not in keep and p.suffix != ".log"]
    if not entries:
        return None
    prev = out_dir / PREVIOUS
    if prev.exists():
        shutil.rmtree(prev)
    prev.mkdir()
    for p in entries:
        p.rename(prev / p.name)
    log.warning("%s held the outputs of an earlier run: moved to %s", out_dir, prev)
    return prev


def check_settings(cfg: DictConfig) -> None:
    """The settings used only after the evaluation (``stats``, ``confusion.m``), checked before it.

    Raises:
        ValueError: naming the key (``stats.levels``, ``stats.n_boot``, ``stats.level``, ``stats.touches``,
            ``confusion.m``).
    """
    st = stats_settings(cfg)
    try:  # the bootstrap's own checks, named by their config keys
        check_bootstrap_settings(st["n_boot"], st["level"], st["levels"], st["seed"])
    except (TypeError, ValueError) as exc:
        raise ValueError(
            flag_message(str(exc), {k: f"stats.{k}" for k in ("n_boot", "level", "levels", "seed")})
        ) from None
    if not st["levels"]:
        raise ValueError("stats.levels: expected at least one of world, fold, draw")
    touches = [int(t) for t in cfg.eval.touches]
    m = cfg.confusion.get("m") if cfg.get("confusion") is not None else None
    if cfg.get("confusion") is not None and cfg.confusion.enabled and m is not None and int(m) not in touches:
        raise ValueError(f"confusion.m: {m} touches is not among eval.touches {touches}")


def _run(cfg: DictConfig, out_dir: str | os.PathLike, prof=None) -> EvaluationResult:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    threads = configure_threads(job_threads(cfg))  # in this job's own process, whichever launcher started it
    torch.manual_seed(int(cfg.seed))
    t_start = time.perf_counter()
    seeds = dataset_seeds(cfg.dataset)
    recognizers = build_recognizers(cfg.methods)
    log.info("methods: %s", ", ".join(recognizers))
    extra_pairs(cfg, list(recognizers))  # checked before the evaluation, not after it
    ev = cfg.eval
    summaries: list[str] = []
    n_jobs = int(ev.get("n_jobs") or 1)
    build_kernel_in_background()  # a fresh machine compiles the C kernel while the worlds are simulated
    if n_jobs != 1 and cfg.dataset.get("kind") == "simulated":
        with stage("dataset (simulated or cached)"):  # the uncached worlds' objects, spread over the workers
            world_seeds = seeds or [int(cfg.dataset.seed)]
            cache_worlds(cfg.dataset, cfg.data_dir, world_seeds, n_jobs=n_jobs, progress=bool(cfg.progress))
    datasets = []
    for seed in seeds or [None]:
        with stage("dataset (simulated or cached)"):
            dataset = build_dataset(cfg.dataset, cfg.data_dir, seed=seed)
        log.info("%s%s", "" if seed is None else f"world seed {seed}: ", dataset.summary().splitlines()[0])
        datasets.append(dataset)
        summaries.append(dataset.summary())
    # every (world, fold) is one task of one pool of n_jobs workers (results as world by world)
    results = leave_one_out_many(datasets, recognizers, **protocol_settings(cfg), n_jobs=n_jobs)
    if seeds is None:
        result = results[0]
    else:
        result = EvaluationResult.concat(results, worlds=seeds)
    result.meta["config"] = OmegaConf.to_container(cfg, resolve=True)
    try:
        result.meta["overrides"] = list(HydraConfig.get().overrides.task)
    except ValueError:  # not under @hydra.main (e.g. compose in tests)
        result.meta["overrides"] = []
    result.meta["dataset_summary"] = summaries[0] if seeds is None else summaries
    result.meta["runtime"] = job_runtime(threads)
    t_eval = time.perf_counter() - t_start
    result.meta["wall_time_s"] = t_eval
    t0 = time.perf_counter()
    if prof is not None:
        result.meta["profile"] = prof.to_dict()  # the stages so far (evaluation); profile.md has them all
    with stage("bootstrap"):
        boot, diffs = comparisons(result, cfg)
    log.info("bootstrap (%d replicates) in %.1f s", boot.replicates.shape[0], time.perf_counter() - t0)
    confusion_images: dict = {}
    with stage("outputs (json, tables, figures)"):
        files = write_outputs(result, cfg, out_dir, boot, diffs, images=confusion_images)
    with stage("tensorboard"):
        if cfg.tensorboard.enabled:
            embeddings = {}
            if cfg.tensorboard.embedding:
                embeddings = descriptor_embedding(
                    dataset, recognizers, int(cfg.tensorboard.embedding_samples), int(cfg.seed)
                )
            write_tensorboard(
                result,
                out_dir,
                hparams_of(cfg),
                confusion=bool(cfg.tensorboard.confusion),
                embedding={f"descriptor_{k}": v for k, v in embeddings.items()} or None,
                differences=diffs,
                intervals=boot,
                confusion_images=confusion_images,
            )
    if cfg.get("publish_dir"):
        pub = publish_folder(cfg)
        pub.mkdir(parents=True, exist_ok=True)
        for f in files:
            rel = f.relative_to(out_dir)
            (pub / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(f, pub / rel)
        log.info("published %d files to %s", len(files), pub)
    rates = result.rates()
    m_max = result.touches[-1]
    log.info(
        "recognition rates (%%, mean ± std over folds):\n%s",
        result.rates_markdown(touches=[m for m in (1, 2, 3, 5, 10, 15, 20) if m in result.touches] or result.touches),
    )
    if result.table1():
        log.info("Table I:\n%s", result.table1_markdown())
    if diffs:
        st = stats_settings(cfg)
        log.info(
            "paired differences (points):\n%s",
            format_differences_markdown(
                diffs, touches=[t for t in st["touches"] if t in result.touches] or result.touches
            ),
        )
    log.info(
        "timings (s, summed over folds): %s",
        {k: {kk: round(sum(vv), 2) for kk, vv in v.items()} for k, v in result.timings.items()},
    )
    total = time.perf_counter() - t_start
    log.info(
        "done in %.1f s (datasets and evaluation %.1f s, outputs %.1f s); outputs in %s",
        total, t_eval, total - t_eval, out_dir,
    )  # fmt: skip
    for k in rates:
        if m_max in rates[k]:
            log.info("rate@%d %s = %.4f", m_max, k, rates[k][m_max])
    return result


def publish_folder(cfg: DictConfig) -> Path:
    """``publish_dir``; in a multirun each job's own subfolder of it (the job's sweep subfolder name), so that
    the jobs of a sweep do not overwrite each other's published files."""
    pub = Path(hydra.utils.to_absolute_path(str(cfg.publish_dir)))
    try:
        hc = HydraConfig.get()
    except ValueError:  # not under @hydra.main
        return pub
    if str(hc.mode) == "RunMode.MULTIRUN" or getattr(hc.mode, "name", "") == "MULTIRUN":
        return pub / Path(hc.runtime.output_dir).name
    return pub


# settings that do not change a job's results (skip_done compares the rest)
_NOT_RESULTS = ("skip_done", "progress", "publish_dir", "num_threads", "tensorboard")


def finished_result(cfg: DictConfig, out_dir: str | os.PathLike) -> EvaluationResult | None:
    """The ``results.json`` of ``out_dir`` if an earlier run of the same settings wrote it, else None."""
    path = Path(out_dir) / "results.json"
    if not path.is_file():
        return None
    if not (Path(out_dir) / DONE).is_file():  # results.json is written first: the run was stopped before its end
        log.warning("skip_done: %s has no %s (the run did not finish); running again", out_dir, DONE)
        return None
    try:
        prev = EvaluationResult.from_json(path)
    except (OSError, ValueError, KeyError) as exc:
        log.warning("skip_done: %s unreadable (%s); running again", path, exc)
        return None
    now = OmegaConf.to_container(cfg, resolve=True)
    then = dict(prev.meta.get("config") or {})
    for key in _NOT_RESULTS:
        now.pop(key, None)
        then.pop(key, None)
    return prev if now == then else None


@hydra.main(version_base="1.3", config_path="../conf", config_name="config")
def main(cfg: DictConfig) -> float | None:
    out_dir = HydraConfig.get().runtime.output_dir
    if cfg.get("sensitivity") is not None:  # experiment=sensitivity: a whole study of its own (sensitivity.py)
        from sensitivity import run_sensitivity

        run_sensitivity(cfg, out_dir)
        return None
    result = finished_result(cfg, out_dir) if cfg.get("skip_done") else None
    if result is not None:
        log.info("skip_done: %s/results.json has this job's results already; not run again", out_dir)
    else:
        result = run(cfg, out_dir)
    rates = result.rates()
    iclap = [max(v.values()) for k, v in rates.items() if k.startswith("iclap") and v]
    # the return value is what optimising sweepers (e.g. Optuna) maximise
    return float(max(iclap)) if iclap else None


def absolute_sweep_dir(argv: list[str]) -> list[str]:
    """``argv`` with a relative ``hydra.sweep.dir=...`` made absolute (against the current directory).

    Jobs on Ray workers or SLURM nodes resolve a relative sweep folder against their own
    working directory; an absolute one keeps every job folder under the one sweep folder.
    """
    out = []
    for arg in argv:
        key, sep, value = arg.partition("=")
        if (
            sep
            and key.lstrip("+") == "hydra.sweep.dir"
            and value
            and not os.path.isabs(os.path.expanduser(value))
            and "${" not in value
        ):
            arg = f"{key}={os.path.abspath(os.path.expanduser(value))}"
        out.append(arg)
    return out


if __name__ == "__main__":
    import sys

    sys.argv[1:] = absolute_sweep_dir(sys.argv[1:])
    main()
