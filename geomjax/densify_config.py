"""The densifier's settings (the ``densify`` group) and the lattice's, in one light module.

:class:`LatticeFields` are the SE(2) lattice's options, written once: the lattice itself
(:class:`LatticeConfig`, what :class:`geomjax.lattice.SceneLattice` is built from) and the
densifier (:class:`DensifyConfig`, which adds segment planning) inherit them, so a user
types ``densify.xy_resolution=...`` as before. Kept apart from :mod:`geomjax.densify` and
:mod:`geomjax.lattice` (JAX kernels) so that composing a config never imports them.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields

from geomjax.config import check_fields, config_from_mapping, setting


@dataclass(frozen=True)
class LatticeFields:
    """The lattice's options (``densify.*``), shared by :class:`LatticeConfig` and
    :class:`DensifyConfig`."""

    xy_resolution: float = setting(0.1,
                                   "lattice cell size in x and y (m); capped at the C4 step limit")
    headings: int = setting(32,
                            "heading count (raised per scene if one heading step would exceed "
                            "max_step_ang)")
    max_cells: int = setting(2,
                             "primitive reach in cells per axis (moves also stay within "
                             "step_fraction * max_step_lin)")
    max_heading_steps: int = setting(1,
                                     "heading steps a primitive may turn (also within "
                                     "step_fraction * max_step_ang)")
    step_fraction: float = setting(0.98,
                                   "primitives and exact connections use at most this fraction of "
                                   "the C4 limits")
    rotation_weight: float = setting(0.3,
                                     "path cost per radian turned (m/rad), on top of the distance "
                                     "travelled")
    step_penalty: float = setting(0.02, "path cost per dense step (m): prefers fewer, longer steps")
    clearance: float = setting(1e-3,
                               "lattice poses and edges keep this distance from walls (m): float32"
                               " can never flip a verdict")
    connector_clearance: float = setting(0.0,
                                         "distance kept by steps to / from the exact waypoints and"
                                         " straight segments (m)")
    batch_edges: int = setting(4000,
                               "edges decided per kernel batch while searching (the node and the "
                               "best open ones)")
    lookahead_nodes: int = setting(160, "open nodes scanned for that batch")
    row_states: int = setting(128,
                              "states per kernel row (a fixed shape: one compile per batch size)")
    pad_verts: int = setting(12,
                             "pad polygons to at least this many vertices (fewer compiled shapes)")
    pad_obstacles: int = setting(8,
                                 "pad obstacle lists to at least this many rectangles (fewer "
                                 "compiled shapes)")
    dtype: str = setting("float32", "kernel precision, as the verifier's verifier.dtype")
    unreachable_penalty: float = setting(100.0,
                                         "heuristic added (m) for cells the 2-D free-space "
                                         "projection cannot reach")
    max_nodes: int = setting(6_000_000,
                             "lattice size limit: larger workspaces get coarser cells (up to one "
                             "C4 step), beyond that straight fallbacks")

    def check_lattice(self) -> None:
        checks = {
            "xy_resolution": self.xy_resolution > 0,
            "headings": self.headings >= 4,
            "max_cells": self.max_cells >= 1,
            "max_heading_steps": self.max_heading_steps >= 1,
            "step_fraction": 0 < self.step_fraction <= 1,
            "rotation_weight": self.rotation_weight >= 0,
            "step_penalty": self.step_penalty >= 0,
            "clearance": self.clearance >= 0,
            "connector_clearance": self.connector_clearance >= 0,
            "batch_edges": self.batch_edges >= 1,
            "lookahead_nodes": self.lookahead_nodes >= 1,
            "row_states": self.row_states >= 4 and self.row_states % 2 == 0,
            "pad_verts": self.pad_verts >= 3,
            "pad_obstacles": self.pad_obstacles >= 1,
            "dtype": self.dtype in ("float32", "float64"),
            "unreachable_penalty": self.unreachable_penalty >= 0,
            "max_nodes": self.max_nodes >= 1,
        }
        check_fields(self, "densify", [(ok, name, None) for name, ok in checks.items()])


@dataclass(frozen=True)
class LatticeConfig(LatticeFields):
    """Static lattice and checking options: the lattice fields of :class:`DensifyConfig`."""

    def __post_init__(self) -> None:
        self.check_lattice()


@dataclass(frozen=True)
class DensifyConfig(LatticeFields):
    """Densifier `densify=search` (docs/densifier.md): A* on an SE(2) lattice per segment of
    P = [start, w1..wn, goal], checked with the verifier's kernels. ``DensifyConfig()`` is
    ``densify=search``; ``densify=local`` (conf/densify/local.yaml, every command's default)
    is the local connector (:meth:`local`)."""

    # Segment planning
    window_margin: float = setting(1.5,
                                   "the search window is the segment's bounding box grown by this "
                                   "(m)")
    max_expansions: int = setting(5000,
                                  "A* expansion budget per segment; past it the segment falls back")
    heuristic_weight: float = setting(1.5,
                                      "weighted A* (1 = optimal on the lattice; larger = faster, "
                                      "less optimal)")
    straight_first: bool = setting(True,
                                   "use a segment's straight interpolation when it is free (no "
                                   "search)")
    straight_step_fraction: float = setting(0.95,
                                            "straight interpolation (and fallback) steps at this "
                                            "fraction of the C4 limits")
    cache_scenes: int = setting(8,
                                "scenes whose lattice is kept (LRU): the G completions of a prompt"
                                " share one")

    def __post_init__(self) -> None:
        self.check_lattice()
        if not self.window_margin >= 0:
            raise ValueError(f"densify.window_margin must be >= 0, got {self.window_margin!r}")
        if int(self.max_expansions) != self.max_expansions or self.max_expansions < 0:
            raise ValueError(f"densify.max_expansions must be an integer >= 0, got {self.max_expansions!r}")
        if not self.heuristic_weight >= 1.0:
            raise ValueError(f"densify.heuristic_weight must be >= 1, got {self.heuristic_weight!r}")
        if not 0 < self.straight_step_fraction <= 1:
            raise ValueError(f"densify.straight_step_fraction must be in (0, 1], got {self.straight_step_fraction!r}")
        if int(self.cache_scenes) != self.cache_scenes or self.cache_scenes < 1:
            raise ValueError(f"densify.cache_scenes must be an integer >= 1, got {self.cache_scenes!r}")

    @classmethod
    def local(cls) -> DensifyConfig:
        """``densify=local`` (conf/densify/local.yaml, the commands' default): the local
        connector. ``DensifyConfig()`` itself is ``densify=search``."""
        return cls(window_margin=0.05, max_expansions=25)

    @classmethod
    def from_cfg(cls, cfg: Mapping | None) -> DensifyConfig:
        """From a mapping (a Hydra ``densify`` group); unknown keys are an error naming them."""
        return config_from_mapping(cls, cfg, "densify")

    def lattice(self) -> LatticeConfig:
        """The lattice fields alone: what :class:`geomjax.lattice.SceneLattice` is built from."""
        return LatticeConfig(**{f.name: getattr(self, f.name) for f in fields(LatticeFields)})
