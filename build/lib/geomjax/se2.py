"""Host-side SE(2) helpers, written once: angle wrap, pose interpolation, C3 substeps.

The JAX kernels keep their own unrolled arithmetic (measured 13-16x faster than a pose
type); everything on the host (densifier, planners, policies, GUI, generator) uses these,
so "the shorter way round" and "the verifier's substeps" mean one thing everywhere.
Poses are (x, y, phi) rows; headings need not be wrapped (every difference is).
"""

from __future__ import annotations

import math

import numpy as np

TWO_PI = 2.0 * math.pi


def wrap(angle):
    """Angles mapped to [-pi, pi): the verifier's formula (floats in, floats out; arrays too)."""
    if isinstance(angle, float | int):
        return (float(angle) + math.pi) % TWO_PI - math.pi
    return np.mod(np.asarray(angle, dtype=np.float64) + math.pi, TWO_PI) - math.pi


def steps_between(a, b, lin: float, ang: float) -> int:
    """Fewest equal steps from pose a to b with every step within (lin, ang); at least 1."""
    dphi = abs(wrap(float(b[2]) - float(a[2])))
    dist = math.hypot(float(b[0]) - float(a[0]), float(b[1]) - float(a[1]))
    return max(1, math.ceil(max(dist / lin, dphi / ang) - 1e-12))


def interpolate(a, b, lin: float, ang: float) -> np.ndarray:
    """Dense states a .. b (both exactly as given), evenly spaced, each step within (lin, ang).

    Linear in x, y; the heading turns by wrap(b - a), the shorter way, as the verifier's
    substeps move. Intermediate headings are a's plus a fraction of that turn (unwrapped).
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    n = steps_between(a, b, lin, ang)
    eta = np.linspace(0.0, 1.0, n + 1)[:, None]
    out = a + eta * np.array([b[0] - a[0], b[1] - a[1], wrap(float(b[2] - a[2]))])
    out[0], out[-1] = a, b
    return out


def interpolate_path(poses, lin: float, ang: float) -> np.ndarray:
    """:func:`interpolate` over consecutive poses, concatenated (junctions not repeated)."""
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    if len(poses) == 1:
        return poses.copy()
    pieces = [poses[:1]]
    for a, b in zip(poses[:-1], poses[1:], strict=True):
        pieces.append(interpolate(a, b, lin, ang)[1:])
    return np.vstack(pieces)


def substeps(states, count: int) -> np.ndarray:
    """The verifier's C3 substep poses ((T-1) * count, 3): eta = s/(count+1), s = 1..count."""
    states = np.asarray(states, dtype=np.float64).reshape(-1, 3)
    if count == 0 or len(states) < 2:
        return np.zeros((0, 3))
    prev, nxt = states[:-1], states[1:]
    eta = (np.arange(1, count + 1) / (count + 1))[None, :, None]
    delta = np.stack([nxt[:, 0] - prev[:, 0], nxt[:, 1] - prev[:, 1],
                      wrap(nxt[:, 2] - prev[:, 2])], axis=-1)[:, None, :]
    return (prev[:, None, :] + eta * delta).reshape(-1, 3)


def footprint(pose, verts: np.ndarray) -> np.ndarray:
    """World vertices (N, 2) of the body-frame polygon ``verts`` at ``pose`` = (x, y, phi)."""
    x, y, phi = (float(v) for v in pose)
    c, s = math.cos(phi), math.sin(phi)
    return np.asarray(verts, dtype=np.float64) @ np.array([[c, s], [-s, c]]) + np.array([x, y])
