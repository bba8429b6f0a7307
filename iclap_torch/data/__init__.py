"""Data model and on-disk format of tactile explorations."""

from .contact import contact_load, segment_contacts
from .dataset import WTS_0614_34A, Exploration, ObjectInfo, SensorSpec, TactileDataset
from .folds import (
    SAMPLINGS,
    InnerFold,
    draw_rng,
    draw_test_sets,
    exploration_digest,
    exploration_indices,
    fold_split,
    inner_draws,
    inner_folds,
)
from .io import (
    DatasetFormatError,
    OrphanFilesWarning,
    append_exploration,
    load_dataset,
    load_exploration,
    orphan_files,
    save_dataset,
    save_exploration,
    sensor_mismatch,
)
from .lock import DatasetLock, DatasetLockedError

__all__ = [
    "SensorSpec",
    "WTS_0614_34A",
    "ObjectInfo",
    "Exploration",
    "TactileDataset",
    "DatasetFormatError",
    "OrphanFilesWarning",
    "DatasetLock",
    "DatasetLockedError",
    "orphan_files",
    "load_dataset",
    "save_dataset",
    "load_exploration",
    "save_exploration",
    "sensor_mismatch",
    "append_exploration",
    "segment_contacts",
    "contact_load",
    "SAMPLINGS",
    "exploration_indices",
    "fold_split",
    "InnerFold",
    "inner_folds",
    "inner_draws",
    "draw_rng",
    "draw_test_sets",
    "exploration_digest",
]
