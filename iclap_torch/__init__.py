"""iclap_torch: Iterative Closest Labeled Point tactile object recognition in PyTorch.

Pipeline (one subpackage each): sensors -> data -> features -> codebook ->
registration -> recognizers -> evaluation. ``sim`` simulates the WTS + Phantom
Omni rig and writes datasets in the same format as real recordings.
"""

from .data import (
    WTS_0614_34A,
    DatasetFormatError,
    Exploration,
    ObjectInfo,
    SensorSpec,
    TactileDataset,
    load_dataset,
    save_dataset,
)

__version__ = "0.1.0"

__all__ = [
    "SensorSpec",
    "WTS_0614_34A",
    "ObjectInfo",
    "Exploration",
    "TactileDataset",
    "DatasetFormatError",
    "load_dataset",
    "save_dataset",
    "__version__",
]
