"""The torch engine on every device PyTorch sees, against the compiled CPU kernel; experiments/bench_device.py.

``batched_icp`` runs its torch engine for tensors on any device other than the CPU (issue 18, item 6). Here each
available device (the CPU, with the torch engine forced, and CUDA where PyTorch sees it) runs registrations and
recognizers whose answers are compared with the compiled kernel's on the CPU. The CUDA cases need a GPU: on a
machine without one they are reported as skipped, not passed (docs/benchmarks.md says which figures were run on a
GPU); on a GPU machine, ``python -m pytest tests/test_devices.py`` is the device check.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from test_recognizers import _SHAPES, HU, _exploration

from iclap_torch.recognizers import ICLAPRecognizer, ICPRecognizer
from iclap_torch.registration import _fused_nn, argmin, batched_icp, icp
from iclap_torch.runtime import load_script

bench = load_script(Path(__file__).resolve().parents[1] / "experiments" / "bench_device.py", "bench_device")

CUDA = pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device here (a GPU machine runs these)")
DEVICES = ["cpu", pytest.param("cuda", marks=CUDA)]
needs_kernel = pytest.mark.skipif(
    not _fused_nn.available(), reason=f"compiled kernel unavailable: {_fused_nn.unavailable_reason()}"
)


def _clouds(dim: int, dtype, batch: int = 6, models: int = 5, seed: int = 0):
    """Padded test sets (B, 9, dim) of 1..9 points drawn from (M, 60, dim) random surfaces, with noise (mm)."""
    rng = np.random.default_rng(seed)
    tgt = torch.zeros(models, 60, dim, dtype=dtype)
    tlen = torch.tensor([60 - 7 * (m % 3) for m in range(models)])
    for m in range(models):
        d = rng.normal(size=(int(tlen[m]), 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        pts = d * rng.uniform(20, 60, size=3)
        if dim > 3:
            pts = np.c_[pts, rng.integers(1, 8, size=(len(pts), dim - 3))]
        tgt[m, : len(pts)] = torch.as_tensor(pts, dtype=dtype)
    src = torch.zeros(batch, 9, dim, dtype=dtype)
    slen = torch.tensor([1 + (b * 4) % 9 for b in range(batch)])
    for b in range(batch):
        m, n = b % models, int(slen[b])
        pick = rng.choice(int(tlen[m]), size=n, replace=False)
        x = tgt[m, pick].clone()
        x[:, :3] += torch.as_tensor(rng.normal(scale=1.5, size=(n, 3)), dtype=dtype)
        src[b, :n] = x
    return src, tgt, slen, tlen


# ------------------------------------------------------------------ registration on each device


@needs_kernel
@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("dim", [3, 4])
@pytest.mark.parametrize("transform", ["se3", "translation"])
def test_torch_engine_on_device_matches_the_compiled_kernel(device, dim, transform):
    """float64: the same iterations and correspondences, errors and transforms equal to rounding; the results
    come back on the inputs' device."""
    src, tgt, slen, tlen = _clouds(dim, torch.float64)
    ref = batched_icp(src, tgt, slen, tlen, transform=transform, engine="compiled", return_correspondences=True)
    dev = torch.device(device)
    out = batched_icp(
        src.to(dev), tgt.to(dev), slen.to(dev), tlen.to(dev), transform=transform, engine="torch",
        return_correspondences=True,
    )  # fmt: skip
    assert all(f.device.type == dev.type for f in out)
    assert torch.equal(out.iterations.cpu(), ref.iterations)
    assert torch.equal(out.converged.cpu(), ref.converged)
    assert torch.equal(out.correspondences.cpu(), ref.correspondences)
    torch.testing.assert_close(out.error.cpu(), ref.error, rtol=1e-9, atol=1e-12)
    torch.testing.assert_close(out.rotation.cpu(), ref.rotation, rtol=0, atol=1e-9)
    torch.testing.assert_close(out.translation.cpu(), ref.translation, rtol=0, atol=1e-8)


@pytest.mark.parametrize("device", DEVICES)
def test_gradient_flows_on_device(device):
    """The error is differentiable in the source on the device, and its gradient equals the CPU one."""
    src, tgt, slen, tlen = _clouds(3, torch.float64, batch=3, models=2, seed=4)
    grads = []
    for dev in ("cpu", device):
        s = src.to(dev).requires_grad_(True)
        out = batched_icp(s, tgt.to(dev), slen.to(dev), tlen.to(dev), engine="torch")
        out.error.sum().backward()
        assert s.grad is not None and s.grad.device.type == torch.device(dev).type
        grads.append(s.grad.cpu())
    torch.testing.assert_close(grads[1], grads[0], rtol=1e-9, atol=1e-12)
    assert grads[0].abs().sum() > 0  # a real gradient, not zeros


# ------------------------------------------------------------------ recognizers on each device


def _world():
    """test_recognizers' three-object world: 3 training explorations per object, one held-out test set each."""
    train = [_exploration(o, i) for o in _SHAPES for i in range(3)]
    return train, [_exploration(o, 9, n=12) for o in _SHAPES]


RECOGNIZERS = {
    "icp": lambda device: ICPRecognizer(device=device, dtype="float64"),
    "iclap": lambda device: ICLAPRecognizer(
        descriptor="hu", descriptor_params=HU, k=3, n_init=2, device=device, dtype="float64"
    ),
}


@needs_kernel
@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("name", sorted(RECOGNIZERS))
def test_recognizer_on_device_equals_the_cpu_kernel(name, device, monkeypatch):
    """fit / decision_function / predict through the torch engine on the device give the compiled CPU kernel's
    scores (to rounding) and the same predictions."""
    train, test = _world()
    cpu = RECOGNIZERS[name]("cpu").fit(train)
    scores_cpu, pred_cpu = cpu.decision_function(test), cpu.predict(test)
    # the torch engine also for CPU tensors (for CUDA tensors it is the only one)
    monkeypatch.setattr(icp, "resolve_engine", lambda engine, like: "torch")
    monkeypatch.setattr(argmin, "resolve_engine", lambda engine, like: "torch")
    ran, torch_run = [], icp._run_torch
    monkeypatch.setattr(icp, "_run_torch", lambda prob, *a: ran.append(prob.src.device.type) or torch_run(prob, *a))
    rec = RECOGNIZERS[name](device).fit(train)
    np.testing.assert_allclose(rec.decision_function(test), scores_cpu, rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(rec.predict(test), pred_cpu)
    assert ran and set(ran) == {torch.device(device).type}  # the torch engine ran, on the device
    assert (pred_cpu == np.array([e.object_id for e in test])).mean() >= 0.5  # a world the recognizer can read


# ------------------------------------------------------------------ experiments/bench_device.py


def _result(err, iters, corr=None):
    err = torch.as_tensor(err, dtype=torch.float64)
    b, m = err.shape
    z = torch.zeros(b, m)
    return icp.ICPResult(err, z, z, z.bool(), torch.as_tensor(iters), corr)


def test_agreement_known_answers():
    a = _result([[1.0, 2.0], [3.0, 1.0]], [[2, 3], [4, 5]], torch.tensor([[[0, 1], [2, 2]], [[1, 1], [0, 0]]]))
    same = bench.agreement(a, a)
    assert same == {"same_iterations": 1.0, "same_winner": 1.0, "max_rel_error_diff": 0.0, "same_correspondences": 1.0}
    # the second test set's winner flips (model 1 -> 0), one pair's iterations and one pair's matches differ
    b = _result([[1.0, 2.0], [0.5, 1.0]], [[2, 3], [4, 6]], torch.tensor([[[0, 1], [2, 2]], [[1, 1], [0, 1]]]))
    got = bench.agreement(b, a)
    assert got["same_iterations"] == 0.75 and got["same_winner"] == 0.5 and got["same_correspondences"] == 0.75
    assert got["max_rel_error_diff"] == pytest.approx(2.5 / 3.0)
    assert bench.agreement(_result([[1.0]], [[1]]), _result([[1.0]], [[1]]))["same_correspondences"] is None
    with pytest.raises(ValueError, match="different shapes"):
        bench.agreement(_result([[1.0, 2.0]], [[1, 1]]), a)


def test_time_engine_returns_the_calls_result():
    src, tgt, slen, tlen = _clouds(4, torch.float32, seed=2)
    secs, res, peak = bench.time_engine(src, tgt, slen, tlen, engine="torch", device="cpu", budget_mb=64, repeats=2)
    direct = batched_icp(src, tgt, slen, tlen, engine="torch", memory_budget_mb=64)
    assert secs > 0 and (peak is None or peak >= 0)
    assert all(torch.equal(getattr(res, f), getattr(direct, f)) for f in ("error", "iterations", "rotation"))
    with pytest.raises(ValueError, match="repeats"):
        bench.time_engine(src, tgt, slen, tlen, engine="torch", device="cpu", budget_mb=64, repeats=0)


@needs_kernel
def test_run_workload_and_main_on_the_cpu(tmp_path, capsys, monkeypatch):
    row = bench.run_workload("tiny", 3, 4, 50, 12, (1, 5, 9), device="cpu", budget_mb=64, device_budget_mb=64,
                             repeats=1, correspondences=True)  # fmt: skip
    assert row["pairs"] == 48 and row["compiled_s"] > 0 and row["device_s"] > 0
    assert row["compiled_over_device"] == row["compiled_s"] / row["device_s"]
    assert row["same_winner"] == 1.0 and row["same_iterations"] >= 0.9 and row["same_correspondences"] >= 0.9
    out = tmp_path / "bd.json"
    monkeypatch.setattr(bench, "WORKLOADS", (("tiny ICP", 3, 4, 50, 20, (1, 5)), ("tiny iCLAP", 4, 4, 50, 20, (3,))))
    assert bench.main(["--device", "cpu", "--repeats", "1", "--only", "ICP", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "tiny ICP" in text and "C/dev" in text and "tiny iCLAP" not in text
    rows = json.loads(out.read_text())["rows"]
    assert [r["workload"] for r in rows] == ["tiny ICP"] and rows[0]["pairs"] == 80


def test_main_refuses_bad_arguments(capsys):
    with pytest.raises(SystemExit):
        bench.main(["--device", "nope"])
    assert "--device" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        bench.main(["--repeats", "0", "--device", "cpu"])
    assert "--repeats" in capsys.readouterr().err
    if not torch.cuda.is_available():
        with pytest.raises(SystemExit):
            bench.main(["--device", "cuda"])
        assert "no CUDA device" in capsys.readouterr().err


def test_device_check_script_parses_and_names_its_steps():
    """experiments/device_check.sh (the one command for a GPU machine) is valid bash and runs the device tests,
    the suite and the device benchmark (run in full by hand here with the optional packages hidden)."""
    import shutil
    import subprocess

    script = Path(__file__).resolve().parents[1] / "experiments" / "device_check.sh"
    bash = shutil.which("bash")
    if bash is None:
        pytest.skip("no bash on this machine")
    subprocess.run([bash, "-n", str(script)], check=True, timeout=30)
    text = script.read_text()
    assert "tests/test_devices.py" in text and "experiments/bench_device.py" in text and "-m pytest" in text
