"""Touch policies with the simulator in the loop (Hydra; conf/active.yaml).

    python experiments/active.py                      # policies random, path, active on paper20
    python experiments/active.py policy=active        # one policy
    python experiments/active.py active.repeats=1 'active.folds=[0]'

Writes into its Hydra output folder: ``active.csv`` (policy, method, m, rate,
ci_low, ci_high: 95 % cluster-bootstrap intervals over held-out explorations),
``active.png`` (rate against touches per policy and method),
``calibration.csv`` (expected calibration error per policy/method, all m and
per m; posteriors as trained, and re-tempered with one or a per-m temperature
fitted on the other folds), ``reliability.png`` (reliability diagram per
method, random policy, for each of those posteriors),
``stopping.csv`` (the live stopping rule at ``calibration.threshold``, per posterior),
``timing.json`` (time per proposed touch), ``active.npz`` (every step, :class:`ActiveResult`) and
TensorBoard scalars ``active/<policy>/<method>`` at step = touches.
"""

from __future__ import annotations

if __name__ == "__main__":  # before torch is imported: idle OpenMP threads sleep (iclap_torch.runtime)
    from iclap_torch.runtime import configure_threads

    configure_threads()

import csv
import json
import logging
import os
import time
from pathlib import Path

import hydra
import numpy as np
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from iclap_torch.evaluation.active import POLICIES, ActiveResult, active_leave_one_out
from iclap_torch.evaluation.calibration import plot_reliability
from iclap_torch.evaluation.plots import new_figure
from iclap_torch.runtime import configure_threads, load_script

# the same dataset cache, methods and thread rule as experiments/recognize.py (loaded beside this file)
recognize = load_script(Path(__file__).resolve().parent / "recognize.py")

log = logging.getLogger("active")


def _write_csv(rows: list[dict], path: Path, fields: list[str]) -> Path:
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fields, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})
    return path


def plot_active(rates: list[dict]):
    """Rate against touches, one colour per method, one line style per policy, 95 % bands."""
    import matplotlib

    fig, ax = new_figure((6.5, 4.2))  # an Agg Figure: no pyplot state, no backend switch
    methods = list(dict.fromkeys(r["method"] for r in rates))
    styles = {"random": "-", "path": ":", "active": "--"}
    colors = matplotlib.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, meth in enumerate(methods):
        for pol in POLICIES:
            rs = sorted((r for r in rates if r["method"] == meth and r["policy"] == pol), key=lambda r: r["m"])
            if not rs:
                continue
            m = [r["m"] for r in rs]
            ax.plot(m, [r["rate"] for r in rs], styles[pol], color=colors[i % len(colors)], label=f"{meth} / {pol}")
            ax.fill_between(
                m, [r["ci_low"] for r in rs], [r["ci_high"] for r in rs], color=colors[i % len(colors)], alpha=0.08
            )
    ax.set_xlabel("touches (contact readings)")
    ax.set_ylabel("recognition rate")
    ax.set_ylim(0, 1)
    ax.set_title("simulated paper20: touch policies (simulator in the loop)")
    ax.legend(fontsize=7, ncol=2)
    return fig


def run(cfg: DictConfig, out_dir) -> dict:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(int(cfg.seed))
    configure_threads(recognize.job_threads(cfg))  # num_threads: a number, 'auto' or null, as in recognize.run
    t0 = time.perf_counter()
    dataset = recognize.build_dataset(cfg.dataset, cfg.data_dir)
    recognizers = recognize.build_recognizers(cfg.methods)
    if cfg.get("temperature") is not None:
        for est in recognizers.values():
            if "temperature" in est.get_params():
                est.set_params(temperature=cfg.temperature)
    policies = list(POLICIES) if cfg.policy == "all" else [str(cfg.policy)]
    a = cfg.active
    result = active_leave_one_out(
        dataset,
        recognizers,
        policies=policies,
        touches=int(a.touches),
        repeats=int(a.repeats),
        seed=int(a.seed),
        folds=None if a.folds is None else list(a.folds),
        object_ids=None if a.object_ids is None else list(a.object_ids),
        active_params=OmegaConf.to_container(a.params, resolve=True) or {},
        progress=bool(cfg.progress),
        touch_posterior=bool(a.get("touch_posterior", False)),
    )
    wall = time.perf_counter() - t0
    result.settings["config"] = OmegaConf.to_container(cfg, resolve=True)
    result.settings["wall_time_s"] = wall
    return write_outputs(result, cfg, out_dir)


def write_outputs(result: ActiveResult, cfg: DictConfig, out_dir: Path) -> dict:
    """All output files of a result (see the module docstring)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rates = result.rates()
    files = [_write_csv(rates, out_dir / "active.csv", ["policy", "method", "m", "rate", "ci_low", "ci_high", "draws"])]
    from iclap_torch.evaluation import save_figure

    files.append(save_figure(plot_active(rates), out_dir / "active.png"))
    bins = int(cfg.calibration.bins)
    variants = {"trained": result}
    if result.proba is not None and len(set(result.fold.tolist())) >= 2:
        variants["one_T_crossfit"] = result.recalibrated(per_m=False)
        variants["per_m_T_crossfit"] = result.recalibrated(per_m=True)
    cal = []
    for posterior, r in variants.items():
        cal += [{"posterior": posterior, **c} for c in r.calibration(bins) + r.calibration(bins, by_m=True)]
    files.append(
        _write_csv(
            cal,
            out_dir / "calibration.csv",
            ["posterior", "policy", "method", "m", "ece", "mean_confidence", "accuracy", "draws"],
        )
    )
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(4.5 * len(variants), 4.5))
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(variants), squeeze=False)
    for ax, (posterior, r) in zip(axes[0], variants.items()):
        curves = {}
        for pol, meth in r.pairs():
            if pol == "random":
                s = (r.policy == pol) & (r.method == meth)
                curves[meth] = (r.p_top[s], r.correct[s])
        if curves:
            plot_reliability(curves, bins, ax=ax, title=f"random touches, m=1..{int(r.m.max())}: {posterior}")
    fig.tight_layout()
    files.append(save_figure(fig, out_dir / "reliability.png"))
    stop = [
        {"posterior": posterior, **row}
        for posterior, r in variants.items()
        for row in r.stopping(float(cfg.calibration.threshold))
    ]
    files.append(
        _write_csv(
            stop,
            out_dir / "stopping.csv",
            [
                "posterior",
                "policy",
                "method",
                "threshold",
                "runs",
                "stop_rate",
                "mean_touches_at_stop",
                "wrong_of_stops",
                "wrong_of_runs",
                "accuracy_at_end",
            ],
        )
    )
    timing = {}
    for key, t in result.timings.items():
        prop = float(np.mean(t["propose_s"])) if t["propose_s"] else 0.0
        reg = float(np.mean(t["register_s_per_episode"])) if t["register_s_per_episode"] else 0.0
        timing[key] = {"scoring_s": prop, "registration_s_per_episode_batched": reg, "proposals": len(t["propose_s"])}
    timing["load_average"] = os.getloadavg()
    timing["cpu_count"] = os.cpu_count()
    (out_dir / "timing.json").write_text(json.dumps(timing, indent=1))
    files.append(out_dir / "timing.json")
    files.append(result.save(out_dir / "active.npz"))
    if cfg.tensorboard.enabled:
        from torch.utils.tensorboard import SummaryWriter

        with SummaryWriter(str(out_dir)) as w:
            for r in rates:
                w.add_scalar(f"active/{r['policy']}/{r['method'].replace('/', '_')}", r["rate"], r["m"])
            for c in cal:
                if c["m"] != "all" and c["posterior"] == "trained":
                    w.add_scalar(f"ece/{c['policy']}/{c['method'].replace('/', '_')}", c["ece"], c["m"])
    log.info(
        "rates:\n%s",
        "\n".join(
            f"{r['policy']:>6} {r['method']:<14} m={r['m']:>2} {r['rate']:.3f} [{r['ci_low']:.3f}, {r['ci_high']:.3f}]"
            for r in rates
            if r["m"] in (1, 5, 10, 20)
        ),
    )
    log.info("stopping rule: %s", stop)
    log.info("timing: %s", timing)
    log.info("done in %.1f s; outputs in %s", float(result.settings.get("wall_time_s", float("nan"))), out_dir)
    return {"result": result, "files": files}


@hydra.main(version_base="1.3", config_path="../conf", config_name="active")
def main(cfg: DictConfig) -> None:
    out = HydraConfig.get().runtime.output_dir
    if cfg.get("combine"):
        # e.g. folds run as parallel jobs: combine='[multirun/.../0_active.folds=[0],...]'
        parts = [ActiveResult.load(Path(hydra.utils.to_absolute_path(str(d))) / "active.npz") for d in cfg.combine]
        write_outputs(ActiveResult.concatenate(parts), cfg, out)
        return
    run(cfg, out)


if __name__ == "__main__":
    main()
