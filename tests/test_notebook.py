"""Execute notebooks/walkthrough.ipynb in smoke mode (ICLAP_SMOKE=1) with nbclient."""

from __future__ import annotations

from pathlib import Path

import nbformat
from nbclient import NotebookClient

NOTEBOOK = Path(__file__).resolve().parents[1] / "notebooks" / "walkthrough.ipynb"


def test_walkthrough_notebook_runs_in_smoke_mode(monkeypatch, tmp_path):
    monkeypatch.setenv("ICLAP_SMOKE", "1")
    nb = nbformat.read(NOTEBOOK, as_version=4)
    NotebookClient(nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}).execute()
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]
    assert not [o for o in outputs if o.get("output_type") == "error"]
    text = "".join(o.get("text", "") for o in outputs if o.get("output_type") == "stream")
    assert "smoke mode: True" in text
    assert "| iclap/zernike |" in text  # the rates table of the leave-one-out run
    images = [o for o in outputs if "image/png" in o.get("data", {})]
    assert len(images) >= 3  # tactile images, 4D cloud, rate curves
