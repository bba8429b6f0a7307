"""Test-session settings."""

import os

from iclap_torch.runtime import configure_threads

# Before torch is imported: idle OpenMP threads sleep instead of spinning, so the two
# xdist workers on a 2-core machine do not steal each other's cores.
configure_threads()


import pytest  # noqa: E402


@pytest.fixture
def fresh_load(tmp_path):
    """``fresh_load(model_path, test_sets)``: see :func:`fresh_process_decisions`."""
    return lambda model_path, test_sets: fresh_process_decisions(model_path, test_sets, tmp_path)


def fresh_process_decisions(model_path, test_sets, tmp_path):
    """Load a saved recognizer in a fresh Python process that imports only ``iclap_torch.recognizers.base``.

    The test sets travel as plain arrays. Returns (class name, (B, n_classes)
    decision values computed in that process, modules of iclap_torch imported
    before loading).
    """
    import json
    import subprocess
    import sys

    import numpy as np

    arrays = {}
    for i, e in enumerate(test_sets):
        arrays[f"frames_{i}"] = e.frames
        arrays[f"positions_{i}"] = e.positions
        if e.baseline is not None:
            arrays[f"baseline_{i}"] = e.baseline
    data = tmp_path / "fresh_sets.npz"
    np.savez(data, **arrays)
    out = tmp_path / "fresh_out.npz"
    code = (
        "import sys, json, numpy as np\n"
        "from iclap_torch.recognizers.base import load_recognizer\n"
        "before = sorted(m for m in sys.modules if m.startswith('iclap_torch.'))\n"
        "from iclap_torch.data import Exploration\n"
        "z = np.load(sys.argv[2])\n"
        f"sets = [Exploration(-1, -1, z[f'frames_{{i}}'], z[f'positions_{{i}}'], baseline=z[f'baseline_{{i}}'] "
        f"if f'baseline_{{i}}' in z.files else None) for i in range({len(test_sets)})]\n"
        "rec = load_recognizer(sys.argv[1])\n"
        "np.savez(sys.argv[3], dec=rec.decision_function(sets))\n"
        "print(json.dumps({'cls': type(rec).__name__, 'before': before}))\n"
    )
    env = dict(os.environ)
    proc = subprocess.run(
        [sys.executable, "-c", code, str(model_path), str(data), str(out)],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
    )
    assert proc.returncode == 0, proc.stderr
    info = json.loads(proc.stdout.strip().splitlines()[-1])
    with np.load(out) as z:
        dec = z["dec"]
    return info["cls"], dec, info["before"]
