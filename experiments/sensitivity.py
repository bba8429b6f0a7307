"""When does fusion pay? The sensitivity study behind ``recognize.py experiment=sensitivity``.

    python experiments/recognize.py experiment=sensitivity
    python experiments/recognize.py experiment=sensitivity sensitivity.design=full 'sensitivity.seeds=[0,1,2]'

For every seed of ``sensitivity.seeds`` it simulates one independent paper20
world with the objects exactly in place (placement 0 mm / 0 deg; the
calibration, tip, mounting and tilt errors of the dataset config stay on),
cached. Every condition (per-touch position noise, placement jitter) is then
derived from it without re-simulating the tactile frames, which depend on
neither: :func:`place_explorations` moves each exploration by a random
placement (offset uniform in a disc of ``placement_mm``, rotation about the
vertical uniform in +-``placement_deg``, the same distribution as the
simulator's ``pose_jitter_*``; exact for the frames and the pad-frame errors,
and up to the world-frame calibration scale, <= 0.1 mm here, for the
positions), and :func:`iclap_torch.sim.errors.add_position_noise` adds the
noise. Then it runs the leave-one-out protocol with every method of the
``methods`` config (every condition, world and fold one task of one pool of
``sensitivity.n_jobs`` worker processes, :func:`iclap_torch.evaluation.leave_one_out_many`;
default -1, one per core), and bootstraps the rates and the Table I pairs' paired
differences over worlds, folds and draws (:mod:`iclap_torch.evaluation.stats`).

Outputs (run folder, copied to ``publish_dir``):

* ``sensitivity.csv``: position_noise_mm, placement_mm, placement_deg, method, m,
  rate, ci_low, ci_high (rates in [0, 1], 95 % bootstrap interval);
* ``sensitivity_differences.csv``: the same conditions with method_a, method_b,
  m, mean, ci_low, ci_high, p_value, significant for every Table I pair;
* ``sensitivity.png``: iCLAP - ICP and iCLAP - BoW against the position noise
  (at the base placement) and against the placement (at the base noise), at
  ``sensitivity.figure_touches``, with the interval bands;
* ``sensitivity.md``: the differences table; ``conditions/<name>/results.json``;
* TensorBoard scalars ``sensitivity_noise/<a>_vs_<b>/m<m>`` (step = noise in
  0.01 mm) and ``sensitivity_placement/<a>_vs_<b>/m<m>`` (step = placement
  index k, the placements sorted by (offset, rotation) as on the x axis of
  ``sensitivity.png``, see :func:`placement_steps`), with ``/ci_low`` and
  ``/ci_high`` and band charts.
"""

from __future__ import annotations

import csv
import logging
import time
from pathlib import Path

import numpy as np
from omegaconf import DictConfig, OmegaConf

from iclap_torch.evaluation import EvaluationResult, bootstrap_rates, leave_one_out_many, table1_pairs, tag_safe
from iclap_torch.runtime import resolve_jobs
from iclap_torch.sim.cache import cache_simulations, cached_simulation, simulation_settings
from iclap_torch.sim.errors import add_position_noise

log = logging.getLogger("sensitivity")

CSV_COLUMNS = ["position_noise_mm", "placement_mm", "placement_deg", "method", "m", "rate", "ci_low", "ci_high"]
DIFF_COLUMNS = [
    "position_noise_mm",
    "placement_mm",
    "placement_deg",
    "method_a",
    "method_b",
    "m",
    "mean",
    "ci_low",
    "ci_high",
    "p_value",
    "significant",
]


def conditions(scfg) -> list[dict]:
    """The (position_noise_mm, placement_mm, placement_deg) conditions of a ``sensitivity`` config."""
    s = OmegaConf.to_container(scfg, resolve=True) if isinstance(scfg, DictConfig) else dict(scfg)
    noise = [float(x) for x in s.get("position_noise_mm", [0.0, 0.5, 1.0, 2.0, 4.0])]
    placement = [tuple(float(v) for v in p) for p in s.get("placement", [[0, 0], [3, 5], [10, 20]])]
    if not noise or min(noise) < 0:
        raise ValueError(f"sensitivity.position_noise_mm: expected values >= 0, got {noise}")
    if not placement or any(len(p) != 2 or min(p) < 0 for p in placement):
        raise ValueError(f"sensitivity.placement: expected [mm, deg] pairs >= 0, got {placement}")
    design = s.get("design", "cross")
    if design == "full":
        pairs = [(n, p) for p in placement for n in noise]
    elif design == "cross":
        base_n = float(s.get("base_noise_mm", noise[0]))
        base_p = tuple(float(v) for v in s.get("base_placement", placement[0]))
        pairs = [(n, base_p) for n in noise] + [(base_n, p) for p in placement if p != base_p]
    else:
        raise ValueError(f"sensitivity.design: expected 'cross' or 'full', got {design!r}")
    out, seen = [], set()
    for n, (mm, deg) in pairs:
        if (n, mm, deg) not in seen:
            seen.add((n, mm, deg))
            out.append({"position_noise_mm": n, "placement_mm": mm, "placement_deg": deg})
    return out


def condition_name(c: dict) -> str:
    return f"noise{c['position_noise_mm']:g}_place{c['placement_mm']:g}mm{c['placement_deg']:g}deg"


_PLACE_STREAM = 0x91ACE


def place_explorations(dataset, offset_mm: float, yaw_deg: float, seed: int = 0):
    """A copy of ``dataset`` with every exploration moved by a random placement on the table.

    Each exploration gets an offset uniform in the disc of radius ``offset_mm``
    and a rotation about the vertical uniform in +-``yaw_deg`` (about the world
    origin, where the simulated objects stand), from a stream keyed by (seed,
    object id, exploration index): positions p -> R p + t, orientations R_pad
    -> R R_pad. Frames are unchanged (a placement on the table does not change
    what the pad feels).

    Args:
        dataset: TactileDataset (e.g. simulated with pose_jitter_mm = pose_jitter_deg = 0).
        offset_mm, yaw_deg: placement jitter (>= 0).
        seed: seed of the placements.
    """
    import dataclasses

    from iclap_torch.data import TactileDataset
    from iclap_torch.data.geometry import quaternion_to_matrix
    from iclap_torch.sim import matrix_to_quaternion

    if offset_mm < 0 or yaw_deg < 0:
        raise ValueError(f"offset_mm, yaw_deg: expected >= 0, got {offset_mm}, {yaw_deg}")
    if offset_mm == 0 and yaw_deg == 0:
        return dataset
    exps = []
    for e in dataset.explorations:
        rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, int(e.object_id), int(e.index), _PLACE_STREAM])
        theta = np.deg2rad(yaw_deg) * rng.uniform(-1.0, 1.0)
        r, phi = offset_mm * np.sqrt(rng.random()), rng.uniform(0, 2 * np.pi)
        c, s_ = np.cos(theta), np.sin(theta)
        R = np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]])
        t = np.array([r * np.cos(phi), r * np.sin(phi), 0.0])
        pos = np.asarray(e.positions, dtype=np.float64) @ R.T + t
        quats = e.orientations
        if quats is not None:
            quats = matrix_to_quaternion(R[None] @ quaternion_to_matrix(quats))
        exps.append(dataclasses.replace(e, positions=pos, orientations=quats))
    meta = dict(dataset.meta)
    meta["added_placement"] = {"offset_mm": float(offset_mm), "yaw_deg": float(yaw_deg), "seed": int(seed)}
    return TactileDataset(dataset.sensor, list(dataset.objects), exps, meta)


def _recognize():
    """experiments/recognize.py as module ``recognize`` (loaded once from beside this file; no sys.path change)."""
    from iclap_torch.runtime import load_script

    return load_script(Path(__file__).resolve().parent / "recognize.py")


def base_settings(cfg: DictConfig, seed: int) -> dict:
    """Simulation settings of a world: the dataset config with the objects exactly in place."""
    settings = simulation_settings(cfg.dataset)
    settings.update(seed=int(seed), pose_jitter_mm=0.0, pose_jitter_deg=0.0)
    return settings


def world_dataset(cfg: DictConfig, cond: dict, seed: int):
    """One world (simulator seed) of one condition: the cached world, placed and with the condition's noise."""
    ds = cached_simulation(base_settings(cfg, seed), cfg.data_dir)
    if cfg.dataset.get("object_ids") is not None:
        ds = ds.filter(object_ids=list(cfg.dataset.object_ids))
    ds = place_explorations(ds, cond["placement_mm"], cond["placement_deg"], seed=int(seed))
    return add_position_noise(ds, cond["position_noise_mm"], seed=int(seed))


def _pairs(result: EvaluationResult, cfg: DictConfig) -> list[tuple[str, str]]:
    pairs = table1_pairs(result.methods)
    for p in (cfg.get("stats") or {}).get("pairs") or []:
        a, b = str(p[0]), str(p[1])
        if a in result.methods and b in result.methods and (a, b) not in pairs:
            pairs.append((a, b))
    return pairs


def run_sensitivity(cfg: DictConfig, out_dir: str | Path) -> dict:
    """The whole study for a composed config; returns {"rows", "diff_rows", "files", "wall_time_s"}."""
    from iclap_torch.runtime import configure_threads

    recognize = _recognize()
    configure_threads(recognize.job_threads(cfg))  # as recognize.run: num_threads, else torch's default
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if cfg.dataset.get("kind") != "simulated":
        raise ValueError("dataset.kind: the sensitivity study needs a simulated dataset")
    scfg = cfg.sensitivity
    conds = conditions(scfg)
    seeds = [int(s) for s in scfg.get("seeds", [0, 1])]
    if not seeds or len(set(seeds)) != len(seeds):
        raise ValueError(f"sensitivity.seeds: expected distinct seeds, got {seeds}")
    st = recognize.stats_settings(cfg)
    t0 = time.perf_counter()
    tasks = [(c, s) for c in conds for s in seeds]
    log.info("sensitivity: %d conditions x %d worlds = %d evaluations", len(conds), len(seeds), len(tasks))
    n_jobs = resolve_jobs(scfg.get("n_jobs", -1), name="sensitivity.n_jobs")
    # simulate the worlds first (the uncached ones in parallel processes), so that the jobs only load them
    cache_simulations([base_settings(cfg, s) for s in seeds], cfg.data_dir, n_jobs=n_jobs)
    log.info("sensitivity: datasets ready after %.1f s", time.perf_counter() - t0)
    datasets = [world_dataset(cfg, c, s) for c, s in tasks]
    # every (condition, world, fold) is one task of one pool of n_jobs workers (library code only)
    worlds = leave_one_out_many(
        datasets, recognize.build_recognizers(cfg.methods), **recognize.protocol_settings(cfg), n_jobs=n_jobs
    )
    rows, diff_rows, per_cond = [], [], []
    for ci, c in enumerate(conds):
        res = EvaluationResult.concat(worlds[ci * len(seeds) : (ci + 1) * len(seeds)], worlds=seeds)
        res.meta["condition"] = c
        res.to_json(out_dir / "conditions" / condition_name(c) / "results.json")
        boot = bootstrap_rates(res, n_boot=st["n_boot"], level=st["level"], levels=st["levels"], seed=st["seed"])
        for method in boot.methods:
            rate, lo, hi = boot.interval(method)
            for j, m in enumerate(boot.touches):
                rows.append(
                    {
                        **c,
                        "method": method,
                        "m": m,
                        "rate": float(rate[j]),
                        "ci_low": float(lo[j]),
                        "ci_high": float(hi[j]),
                    }
                )
        diffs = {(a, b): boot.difference(a, b) for a, b in _pairs(res, cfg)}
        for d in diffs.values():
            for r in d.rows():
                diff_rows.append({**c, **r})
        per_cond.append((c, diffs))
    wall = time.perf_counter() - t0
    files = [
        write_csv(rows, out_dir / "sensitivity.csv", CSV_COLUMNS),
        write_csv(
            [{**r, "significant": int(r["significant"])} for r in diff_rows],
            out_dir / "sensitivity_differences.csv",
            DIFF_COLUMNS,
        ),
    ]
    touches = [int(t) for t in scfg.get("figure_touches", [5, 10, 20]) if int(t) in list(cfg.eval.touches)]
    base_n = float(scfg.get("base_noise_mm", 0.5))
    base_p = tuple(float(v) for v in scfg.get("base_placement", [3.0, 5.0]))
    files.append(plot_sensitivity(diff_rows, out_dir / "sensitivity.png", touches, base_n, base_p))
    (out_dir / "sensitivity.md").write_text(differences_markdown(diff_rows, touches, len(seeds), st))
    files.append(out_dir / "sensitivity.md")
    if cfg.tensorboard.enabled:
        write_sensitivity_tensorboard(diff_rows, rows, out_dir, base_n, base_p, conds)
    if cfg.get("publish_dir"):
        import shutil

        import hydra

        try:
            pub = Path(hydra.utils.to_absolute_path(str(cfg.publish_dir)))
        except ValueError:
            pub = Path(str(cfg.publish_dir))
        pub.mkdir(parents=True, exist_ok=True)
        for f in files:
            shutil.copy2(f, pub / f.name)
        log.info("published %d files to %s", len(files), pub)
    log.info("sensitivity: %d evaluations in %.1f s; outputs in %s", len(tasks), wall, out_dir)
    log.info("paired differences (points):\n%s", (out_dir / "sensitivity.md").read_text())
    return {"rows": rows, "diff_rows": diff_rows, "files": files, "wall_time_s": wall}


def write_csv(rows: list[dict], path: Path, columns: list[str]) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=columns, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow(r)
    return path


def _cell(r) -> str:
    return (
        f"{100 * r['mean']:+.1f} [{100 * r['ci_low']:+.1f}, {100 * r['ci_high']:+.1f}]{'*' if r['significant'] else ''}"
    )


def differences_markdown(diff_rows: list[dict], touches: list[int], n_worlds: int, st: dict) -> str:
    """One row per (condition, pair), one column per m: "mean [low, high]" in points, * = significant."""
    keys = list(
        dict.fromkeys(
            (r["position_noise_mm"], r["placement_mm"], r["placement_deg"], r["method_a"], r["method_b"])
            for r in diff_rows
        )
    )
    lines = [
        "| noise (mm) | placement (mm / deg) | comparison | " + " | ".join(f"m={t}" for t in touches) + " |",
        "|---|---|---|" + "---|" * len(touches),
    ]
    for k in keys:
        cells = []
        for t in touches:
            hit = [
                r
                for r in diff_rows
                if (r["position_noise_mm"], r["placement_mm"], r["placement_deg"], r["method_a"], r["method_b"]) == k
                and r["m"] == t
            ]
            cells.append(_cell(hit[0]) if hit else "—")
        lines.append(f"| {k[0]:g} | {k[1]:g} / {k[2]:g} | {k[3]} − {k[4]} | " + " | ".join(cells) + " |")
    lines += [
        "",
        f"Points; paired bootstrap {100 * st['level']:.0f} % interval over {'/'.join(st['levels'])} "
        f"({n_worlds} simulated worlds per condition, {st['n_boot']} replicates); * = the interval excludes 0.",
    ]
    return "\n".join(lines) + "\n"


def placement_steps(rows) -> dict[tuple[float, float], int]:
    """{(placement_mm, placement_deg): k}: the placements of ``rows`` (conditions, rate or difference rows)
    sorted by (offset, rotation), whatever the order of the config; k is the x of the placement in
    ``sensitivity.png`` and the step of the ``sensitivity_placement`` / ``sensitivity_rate_placement``
    TensorBoard scalars."""
    placements = sorted({(float(r["placement_mm"]), float(r["placement_deg"])) for r in rows})
    return {p: k for k, p in enumerate(placements)}


def noise_step(position_noise_mm: float) -> int:
    """TensorBoard step of a position noise: the noise in 0.01 mm (its x in ``sensitivity.png`` is the noise in
    mm, so both follow the value, not the order of the config)."""
    return int(round(100 * float(position_noise_mm)))


def _line(diff_rows, a, b, t, key, fixed):
    sel = [r for r in diff_rows if r["method_a"] == a and r["method_b"] == b and r["m"] == t and fixed(r)]
    sel.sort(key=key)
    return sel


def plot_sensitivity(
    diff_rows: list[dict], path: Path, touches: list[int], base_noise: float, base_placement: tuple[float, float]
) -> Path:
    """2 x 2 panels: rows iCLAP - ICP / iCLAP - BoW; columns against the noise / the placement; bands = intervals."""
    from iclap_torch.evaluation import method_label
    from iclap_torch.evaluation.naming import parse_method_name
    from iclap_torch.evaluation.plots import new_figure

    fig, ax0 = new_figure((11.0, 7.5))
    fig.delaxes(ax0)
    axes = np.array([[fig.add_subplot(2, 2, 2 * i + j + 1) for j in range(2)] for i in range(2)])
    pairs = list(dict.fromkeys((r["method_a"], r["method_b"]) for r in diff_rows))
    colors = {t: c for t, c in zip(touches, ["tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple"])}
    styles = ["-", "--", ":", "-."]
    descs = list(dict.fromkeys(parse_method_name(a)[1] for a, _ in pairs))
    steps = placement_steps(diff_rows)
    placements = list(steps)
    for i, family in enumerate(("icp", "bow")):
        for a, b in pairs:
            if parse_method_name(b)[0] != family:
                continue
            ls = styles[descs.index(parse_method_name(a)[1]) % len(styles)]
            for t in touches:
                label = f"{method_label(a)}, m={t}"
                # against the noise, at the base placement
                sel = _line(
                    diff_rows,
                    a,
                    b,
                    t,
                    lambda r: r["position_noise_mm"],
                    lambda r: (r["placement_mm"], r["placement_deg"]) == tuple(base_placement),
                )
                if sel:
                    x = [r["position_noise_mm"] for r in sel]
                    axes[i, 0].plot(
                        x, [100 * r["mean"] for r in sel], ls, marker="o", ms=3, color=colors[t], label=label
                    )
                    axes[i, 0].fill_between(
                        x,
                        [100 * r["ci_low"] for r in sel],
                        [100 * r["ci_high"] for r in sel],
                        color=colors[t],
                        alpha=0.12,
                    )
                # against the placement, at the base noise
                sel = _line(
                    diff_rows,
                    a,
                    b,
                    t,
                    lambda r: (r["placement_mm"], r["placement_deg"]),
                    lambda r: r["position_noise_mm"] == base_noise,
                )
                if sel:
                    x = [steps[(r["placement_mm"], r["placement_deg"])] for r in sel]
                    axes[i, 1].plot(
                        x, [100 * r["mean"] for r in sel], ls, marker="o", ms=3, color=colors[t], label=label
                    )
                    axes[i, 1].fill_between(
                        x,
                        [100 * r["ci_low"] for r in sel],
                        [100 * r["ci_high"] for r in sel],
                        color=colors[t],
                        alpha=0.12,
                    )
        name = "ICP" if family == "icp" else "BoW (same descriptor)"
        axes[i, 0].set_ylabel(f"iCLAP − {name} (points)")
        axes[i, 0].set_title(
            f"iCLAP − {name} vs position noise (placement {base_placement[0]:g} mm / {base_placement[1]:g}°)",
            fontsize="small",
        )
        axes[i, 1].set_title(f"iCLAP − {name} vs placement (noise {base_noise:g} mm)", fontsize="small")
        axes[i, 0].set_xlabel("per-touch position noise, std per axis (mm)")
        axes[i, 1].set_xlabel("placement jitter (offset mm / rotation deg)")
        axes[i, 1].set_xticks(range(len(placements)))
        axes[i, 1].set_xticklabels([f"{mm:g} / {deg:g}" for mm, deg in placements])
        for ax in axes[i]:
            ax.axhline(0, color="k", lw=0.8)
            ax.grid(True, alpha=0.3)
        axes[i, 0].legend(fontsize="x-small", ncol=2)
    fig.suptitle("When does fusion pay? Paired differences with 95 % intervals (simulated paper20)", fontsize="medium")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path


def write_sensitivity_tensorboard(diff_rows, rows, out_dir: Path, base_noise, base_placement, conds) -> Path:
    """Scalars of the differences (and rates) along both sweeps, with band charts (Custom Scalars)."""
    from torch.utils.tensorboard import SummaryWriter

    steps = placement_steps(conds)  # the order of sensitivity.png's x axis, not that of the config
    writer = SummaryWriter(log_dir=str(out_dir))
    layout = {"sensitivity: noise": {}, "sensitivity: placement": {}}
    try:
        for r in diff_rows:
            base = f"{tag_safe(r['method_a'])}_vs_{tag_safe(r['method_b'])}/m{r['m']}"
            for sweep, on, step in (
                (
                    "noise",
                    (r["placement_mm"], r["placement_deg"]) == tuple(base_placement),
                    noise_step(r["position_noise_mm"]),
                ),
                (
                    "placement",
                    r["position_noise_mm"] == base_noise,
                    steps[(r["placement_mm"], r["placement_deg"])],
                ),
            ):
                if not on:
                    continue
                tag = f"sensitivity_{sweep}/{base}"
                writer.add_scalar(tag, r["mean"], global_step=step)
                writer.add_scalar(f"{tag}/ci_low", r["ci_low"], global_step=step)
                writer.add_scalar(f"{tag}/ci_high", r["ci_high"], global_step=step)
                layout[f"sensitivity: {sweep}"][f"{r['method_a']} - {r['method_b']}, m={r['m']}"] = [
                    "Margin",
                    [tag, f"{tag}/ci_low", f"{tag}/ci_high"],
                ]
        for r in rows:
            if (r["placement_mm"], r["placement_deg"]) == tuple(base_placement):
                writer.add_scalar(
                    f"sensitivity_rate_noise/{tag_safe(r['method'])}/m{r['m']}",
                    r["rate"],
                    global_step=noise_step(r["position_noise_mm"]),
                )
            if r["position_noise_mm"] == base_noise:
                writer.add_scalar(
                    f"sensitivity_rate_placement/{tag_safe(r['method'])}/m{r['m']}",
                    r["rate"],
                    global_step=steps[(r["placement_mm"], r["placement_deg"])],
                )
        writer.add_custom_scalars(layout)
        writer.flush()
    finally:
        writer.close()
    return out_dir
