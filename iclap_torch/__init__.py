"""iclap_torch: Iterative Closest Labeled Point tactile object recognition in PyTorch.

Pipeline (one subpackage each): sensors -> data -> features -> codebook ->
registration -> recognizers -> evaluation. ``sim`` simulates the WTS + Phantom
Omni rig and writes datasets in the same format as real recordings.

Importing the package changes no process state (no environment variables, no
matplotlib backend) and loads its subpackages and torch on first use, so that an
entry point can call :func:`iclap_torch.runtime.configure_threads` before torch
is imported.
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

# Names re-exported from iclap_torch.data, loaded on first access (PEP 562).
_DATA_NAMES = (
    "SensorSpec",
    "WTS_0614_34A",
    "ObjectInfo",
    "Exploration",
    "TactileDataset",
    "DatasetFormatError",
    "load_dataset",
    "save_dataset",
)
_SUBPACKAGES = frozenset(
    {
        "sensors",
        "data",
        "features",
        "codebook",
        "registration",
        "recognizers",
        "evaluation",
        "training",
        "sim",
        "plotting",
        "runtime",
        "cli",
        "active",
    }
)

__all__ = [*_DATA_NAMES, "__version__"]


def __getattr__(name: str):
    if name in _DATA_NAMES:
        return getattr(importlib.import_module(".data", __name__), name)
    if name in _SUBPACKAGES:
        return importlib.import_module(f".{name}", __name__)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted({*globals(), *_DATA_NAMES, *_SUBPACKAGES})
