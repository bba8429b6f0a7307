"""The gradients of batched_icp (and so LearnedICLAPRecognizer.fit) do not depend on thread timing.

The backward of advanced indexing ``x[idx]`` with repeated indices adds in a thread-dependent order on CPU;
with 2 torch threads the source gradients of the same call differed from run to run (about one run in three
on a 80 x 20 problem) until the differentiable re-solve gathered with ``index_select``.
"""

from __future__ import annotations

import torch

from iclap_torch.registration import batched_icp


def test_batched_icp_gradients_are_identical_run_to_run_with_two_threads():
    old = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        g = torch.Generator().manual_seed(0)
        src = (torch.randn(80, 20, 5, generator=g) * 10).requires_grad_(True)
        tgt = (torch.randn(20, 100, 5, generator=g) * 10).requires_grad_(True)
        slen = torch.randint(3, 21, (80,), generator=g)
        runs = []
        for _ in range(12):
            r = batched_icp(src, tgt, slen, None, max_iterations=5)
            runs.append(torch.autograd.grad(r.error.sum(), (src, tgt)))
        for gs, gt in runs[1:]:
            assert torch.equal(gs, runs[0][0])
            assert torch.equal(gt, runs[0][1])
        # not vacuous: both clouds receive gradient
        assert runs[0][0].abs().sum() > 0 and runs[0][1].abs().sum() > 0
    finally:
        torch.set_num_threads(old)
