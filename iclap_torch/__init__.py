"""iclap_torch: Iterative Closest Labeled Point tactile object recognition in PyTorch.

Pipeline (one subpackage each): sensors -> data -> features -> codebook ->
registration -> recognizers -> evaluation. ``sim`` simulates the WTS + Phantom
Omni rig and writes datasets in the same format as real recordings.
"""

import os as _os

# Idle OpenMP threads of torch spin on their core by default, which makes 2 threads
# slower than 1 on a loaded 2-core machine (measured: up to 10x on the feature and
# ICP benchmarks). PASSIVE lets them sleep; it only acts if set before torch is
# imported, and a value the user set is kept.
_os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from .data import (  # noqa: E402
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
