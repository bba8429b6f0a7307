"""End-to-end training of learned tactile features through differentiable iCLAP.

    from iclap_torch.training import TrainConfig, train_folds, learned_recognizers
    runs = train_folds(dataset, "runs/learned", TrainConfig(steps=200))
    recs = learned_recognizers({f: r.checkpoint for f, r in runs.items()})
    result = leave_one_out(dataset, recs)

Library code only (no Hydra); ``experiments/train_features.py`` is the
Hydra entry point.
"""

from ..features import learned as _learned  # registers the "learned" descriptor
from .episodes import Episode, ReadingData, exploration_digest, fold_split, prepare_readings, sample_episode
from .evaluate import FoldCheckpointRecognizer, checkpoint_train_digests, checkpoint_train_explorations, learned_recognizers
from .recognizer import LABEL_SOURCES, TrainedCodebookICLAPRecognizer
from .loss import LABEL_MODES, OBJECTIVES, LossOutput, iclap_loss, label_coordinates, nn_loss
from .trainer import FoldTraining, TrainConfig, temperature_at, train_fold, train_folds

__all__ = [
    "ReadingData",
    "Episode",
    "prepare_readings",
    "sample_episode",
    "fold_split",
    "LossOutput",
    "LABEL_MODES",
    "label_coordinates",
    "iclap_loss",
    "nn_loss",
    "OBJECTIVES",
    "TrainConfig",
    "FoldTraining",
    "temperature_at",
    "train_fold",
    "train_folds",
    "FoldCheckpointRecognizer",
    "TrainedCodebookICLAPRecognizer",
    "LABEL_SOURCES",
    "learned_recognizers",
    "checkpoint_train_explorations",
    "checkpoint_train_digests",
    "exploration_digest",
]
