"""The benchmark's vectorised NumPy baseline must compute what the kernels compute.

``bench/numpy_verify.py`` is only a yardstick for speed, but a yardstick that drifts from
the semantics would make every reported ratio meaningless; both of its paths (the
kernels' broad-phase algorithm and the dense all-pairs path) are held to the kernels.
The bench modules come from the ``numpy_verify`` / ``verify_bench`` fixtures (tests/conftest.py).
"""

from __future__ import annotations

import numpy as np
import pytest

from geomjax import kernels as K
from geomjax.batch import pack_batch


def _batch(VB, workload: str, n: int):
    if workload == "realistic":
        trajs, _ = VB.realistic_trajectories(n, seed=3)
    else:
        trajs = VB.random_walk_trajectories(n, H=64, seed=4)
    return pack_batch([VB.scene_arrays()] * n, list(trajs))


@pytest.mark.parametrize("workload", ["realistic", "random_walk"])
@pytest.mark.parametrize("mode", ["vertex", "exact"])
@pytest.mark.parametrize("broad_phase", [True, False])
@pytest.mark.parametrize("cost_substeps", [True, False])
def test_numpy_baseline_matches_kernels(numpy_verify, verify_bench, workload, mode, broad_phase,
                                        cost_substeps):
    NV, VB = numpy_verify, verify_bench
    batch = _batch(VB, workload, 16)
    cfg = K.KernelConfig(collision=mode, cost_substeps=cost_substeps)
    res = K.verify(batch, cfg)
    first, code, cost, reward = NV.numpy_verify(
        *VB._np_inputs(batch), collision=mode, substeps=cfg.substeps,
        cost_substeps=cost_substeps, broad_phase=broad_phase)
    real = np.asarray(batch.traj_mask)
    np.testing.assert_array_equal(first[real], np.asarray(res.first_fail_state)[real])
    np.testing.assert_array_equal(code[real], np.asarray(res.code)[real])
    np.testing.assert_allclose(cost[real], np.asarray(res.cost)[real], rtol=2e-3, atol=1e-6)
    np.testing.assert_allclose(reward[real], np.asarray(res.reward)[real], rtol=2e-3)
    assert len(set(code[real].tolist())) > 1, "the workload should mix verdicts"
