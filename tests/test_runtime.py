"""No import-time side effects, and the one thread helper of the entry points (iclap_torch.runtime)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from iclap_torch.runtime import THREAD_ENV_VARS, configure_threads

ROOT = Path(__file__).resolve().parents[1]
SUBPACKAGES = [
    "data",
    "sim",
    "sim.cache",
    "features",
    "features.plots",
    "codebook",
    "registration",
    "recognizers",
    "evaluation",
    "training",
    "sensors",
    "plotting",
    "runtime",
    "cli",
]


def run_python(code: str, env_drop=("OMP_WAIT_POLICY", *THREAD_ENV_VARS, "MPLBACKEND")) -> str:
    env = {k: v for k, v in os.environ.items() if k not in env_drop}
    env["PYTHONPATH"] = str(ROOT)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=180, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc.stdout.strip().splitlines()[-1]


def test_importing_the_library_changes_no_process_state():
    # third-party dependencies first (scikit-learn sets KMP_* variables of its own), then the library
    code = f"""
import json, os, sys, importlib
import numpy, scipy, sklearn, cv2, torch, matplotlib
before_env, before_backend = dict(os.environ), matplotlib.get_backend()
for name in {SUBPACKAGES!r}:
    importlib.import_module("iclap_torch." + name)
changed = sorted(k for k in set(os.environ) | set(before_env) if os.environ.get(k) != before_env.get(k))
print(json.dumps({{"changed": changed, "backend_same": matplotlib.get_backend() == before_backend}}))
"""
    out = json.loads(run_python(code))
    assert out["changed"] == []
    assert out["backend_same"]
    # `import iclap_torch` alone loads neither torch nor changes the environment, so that an entry
    # point can still call configure_threads before torch is imported
    lazy = json.loads(
        run_python(
            "import json, os, sys; b = dict(os.environ); import iclap_torch; "
            "print(json.dumps(['torch' in sys.modules, dict(os.environ) == b]))"
        )
    )
    assert lazy == [False, True]


def test_configure_threads_before_torch_sets_policy_and_threads():
    code = """
import json, os, sys
from iclap_torch.runtime import configure_threads
info = configure_threads(1)
import torch
print(json.dumps({**info, "torch": torch.get_num_threads(), "env": {k: os.environ.get(k) for k in
      ("OMP_WAIT_POLICY", "OMP_NUM_THREADS", "MKL_NUM_THREADS")}}))
"""
    out = json.loads(run_python(code))
    assert out["num_threads"] == 1 and out["torch"] == 1
    assert out["wait_policy"] == "PASSIVE" and out["wait_policy_in_effect"] is True
    assert out["env"] == {"OMP_WAIT_POLICY": "PASSIVE", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def test_configure_threads_after_torch_and_user_setting_kept():
    code = """
import json, os
os.environ["OMP_WAIT_POLICY"] = "ACTIVE"   # the user's choice is kept
import torch
from iclap_torch.runtime import configure_threads
a = configure_threads(2)
del os.environ["OMP_WAIT_POLICY"]
b = configure_threads(None)                # torch loaded before the variable was set: not in effect
print(json.dumps([a, b, torch.get_num_threads()]))
"""
    a, b, n = json.loads(run_python(code))
    assert a == {"num_threads": 2, "wait_policy": "ACTIVE", "wait_policy_in_effect": True}
    assert b == {"num_threads": 2, "wait_policy": "PASSIVE", "wait_policy_in_effect": False} and n == 2
    no_torch = json.loads(
        run_python(
            "import json, sys; from iclap_torch.runtime import configure_threads; "
            "i = configure_threads(None, wait_policy=None); print(json.dumps([i, 'torch' in sys.modules]))"
        )
    )
    assert no_torch == [{"num_threads": None, "wait_policy": None, "wait_policy_in_effect": False}, False]


@pytest.mark.parametrize("bad", [0, -1, 1.5, "2", True])
def test_configure_threads_rejects_bad_counts(bad):
    with pytest.raises(ValueError, match="num_threads"):
        configure_threads(bad)


def test_configure_threads_rejects_bad_policy():
    with pytest.raises(ValueError, match="wait_policy"):
        configure_threads(None, wait_policy="sleepy")


def test_no_sys_path_changes_in_scripts_and_tests():
    offenders = []
    for folder in ("experiments", "tests", "iclap_torch"):
        for f in (ROOT / folder).rglob("*.py"):
            text = f.read_text()
            if "sys.path." + "insert" in text or "sys.path." + "append" in text:
                offenders.append(str(f.relative_to(ROOT)))
    assert offenders == [], offenders


def test_no_backend_switch_and_no_thread_variables_outside_the_helper():
    """The library never calls matplotlib.use; scripts set OpenMP variables only through configure_threads."""
    use = [
        str(f.relative_to(ROOT))
        for f in (ROOT / "iclap_torch").rglob("*.py")
        if "matplotlib." + "use(" in f.read_text()
    ]
    assert use == [], use
    direct = []
    for f in (ROOT / "experiments").rglob("*.py"):
        for line in f.read_text().splitlines():
            if "os.environ" in line and ("OMP_" in line or "MKL_" in line) and "get(" not in line:
                direct.append(f"{f.relative_to(ROOT)}: {line.strip()}")
    assert direct == [], direct


def test_plot_reliability_keeps_the_backend_and_pyplot_state():
    code = """
import json, matplotlib
matplotlib.use("svg")                       # the caller's backend (Agg would hide a switch to Agg)
import matplotlib.pyplot as plt
import numpy as np
from iclap_torch.evaluation.calibration import plot_reliability
fig = plot_reliability({"a": (np.array([0.2, 0.9, 0.7]), np.array([0, 1, 1]))}, n_bins=5)
print(json.dumps([matplotlib.get_backend(), plt.get_fignums(), type(fig).__name__, type(fig.canvas).__name__]))
"""
    assert json.loads(run_python(code)) == ["svg", [], "Figure", "FigureCanvasAgg"]


def test_load_script_loads_once_without_sys_path_changes(tmp_path):
    from iclap_torch.runtime import load_script

    script = tmp_path / "helper_script_i19.py"
    script.write_text("import itertools\nCOUNTER = itertools.count()\nLOADS = next(COUNTER)\nVALUE = 42\n")
    path_before = list(sys.path)
    try:
        mod = load_script(script)
        assert mod.__name__ == "helper_script_i19" and mod.VALUE == 42
        assert sys.modules["helper_script_i19"] is mod
        assert load_script(str(script)) is mod  # a second caller gets the same module
        other = tmp_path / "other" / "helper_script_i19.py"
        other.parent.mkdir()
        other.write_text("VALUE = 1\n")
        with pytest.raises(ValueError, match="name: module 'helper_script_i19' is already loaded"):
            load_script(other)
        assert load_script(other, name="helper_script_i19_other").VALUE == 1
    finally:
        sys.modules.pop("helper_script_i19", None)
        sys.modules.pop("helper_script_i19_other", None)
    assert sys.path == path_before
    with pytest.raises(FileNotFoundError, match="path: no script"):
        load_script(tmp_path / "missing.py")
    broken = tmp_path / "broken_script_i19.py"
    broken.write_text("raise RuntimeError('boom')\n")
    with pytest.raises(RuntimeError, match="boom"):
        load_script(broken)
    assert "broken_script_i19" not in sys.modules  # nothing half-executed is left registered


def test_active_script_uses_recognize_through_load_script():
    """experiments/active.py gets the dataset and method builders of recognize.py without sys.path."""
    from iclap_torch.runtime import load_script

    path_before = list(sys.path)
    active = load_script(ROOT / "experiments" / "active.py", name="experiments_active_i19")
    try:
        assert Path(active.recognize.__file__).resolve() == ROOT / "experiments" / "recognize.py"
        assert sys.modules["recognize"] is active.recognize
        assert callable(active.recognize.build_dataset) and callable(active.recognize.build_recognizers)
        assert sys.path == path_before
    finally:
        sys.modules.pop("experiments_active_i19", None)
