"""Data model and on-disk format of tactile explorations."""

from .contact import contact_load, segment_contacts
from .dataset import WTS_0614_34A, Exploration, ObjectInfo, SensorSpec, TactileDataset
from .io import DatasetFormatError, append_exploration, load_dataset, load_exploration, save_dataset, save_exploration

__all__ = [
    "SensorSpec",
    "WTS_0614_34A",
    "ObjectInfo",
    "Exploration",
    "TactileDataset",
    "DatasetFormatError",
    "load_dataset",
    "save_dataset",
    "load_exploration",
    "save_exploration",
    "append_exploration",
    "segment_contacts",
    "contact_load",
]
