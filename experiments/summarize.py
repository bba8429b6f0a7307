"""Collect a Hydra sweep of experiments/recognize.py into one table and one figure.

    python experiments/summarize.py multirun/2026-12-14/17-05-00
    python experiments/summarize.py SWEEP_DIR --out report/ --m 10

Reads every ``results.json`` under SWEEP_DIR with its job's
``.hydra/overrides.yaml`` and writes (into ``--out``, default SWEEP_DIR):

* ``summary.md``: a Table I-style markdown table, one row per job and
  descriptor (best BoW, best iCLAP, best ICP, largest improvement of iCLAP over
  the better single-modality method), plus the rate of every method at m;
* ``summary.csv``: long form, one row per job, method and m (rates in [0, 1]);
* ``table1.csv``: the Table I rows of every job;
* ``differences.csv``: per job, every Table I pair (iCLAP - ICP, iCLAP - BoW
  per descriptor) and the job's extra ``stats.pairs``, and m: the paired
  difference with its hierarchical bootstrap interval and whether it excludes
  0, with the job's own ``stats`` settings (levels, n_boot, level, seed; as in
  the job's own differences.csv, see experiments/recognize.py and
  :mod:`iclap_torch.evaluation.stats`); summary.md shows them at the jobs'
  ``stats.touches`` (or ``--m``), ``*`` marking the significant ones;
* ``comparison.png``: rate against touches, one panel per method family,
  one line per job labelled by the overrides that differ between jobs.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np
import yaml
from omegaconf import DictConfig, OmegaConf

from iclap_torch.evaluation import EvaluationResult, descriptor_title, method_label, parse_method_name
from iclap_torch.evaluation.naming import FAMILY_TITLES
from iclap_torch.evaluation.plots import new_figure


def _recognize():
    """experiments/recognize.py as module ``recognize`` (loaded once from beside this file; no sys.path change)."""
    from iclap_torch.runtime import load_script

    return load_script(Path(__file__).resolve().parent / "recognize.py")


def job_stats_config(result: EvaluationResult, n_boot: int | None = None, level: float | None = None) -> DictConfig:
    """The ``stats`` settings of the job that wrote ``result`` (``result.meta["config"]["stats"]``; the defaults
    of experiments/recognize.py where the result has none) as a config ``{"stats": ...}``, with ``n_boot`` and
    ``level`` replaced where given."""
    config = result.meta.get("config") if isinstance(result.meta, dict) else None
    stats = dict((config or {}).get("stats") or {}) if isinstance(config, dict) else {}
    if n_boot is not None:
        stats["n_boot"] = int(n_boot)
    if level is not None:
        stats["level"] = float(level)
    return OmegaConf.create({"stats": stats})


def job_comparisons(result: EvaluationResult, cfg: DictConfig) -> tuple[dict, dict]:
    """(stats settings, {(a, b): PairedDifference}) of one job: the same bootstrap as the job's own
    differences (``recognize.comparisons``: the Table I pairs and ``stats.pairs``, with ``stats.levels``,
    ``n_boot``, ``level`` and ``seed``)."""
    recognize = _recognize()
    _, diffs = recognize.comparisons(result, cfg)
    return recognize.stats_settings(cfg), diffs


def _interval_text(st: dict) -> str:
    pct = f"{round(100 * st['level'], 6):g}"
    return f"{pct} % paired bootstrap interval over {'/'.join(st['levels'])}, {st['n_boot']} replicates"


def find_jobs(sweep_dir: Path) -> list[dict]:
    """[{job, path, overrides: {key: value str}, result}] for every results.json, sorted by job number/name."""
    jobs = []
    for path in sorted(sweep_dir.rglob("results.json")):
        job_dir = path.parent
        ov_file = job_dir / ".hydra" / "overrides.yaml"
        result = EvaluationResult.from_json(path)
        if ov_file.exists():
            overrides = yaml.safe_load(ov_file.read_text()) or []
        else:
            overrides = result.meta.get("overrides", [])
        ov = {}
        for item in overrides:
            key, _, value = str(item).partition("=")
            ov[key.lstrip("+~")] = value
        jobs.append(
            {"job": str(job_dir.relative_to(sweep_dir)) or ".", "path": job_dir, "overrides": ov, "result": result}
        )

    def order(j):
        head = j["job"].split("_", 1)[0]
        return (int(head) if head.isdigit() else 1 << 30, j["job"])

    return sorted(jobs, key=order)


def varying_keys(jobs: list[dict]) -> list[str]:
    """Override keys whose values differ between jobs (or that only some jobs set)."""
    keys = sorted({k for j in jobs for k in j["overrides"]})
    return [k for k in keys if len({j["overrides"].get(k) for j in jobs}) > 1] or keys


def _pct(x):
    return "—" if x is None else f"{100 * x:.2f}"


def summarize(
    sweep_dir: str | Path,
    out_dir: str | Path | None = None,
    m: int | None = None,
    n_boot: int | None = None,
    level: float | None = None,
) -> dict[str, Path]:
    """Write summary.md, summary.csv, table1.csv, differences.csv and comparison.png; returns their paths.

    Args:
        sweep_dir: the sweep folder (``hydra.sweep.dir``), searched recursively.
        out_dir: output folder (default ``sweep_dir``).
        m: touch count of the "rate at m" columns (default: each job's largest m)
            and of the differences table (default: each job's ``stats.touches`` where evaluated).
        n_boot, level: bootstrap replicates and confidence level of the paired intervals (default: each
            job's ``stats.n_boot`` / ``stats.level``; its ``stats.levels``, ``seed`` and ``pairs`` are used
            too, from ``result.meta["config"]``).
    """
    sweep_dir = Path(sweep_dir)
    if not sweep_dir.is_dir():
        raise ValueError(f"sweep_dir: {sweep_dir} is not a folder")
    jobs = find_jobs(sweep_dir)
    if not jobs:
        raise ValueError(f"sweep_dir: no results.json under {sweep_dir}")
    out_dir = Path(out_dir) if out_dir is not None else sweep_dir
    out_dir.mkdir(parents=True, exist_ok=True)
    all_keys = sorted({k for j in jobs for k in j["overrides"]})
    vary = varying_keys(jobs)

    # long-form rates
    summary_csv = out_dir / "summary.csv"
    with open(summary_csv, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["job", *all_keys, "method", "m", "rate", "fold_std", "folds"])
        for j in jobs:
            fr = j["result"].fold_rates()
            for method, d in fr.items():
                for t, v in d.items():
                    w.writerow(
                        [
                            j["job"],
                            *[j["overrides"].get(k, "") for k in all_keys],
                            method,
                            t,
                            float(v.mean()),
                            float(v.std()),
                            len(v),
                        ]
                    )

    # Table I rows per job
    table_rows = []
    for j in jobs:
        for r in j["result"].table1():
            table_rows.append({"job": j["job"], **{k: j["overrides"].get(k, "") for k in all_keys}, **r})
    table1_csv = out_dir / "table1.csv"
    with open(table1_csv, "w", newline="") as fh:
        fields = list(table_rows[0]) if table_rows else ["job", *all_keys]
        w = csv.DictWriter(fh, fieldnames=fields)
        w.writeheader()
        for r in table_rows:
            w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in fields})

    # paired differences per job
    diff_rows = []
    for j in jobs:
        try:
            j["stats"], diffs = job_comparisons(j["result"], job_stats_config(j["result"], n_boot, level))
        except ValueError as exc:  # e.g. a stats.pairs method the job did not run
            raise ValueError(f"{j['job']}: {exc}") from None
        for (_a, _b), d in diffs.items():
            for r in d.rows():
                diff_rows.append(
                    {
                        "job": j["job"],
                        **{k: j["overrides"].get(k, "") for k in all_keys},
                        **r,
                        "worlds": d.n_worlds,
                        "levels": "/".join(d.levels),
                        "level": d.level,
                        "n_boot": d.n_boot,
                    }
                )
    differences_csv = out_dir / "differences.csv"
    with open(differences_csv, "w", newline="") as fh:
        fields = [
            "job",
            *all_keys,
            "method_a",
            "method_b",
            "m",
            "mean",
            "ci_low",
            "ci_high",
            "p_value",
            "significant",
            "worlds",
            "levels",
            "level",
            "n_boot",
        ]
        w = csv.DictWriter(fh, fieldnames=fields)
        w.writeheader()
        for r in diff_rows:
            w.writerow({**r, "significant": int(r["significant"])})

    # markdown
    lines = [
        f"# Sweep summary: {sweep_dir}",
        "",
        f"{len(jobs)} jobs; rates in percent (leave-one-out, mean over folds); best = best over m.",
        "",
    ]
    head = ["job", *vary, "descriptor", "BoW best", "iCLAP best", "ICP best", "improvement (points, m)"]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in table_rows:
        imp = "—" if r["improvement"] is None else f"{100 * r['improvement']:+.2f} (m={r['improvement_m']})"
        cells = [
            r["job"],
            *[str(r.get(k, "")) for k in vary],
            descriptor_title(r["descriptor"]),
            _pct(r["bow"]),
            _pct(r["iclap"]),
            _pct(r["icp"]),
            imp,
        ]
        lines.append("| " + " | ".join(cells) + " |")
    lines += [
        "",
        "Rate of every method at m" + ("" if m is None else f" = {m}") + " (largest m of the job if not given):",
        "",
    ]
    head = ["job", *vary, "method", "m", "rate", "fold std"]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for j in jobs:
        rates, std = j["result"].rates(), j["result"].rate_std()
        for method in j["result"].methods:
            t = m if m is not None else max(rates[method]) if rates[method] else None
            if t is None or t not in rates[method]:
                continue
            lines.append(
                "| "
                + " | ".join(
                    [
                        j["job"],
                        *[j["overrides"].get(k, "") for k in vary],
                        method,
                        str(t),
                        _pct(rates[method][t]),
                        _pct(std[method][t]),
                    ]
                )
                + " |"
            )
    if diff_rows:
        if m is not None:
            ms = [m]
        else:  # each job's stats.touches that it evaluated (all its m when none), as in its differences.md
            ms = sorted(
                {
                    t
                    for j in jobs
                    for t in [t for t in j["stats"]["touches"] if t in j["result"].touches] or j["result"].touches
                }
            )
        texts = list(dict.fromkeys(_interval_text(j["stats"]) for j in jobs))
        if len(texts) == 1:
            how = texts[0]
        else:  # the jobs were run with different stats settings
            how = "each job's own: " + "; ".join(f"{j['job']}: {_interval_text(j['stats'])}" for j in jobs)
        lines += [
            "",
            f"Paired differences (points, {how}; * = the interval excludes 0):",
            "",
        ]
        head = ["job", *vary, "comparison", *[f"m={t}" for t in ms]]
        lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        seen = []
        for r in diff_rows:
            key = (r["job"], r["method_a"], r["method_b"])
            if key not in seen:
                seen.append(key)
        for job, a, b in seen:
            cells = []
            for t in ms:
                hit = [r for r in diff_rows if (r["job"], r["method_a"], r["method_b"], r["m"]) == (job, a, b, t)]
                if not hit:
                    cells.append("—")
                    continue
                r = hit[0]
                cells.append(
                    f"{100 * r['mean']:+.1f} [{100 * r['ci_low']:+.1f}, {100 * r['ci_high']:+.1f}]"
                    f"{'*' if r['significant'] else ''}"
                )
            ov = next(jj["overrides"] for jj in jobs if jj["job"] == job)
            lines.append("| " + " | ".join([job, *[ov.get(k, "") for k in vary], f"{a} − {b}", *cells]) + " |")
    summary_md = out_dir / "summary.md"
    summary_md.write_text("\n".join(lines) + "\n")

    # figure: one panel per family
    families = []
    for j in jobs:
        for method in j["result"].methods:
            f = parse_method_name(method)[0]
            if f not in families:
                families.append(f)
    fig, ax0 = new_figure((4.2 * len(families), 4.0))
    fig.delaxes(ax0)
    axes = [fig.add_subplot(1, len(families), i + 1) for i in range(len(families))]
    cmap = __import__("matplotlib").colormaps["tab20"]
    for ax, fam in zip(axes, families):
        k = 0
        for j in jobs:
            rates = j["result"].rates()
            for method in j["result"].methods:
                if parse_method_name(method)[0] != fam or not rates[method]:
                    continue
                ms = sorted(rates[method])
                label = ",".join(f"{key.split('.')[-1]}={j['overrides'].get(key, '')}" for key in vary) or j["job"]
                if len([mm for mm in j["result"].methods if parse_method_name(mm)[0] == fam]) > 1:
                    label += f" {method_label(method)}"
                ax.plot(
                    ms,
                    100 * np.array([rates[method][t] for t in ms]),
                    marker="o",
                    ms=3,
                    color=cmap(k % 20),
                    label=label,
                )
                k += 1
        ax.set_title(FAMILY_TITLES.get(fam, fam))
        ax.set_xlabel("number of touches m")
        ax.set_ylabel("recognition rate (%)")
        ax.set_ylim(0, 100)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize="x-small", loc="lower right")
    comparison = out_dir / "comparison.png"
    fig.savefig(comparison, dpi=110)
    return {
        "summary.md": summary_md,
        "summary.csv": summary_csv,
        "table1.csv": table1_csv,
        "differences.csv": differences_csv,
        "comparison.png": comparison,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("sweep_dir", help="sweep folder (hydra.sweep.dir), searched recursively for results.json")
    parser.add_argument("--out", default=None, help="output folder (default: SWEEP_DIR)")
    parser.add_argument("--m", type=int, default=None, help="touch count of the 'rate at m' table (default: largest)")
    parser.add_argument(
        "--n-boot", type=int, default=None, help="bootstrap replicates of the paired intervals (default: each job's)"
    )
    parser.add_argument(
        "--level", type=float, default=None, help="confidence level of the paired intervals (default: each job's)"
    )
    args = parser.parse_args(argv)
    try:
        files = summarize(args.sweep_dir, args.out, args.m, n_boot=args.n_boot, level=args.level)
    except ValueError as exc:
        print(f"summarize: {exc}", file=sys.stderr)
        return 1
    for _name, path in files.items():
        print(f"wrote {path}")
    print(files["summary.md"].read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
