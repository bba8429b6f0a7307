"""Train learned tactile features through differentiable iCLAP and evaluate them (Hydra).

    python experiments/train_features.py                                   # paper20, 5 folds
    python experiments/train_features.py train.steps=40 dataset.num_objects=5
    python experiments/train_features.py out_dir=runs/learned resume=true   # continue

Per leave-one-out fold f, an encoder is trained on the explorations whose
index is not f (``iclap_torch.training.train_folds``); then
``iclap_torch.evaluation.leave_one_out`` evaluates iCLAP and BoW with the
fold's own checkpoint (``FoldCheckpointRecognizer``) next to the hand-made
descriptors in ``evaluate.compare`` and ICP. Outputs in the run folder:
``fold_<f>/`` (checkpoints, ``encoder.pt``, TensorBoard ``tb/``),
``fold_checkpoints.json``, ``results.json``, ``rates.md``, ``table1.md``.
"""

from __future__ import annotations

if __name__ == "__main__":  # before torch is imported: idle OpenMP threads sleep (iclap_torch.runtime)
    from iclap_torch.runtime import configure_threads

    configure_threads()

import json
import logging
import time
from pathlib import Path

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from iclap_torch.evaluation import learned_recognizers, leave_one_out
from iclap_torch.recognizers import BoWRecognizer, ICLAPRecognizer, ICPRecognizer
from iclap_torch.runtime import configure_threads
from iclap_torch.sim.cache import dataset_from_config
from iclap_torch.training import TrainConfig, train_folds

log = logging.getLogger("train_features")
CONF = Path(__file__).resolve().parent.parent / "conf"


def descriptor_params(name: str) -> dict:
    """``params`` of ``conf/descriptor/<name>.yaml`` (the settings every experiment uses)."""
    path = CONF / "descriptor" / f"{name}.yaml"
    if not path.is_file():
        raise ValueError(f"evaluate.compare: no descriptor config {path}")
    return dict(OmegaConf.to_container(OmegaConf.load(path), resolve=True).get("params") or {})


def table1_pairing(name: str, recs: dict, ev) -> dict:
    """{method: descriptor} so that Table I pairs ``bow/<name>`` with one iCLAP label source.

    The source is ``evaluate.table1_source`` (default: ``embedding`` if evaluated, else
    the first of ``evaluate.label_sources``); the other learned iCLAP rows keep their own names.
    """
    sources = [str(x) for x in ev.get("label_sources", ["kmeans"])]
    pick = ev.get("table1_source") or ("embedding" if "embedding" in sources else sources[0])
    if pick not in sources:
        raise ValueError(f"evaluate.table1_source: {pick!r} is not among evaluate.label_sources {sources}")
    method = {s: (f"iclap/{name}" if s == "kmeans" else f"iclap/{name}_{s}") for s in sources}
    out = {m: f"{name}_{s}" for s, m in method.items() if s != pick and m in recs}
    if method[pick] in recs:
        out[method[pick]] = name
    return out


def label_scale(value):
    """``evaluate.label_scale``: a positive number (mm per label unit) or ``"auto"``."""
    return value if isinstance(value, str) else float(value)


def comparison_recognizers(ev) -> dict:
    """iCLAP and BoW with each hand-made descriptor of ``evaluate.compare`` (+ ICP)."""
    out = {}
    for name in ev.compare or []:
        params = descriptor_params(str(name))
        out[f"iclap/{name}"] = ICLAPRecognizer(
            descriptor=str(name),
            descriptor_params=params,
            k=int(ev.k),
            label_scale=label_scale(ev.label_scale),
            transform=str(ev.transform),
            init=str(ev.init),
            n_init=int(ev.n_init),
        )
        out[f"bow/{name}"] = BoWRecognizer(
            descriptor=str(name),
            descriptor_params=params,
            k=int(ev.k),
            distance=str(ev.bow_distance),
            n_init=int(ev.n_init),
        )
    if ev.get("icp", True):
        out["icp"] = ICPRecognizer(transform=str(ev.transform), init=str(ev.init))
    return out


def run(cfg: DictConfig, out_dir: str | Path) -> dict:
    """Train every fold, then evaluate; returns {"checkpoints": ..., "rates": ...}."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    configure_threads(None if cfg.get("num_threads") is None else int(cfg.num_threads))
    torch.manual_seed(int(cfg.seed))
    # the same dataset configs and cache as experiments/recognize.py; a relative recorded path is
    # relative to where the run was started
    dataset = dataset_from_config(cfg.dataset, cfg.data_dir, base_dir=hydra.utils.to_absolute_path("."))
    log.info("%s", dataset.summary().splitlines()[0])
    tcfg = TrainConfig(**OmegaConf.to_container(cfg.train, resolve=True))
    folds = None if cfg.folds is None else [int(f) for f in cfg.folds]
    t0 = time.perf_counter()
    ev = cfg.evaluate
    if cfg.get("train_enabled", True):
        runs = train_folds(dataset, out_dir, tcfg, folds=folds, resume=bool(cfg.resume), progress=bool(cfg.progress))
        for f, r in runs.items():
            last = r.history[-1] if r.history else {}
            log.info(
                "fold %d: %d steps, last loss %.3f, val rate (hard labels) %s",
                f,
                r.step,
                last.get("loss", float("nan")),
                last.get("val_rate_hard"),
            )
        fold_list = list(runs)
    else:  # evaluate the checkpoints of an earlier run in out_dir
        fold_list = folds if folds is not None else dataset.exploration_indices()
    t_train = time.perf_counter() - t0
    ckpts = {int(f): str(out_dir / f"fold_{f}" / str(ev.get("checkpoint", "encoder.pt"))) for f in fold_list}
    missing = [p for p in ckpts.values() if not Path(p).is_file()]
    if missing:
        raise ValueError(f"evaluate.checkpoint: missing checkpoints {missing}")
    (out_dir / "fold_checkpoints.json").write_text(json.dumps(ckpts, indent=1))
    log.info("training: %.1f s", t_train)
    summary = {"checkpoints": ckpts, "train_s": t_train}
    if ev.enabled:
        recs = learned_recognizers(
            ckpts,
            k=int(ev.k),
            label_scale=label_scale(ev.label_scale),
            transform=str(ev.transform),
            init=str(ev.init),
            n_init=int(ev.n_init),
            bow_distance=str(ev.bow_distance),
            label_sources=list(ev.get("label_sources", ["kmeans"])),
            word_temperature=ev.get("word_temperature"),
        )
        name = str(ev.get("name", "learned"))
        recs = {k.replace("/learned", f"/{name}"): v for k, v in recs.items()}
        if ev.get("bow", True) is False:
            recs = {k: v for k, v in recs.items() if not k.startswith("bow/")}
        recs.update(comparison_recognizers(ev))
        t0 = time.perf_counter()
        result = leave_one_out(
            dataset,
            recs,
            touches=list(ev.touches),
            repeats=int(ev.repeats),
            seed=int(ev.seed),
            sampling=str(ev.sampling),
            folds=list(ckpts),
            progress=bool(cfg.progress),
        )
        summary["eval_s"] = time.perf_counter() - t0
        result.meta["config"] = OmegaConf.to_container(cfg, resolve=True)
        result.meta["train_s"] = t_train
        tag = "" if name == "learned" else f"_{name}"
        result.to_json(out_dir / f"results{tag}.json")
        rates_md = result.rates_markdown(touches=list(ev.touches))
        table_md = ""
        if any(m.startswith("icp") for m in recs):
            table_md = result.table1_markdown(descriptor_of_method=table1_pairing(name, recs, ev))
        (out_dir / f"rates{tag}.md").write_text(rates_md + "\n")
        (out_dir / f"table1{tag}.md").write_text(table_md + "\n")
        log.info("recognition rates (%%, mean ± std over folds):\n%s", rates_md)
        log.info("Table I:\n%s", table_md)
        log.info("evaluation: %.1f s", summary["eval_s"])
        summary["rates"] = result.rates()
    log.info("outputs in %s", out_dir)
    return summary


@hydra.main(version_base="1.3", config_path="../conf", config_name="train_features")
def main(cfg: DictConfig) -> None:
    out = cfg.out_dir if cfg.out_dir else HydraConfig.get().runtime.output_dir
    run(cfg, hydra.utils.to_absolute_path(str(out)))


if __name__ == "__main__":
    main()
