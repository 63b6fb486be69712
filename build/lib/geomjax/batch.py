"""Padded batches for the verifier kernels.

Trajectories differ in length, scenes in obstacle count and objects in vertex count, but a
jitted kernel wants one static shape. A :class:`VerifyBatch` holds every array padded to a
*bucketed* size plus a boolean mask per padded axis (the jax-md idea: padding plus masks,
never ragged data). Bucketing keeps a stream of batches of varying size down to a handful
of compiles instead of one per batch.

Padding contents never matter: the kernels replace padded states by the last real state
and padded vertices by the last real vertex, and mask padded obstacles and trajectories.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import jax
import numpy as np

from geomjax.scene import Scene

# x0, x1, y0, y1 of a rectangle, matching the scene JSON's {"x": [lo, hi], "y": [lo, hi]}.
RECT_FIELDS = 4


def bucket_size(n: int, minimum: int = 1) -> int:
    """Round ``n`` up to a bucket: multiples of 4 up to 16, then powers of two.

    Small axes (vertices, obstacles) are unrolled in the kernels, so rounding 12 up to 16
    would cost a third more work; multiples of 4 keep the waste small where it matters
    and powers of two keep the number of distinct shapes small where sizes vary widely.
    """
    n = max(int(n), int(minimum), 1)
    if n <= 16:
        return -(-n // 4) * 4 if n > 2 else n
    return 1 << (n - 1).bit_length()


# Batch-axis buckets. Bigger batches are padded to a multiple of the last bucket and the
# kernels run them chunk by chunk, so the batch axis takes at most three shapes.
BATCH_BUCKETS = (8, 64, 512)


def bucket_batch(n: int) -> int:
    """Smallest batch bucket holding ``n`` rows, or the next multiple of the largest."""
    for size in BATCH_BUCKETS:
        if n <= size:
            return size
    return -(-n // BATCH_BUCKETS[-1]) * BATCH_BUCKETS[-1]


def bucket_pow2(n: int, minimum: int = 1) -> int:
    """Round ``n`` up to a power of two (used for the batch and trajectory axes)."""
    n = max(int(n), int(minimum), 1)
    return 1 << (n - 1).bit_length()


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class VerifyBatch:
    """B trajectories with their scenes, padded; every mask is True on real entries.

    Shapes: states (B, T, 3) as (x, y, phi); state_mask (B, T), a prefix per row with at
    least one True for real trajectories; verts (B, N, 2) body-frame polygon in boundary
    order; vert_mask (B, N), a prefix of at least 3; obstacles (B, M, 4) as
    (x0, x1, y0, y1); obstacle_mask (B, M), any pattern; workspace (B, 4); limits (B, 2) as
    (max_step_lin, max_step_ang); traj_mask (B,) False for rows that only fill the batch
    bucket.
    """

    states: jax.Array
    state_mask: jax.Array
    verts: jax.Array
    vert_mask: jax.Array
    obstacles: jax.Array
    obstacle_mask: jax.Array
    workspace: jax.Array
    limits: jax.Array
    traj_mask: jax.Array

    @property
    def shape(self) -> tuple[int, int, int, int]:
        """(B, T, N, M) of the padded arrays."""
        b, t, _ = self.states.shape
        return b, t, self.verts.shape[1], self.obstacles.shape[1]


@dataclass(frozen=True)
class SceneArrays:
    """The numeric part of a scene that the kernels read, as float64 NumPy arrays.

    Built once per scene and reused: G completions of one prompt share it.
    """

    verts: np.ndarray  # (N, 2)
    obstacles: np.ndarray  # (M, 4)
    workspace: np.ndarray  # (4,)
    limits: np.ndarray  # (2,)

    @classmethod
    def from_scene(cls, scene: Scene) -> SceneArrays:
        obstacles = np.array(
            [[o.x[0], o.x[1], o.y[0], o.y[1]] for o in scene.obstacles], dtype=np.float64
        ).reshape(-1, RECT_FIELDS)
        ws = scene.workspace
        return cls(
            verts=np.asarray(scene.object.vertices, dtype=np.float64),
            obstacles=obstacles,
            workspace=np.array([ws.x[0], ws.x[1], ws.y[0], ws.y[1]], dtype=np.float64),
            limits=np.array(
                [scene.limits.max_step_lin, scene.limits.max_step_ang], dtype=np.float64
            ),
        )


def pack_batch(
    scenes: Sequence[SceneArrays],
    trajectories: Sequence[np.ndarray],
    *,
    dtype: np.dtype | type = np.float32,
    pad_batch: int | None = None,
    pad_states: int | None = None,
    pad_verts: int | None = None,
    pad_obstacles: int | None = None,
) -> VerifyBatch:
    """Pad ``trajectories`` (each (T_b, 3)) and their scenes into one bucketed batch.

    Explicit ``pad_*`` sizes override the buckets (tests use them to show that padding
    never changes a result); they must be at least the real sizes.
    """
    if len(scenes) != len(trajectories):
        raise ValueError(f"{len(scenes)} scenes but {len(trajectories)} trajectories")
    if not scenes:
        raise ValueError("cannot pack an empty batch")
    trajs = [np.asarray(t, dtype=np.float64).reshape(-1, 3) for t in trajectories]
    if any(t.shape[0] == 0 for t in trajs):
        raise ValueError("a trajectory must hold at least one state")
    real_b = len(scenes)
    real_t = max(t.shape[0] for t in trajs)
    real_n = max(s.verts.shape[0] for s in scenes)
    real_m = max(s.obstacles.shape[0] for s in scenes)
    b = _pad_size(pad_batch, real_b, bucket_batch, "pad_batch")
    t = _pad_size(pad_states, real_t, lambda n: bucket_pow2(n, 16), "pad_states")
    n = _pad_size(pad_verts, real_n, lambda k: bucket_size(k, 4), "pad_verts")
    m = _pad_size(pad_obstacles, real_m, bucket_size, "pad_obstacles")

    states = np.zeros((b, t, 3))
    state_mask = np.zeros((b, t), bool)
    verts = np.zeros((b, n, 2))
    vert_mask = np.zeros((b, n), bool)
    obstacles = np.zeros((b, m, RECT_FIELDS))
    obstacle_mask = np.zeros((b, m), bool)
    workspace = np.tile(np.array([0.0, 1.0, 0.0, 1.0]), (b, 1))
    limits = np.ones((b, 2))
    traj_mask = np.zeros(b, bool)
    # Filler rows copy the first real case so that they compute something harmless.
    for i in range(b):
        src = i if i < real_b else 0
        sc, tr = scenes[src], trajs[src]
        states[i, : tr.shape[0]] = tr
        state_mask[i, : tr.shape[0]] = True
        verts[i, : sc.verts.shape[0]] = sc.verts
        vert_mask[i, : sc.verts.shape[0]] = True
        obstacles[i, : sc.obstacles.shape[0]] = sc.obstacles
        obstacle_mask[i, : sc.obstacles.shape[0]] = True
        workspace[i] = sc.workspace
        limits[i] = sc.limits
        traj_mask[i] = i < real_b
    as_float = lambda a: jax.numpy.asarray(a, dtype=dtype)  # noqa: E731
    return VerifyBatch(
        states=as_float(states),
        state_mask=jax.numpy.asarray(state_mask),
        verts=as_float(verts),
        vert_mask=jax.numpy.asarray(vert_mask),
        obstacles=as_float(obstacles),
        obstacle_mask=jax.numpy.asarray(obstacle_mask),
        workspace=as_float(workspace),
        limits=as_float(limits),
        traj_mask=jax.numpy.asarray(traj_mask),
    )


def _pad_size(explicit: int | None, real: int, bucket, name: str) -> int:
    if explicit is None:
        return bucket(real)
    if explicit < real:
        raise ValueError(f"{name}={explicit} is smaller than the real size {real}")
    return int(explicit)
