"""The paper's evaluation: leave-one-out protocol, results, Table I, figures, TensorBoard.

* :func:`leave_one_out` runs the protocol and returns an :class:`EvaluationResult`;
  :func:`leave_one_out_many` runs it on several datasets (worlds, conditions) with one pool of workers.
* Method names follow :mod:`~iclap_torch.evaluation.naming`: ``"bow/<descriptor>"``,
  ``"icp"``, ``"iclap/<descriptor>"``.
* :mod:`~iclap_torch.evaluation.stats`: paired differences between methods with
  hierarchical bootstrap intervals (worlds, folds, draws): :func:`paired_difference`,
  :func:`paired_differences` (every Table I pair), :func:`bootstrap_rates`.
* :mod:`~iclap_torch.evaluation.plots` draws Figs. 6-8 and confusion matrices;
  :mod:`~iclap_torch.evaluation.tensorboard` writes TensorBoard runs.
* :class:`FoldCheckpointRecognizer` evaluates per-fold learned checkpoints
  (:mod:`~iclap_torch.evaluation.fold_checkpoints`).
"""

from .fold_checkpoints import (
    FoldCheckpointRecognizer,
    checkpoint_train_digests,
    checkpoint_train_explorations,
    learned_recognizers,
)
from .naming import DESCRIPTOR_TITLES, descriptor_title, method_name, parse_method_name, tag_safe
from .plots import (
    confusion_images,
    method_label,
    plot_confusion,
    plot_rates,
    render_figure,
    save_figure,
    save_image,
)
from .protocol import SAMPLINGS, draw_key, draw_rng, draw_test_sets, leave_one_out, leave_one_out_many
from .result import (
    EvaluationResult,
    format_rates_markdown,
    format_table1_markdown,
    write_rates_csv,
    write_table1_csv,
)
from .stats import (
    BootstrapRates,
    PairedDifference,
    bootstrap_rates,
    check_paired,
    format_differences_markdown,
    format_rate_intervals_markdown,
    paired_difference,
    paired_differences,
    table1_pairs,
    write_differences_csv,
    write_rate_intervals_csv,
)
from .tensorboard import flatten_hparams, hparam_metrics, metric_keys, write_tensorboard

#: The paper's Table I: {descriptor: (BoW %, iCLAP %, improvement points)}.
PAPER_TABLE1 = {
    "tactile_sift": (78.32, 80.28, 14.76),
    "zernike": (73.40, 85.36, 18.00),
    "hu": (46.40, None, None),
    "raw": (26.60, None, None),
}

__all__ = [
    "leave_one_out",
    "leave_one_out_many",
    "draw_test_sets",
    "draw_rng",
    "draw_key",
    "paired_difference",
    "paired_differences",
    "bootstrap_rates",
    "table1_pairs",
    "check_paired",
    "format_differences_markdown",
    "format_rate_intervals_markdown",
    "write_differences_csv",
    "write_rate_intervals_csv",
    "PairedDifference",
    "BootstrapRates",
    "SAMPLINGS",
    "FoldCheckpointRecognizer",
    "learned_recognizers",
    "checkpoint_train_explorations",
    "checkpoint_train_digests",
    "EvaluationResult",
    "format_table1_markdown",
    "format_rates_markdown",
    "write_table1_csv",
    "write_rates_csv",
    "plot_rates",
    "plot_confusion",
    "confusion_images",
    "save_figure",
    "render_figure",
    "save_image",
    "method_label",
    "write_tensorboard",
    "flatten_hparams",
    "hparam_metrics",
    "metric_keys",
    "method_name",
    "parse_method_name",
    "descriptor_title",
    "tag_safe",
    "DESCRIPTOR_TITLES",
    "PAPER_TABLE1",
]
