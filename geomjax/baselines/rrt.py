"""OMPL RRT-Connect on SE(2) (``rrtconnect``), a whole-scene sampling-based baseline.

Approach:

* State space: ``SE2StateSpace`` with the workspace as position bounds, yaw in [-pi, pi).
* State validity: OMPL asks one state at a time, so a kernel call per state (milliseconds
  of dispatch) would dominate; the callback runs :func:`~geomjax.baselines.common.poses_valid`,
  an exact NumPy polygon/rectangle test with the verifier's meaning (C1, exact C2), on the
  scene with obstacles grown and the workspace shrunk by ``clearance``.
* Motion validity: a custom OMPL ``MotionValidator`` interpolates the motion exactly as the
  returned path will be interpolated (steps at ``step_fraction`` of the C4 limits) and
  tests every dense state and every C3 substep of the verifier with the same NumPy check,
  vectorised over the motion. OMPL's own discrete motion check (states at a resolution
  along the motion) would test other poses than the verifier does; this one tests the
  same poses, so a path OMPL accepts is one the verifier accepts.
* After ``solve`` the path is simplified (``PathSimplifier``; its shortcuts go through the
  same motion validator), interpolated to the step limit, and verified once on the true
  scene with the verifier's kernels before ``ok`` is set.

OMPL seeding is process-global: each plan re-seeds (``ou.RNG.setSeed``) before creating
any OMPL object, which makes a plan deterministic given its seed as long as it finishes
within the budget (OMPL logs a warning on re-seeding; the log level is lowered around it).
Every OMPL object is deleted and garbage-collected after a plan, so OMPL does not report
"leaked instances" at exit.
"""

from __future__ import annotations

import gc
import time
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from geomjax.baselines.common import (
    INVALID_GOAL,
    INVALID_START,
    NO_PATH,
    NOT_VERIFIED,
    TIMEOUT,
    PlannerConfigError,
    PlanResult,
    config_from_mapping,
    motion_poses,
    planning_arrays,
    poses_valid,
    step_limits,
    straight_fallback,
    true_checker,
)
from geomjax.config import check_fields, setting
from geomjax.kernels import KernelConfig
from geomjax.scene import Scene
from geomjax.se2 import interpolate
from geomjax.se2 import interpolate_path as densify_path


class OMPLUnavailableError(ImportError):
    """The ``ompl`` wheel is not installed; the rrtconnect baseline cannot run."""


def _import_ompl():
    try:
        from ompl import base as ob
        from ompl import geometric as og
        from ompl import util as ou
    except ImportError as err:
        raise OMPLUnavailableError(
            "rrtconnect needs OMPL's Python wheel: pip install ompl==2.0.1 "
            f"(the 'planners' extra) ({err})") from None
    return ob, og, ou


def ompl_available() -> bool:
    """True when the OMPL Python bindings import."""
    try:
        _import_ompl()
    except OMPLUnavailableError:
        return False
    return True


@dataclass(frozen=True)
class RRTConfig:
    """OMPL RRT-Connect on SE(2) (geomjax/baselines/rrt.py), ``baselines=rrtconnect``; needs the
    ompl wheel (pip install ompl==2.0.1, the 'planners' extra), else the baseline is skipped."""

    name: str = setting("rrtconnect", "planner id (geomjax.baselines.make_planner)")
    seed: int = setting(0,
                        "default seed for OMPL's process-global RNG (plan(scene, seed=...) "
                        "overrides it)")
    time_budget_s: float = setting(20.0,
                                   "wall-clock budget for solve (s); simplification runs after it")
    range: float = setting(0.0,
                           "RRT-Connect extension length (SE(2) distance); 0 = OMPL's default (0.2"
                           " x space extent)")
    simplify: str = setting("max",
                            "path simplification: max (until no change; deterministic), timed "
                            "(rest of budget), none")
    step_fraction: float = setting(0.98,
                                   "motions are interpolated at this fraction of the C4 step "
                                   "limits")
    clearance: float = setting(1e-4,
                               "planning margin (m) around obstacles and inside the workspace "
                               "(float32 safety)")
    fallback: str = setting("straight",
                            "when not ok: straight = a straight line start -> goal; none = no "
                            "states")

    def __post_init__(self) -> None:
        check_fields(self, "baselines", [(ok, name, None) for name, ok in {
            "time_budget_s": self.time_budget_s > 0,
            "range": self.range >= 0,
            "simplify": self.simplify in ("max", "timed", "none"),
            "step_fraction": 0 < self.step_fraction <= 1,
            "clearance": self.clearance >= 0,
            "fallback": self.fallback in ("straight", "none"),
        }.items()], PlannerConfigError)


def _ompl_seed(seed: int) -> int:
    """A positive 32-bit OMPL seed from any integer seed (OMPL rejects 0)."""
    return int(np.random.SeedSequence(int(seed) & 0xFFFFFFFFFFFFFFFF).generate_state(1)[0]) | 1


class RRTConnectPlanner:
    """OMPL RRT-Connect; ``plan(scene, seed)`` -> :class:`PlanResult`.

    Raises :class:`OMPLUnavailableError` (an ImportError) at construction when the OMPL
    wheel is missing, so a harness can skip the baseline.
    """

    def __init__(self, cfg: Mapping | None = None, kernel_cfg: KernelConfig | None = None):
        self._ob, self._og, self._ou = _import_ompl()
        self.cfg = config_from_mapping(RRTConfig, cfg)
        self.kernel_cfg = kernel_cfg or KernelConfig()

    def warmup(self, scene: Scene) -> float:
        """Compile the final-verification kernels; returns the seconds spent."""
        t0 = time.perf_counter()
        true_checker(scene, self.kernel_cfg).warmup()
        return time.perf_counter() - t0

    def plan(self, scene: Scene, seed: int | None = None) -> PlanResult:
        """One RRT-Connect query start -> goal within the time budget."""
        c = self.cfg
        seed = c.seed if seed is None else int(seed)
        warm = self.warmup(scene)
        t0 = time.perf_counter()
        lin, ang = step_limits(scene, c.step_fraction)
        arrays = planning_arrays(scene, c.clearance)
        exact = true_checker(scene, self.kernel_cfg)
        start = np.asarray(scene.start, dtype=np.float64)
        goal = np.asarray(scene.goal, dtype=np.float64)
        info: dict = {"warmup_s": warm, "clearance": c.clearance}
        ends_ok = poses_valid(np.stack([start, goal]), exact.arrays)
        if not ends_ok[0] or not ends_ok[1]:
            reason = INVALID_START if not ends_ok[0] else INVALID_GOAL
            return PlanResult(False, None, time.perf_counter() - t0, reason, info)
        if not poses_valid(np.stack([start, goal]), arrays).all():
            # A pose within ``clearance`` of a wall: plan on the true scene instead.
            arrays = planning_arrays(scene, 0.0)
            info["clearance"] = 0.0

        waypoints, counts, reason = self._solve(scene, arrays, start, goal, seed, lin, ang,
                                                t0 + c.time_budget_s)
        info.update(counts)
        if waypoints is None:
            fallback = straight_fallback(None, scene, lin, ang) if c.fallback == "straight" else None
            return PlanResult(False, fallback, time.perf_counter() - t0, reason, info)
        info["waypoints"] = len(waypoints)
        dense = densify_path(waypoints, lin, ang)
        if exact.path_valid(dense):
            return PlanResult(True, dense, time.perf_counter() - t0, None, info)
        return PlanResult(False, dense, time.perf_counter() - t0, NOT_VERIFIED, info)

    # ------------------------------------------------------------------------------------

    def _solve(self, scene, arrays, start, goal, seed, lin, ang, deadline):
        """(waypoints (K, 3) or None, counters, reason) of one OMPL query."""
        ob, og, ou = self._ob, self._og, self._ou
        c = self.cfg
        substeps = self.kernel_cfg.substeps
        counts = {"state_checks": 0, "motion_checks": 0}

        level = ou.getLogLevel()
        ou.setLogLevel(ou.LogLevel.LOG_NONE)  # re-seeding logs an error we do not need
        try:
            ou.RNG.setSeed(_ompl_seed(seed))
        finally:
            ou.setLogLevel(level)
        ou.setLogLevel(ou.LogLevel.LOG_WARN)

        space = ob.SE2StateSpace()
        bounds = ob.RealVectorBounds(2)
        ws = scene.workspace
        bounds.setLow(0, ws.x[0])
        bounds.setHigh(0, ws.x[1])
        bounds.setLow(1, ws.y[0])
        bounds.setHigh(1, ws.y[1])
        space.setBounds(bounds)
        si = ob.SpaceInformation(space)

        def state_valid(state) -> bool:
            counts["state_checks"] += 1
            pose = np.array([state.getX(), state.getY(), state.getYaw()])
            return bool(poses_valid(pose, arrays)[0])

        class Motion(ob.MotionValidator):
            """The verifier's motion: interpolated at the step limit plus C3 substeps."""

            def checkMotion(self, a, b) -> bool:  # noqa: N802 (OMPL's name)
                counts["motion_checks"] += 1
                line = interpolate((a.getX(), a.getY(), a.getYaw()),
                                   (b.getX(), b.getY(), b.getYaw()), lin, ang)
                return bool(poses_valid(motion_poses(line, substeps), arrays).all())

        si.setStateValidityChecker(state_valid)
        motion = Motion(si)
        si.setMotionValidator(motion)
        si.setup()
        pdef = ob.ProblemDefinition(si)
        s, g = space.allocState(), space.allocState()
        for state, pose in ((s, start), (g, goal)):
            state.setX(float(pose[0]))
            state.setY(float(pose[1]))
            state.setYaw(float(pose[2]))
        pdef.setStartAndGoalStates(s, g)
        planner = og.RRTConnect(si)
        if c.range > 0:
            planner.setRange(c.range)
        planner.setProblemDefinition(pdef)
        planner.setup()
        simplifier = path = None
        try:
            remaining = deadline - time.perf_counter()
            if remaining <= 0:
                return None, counts, TIMEOUT
            planner.solve(remaining)
            if not pdef.hasExactSolution():
                reason = TIMEOUT if time.perf_counter() >= deadline - 1e-3 else NO_PATH
                return None, counts, reason
            path = pdef.getSolutionPath()
            counts["raw_waypoints"] = int(path.getStateCount())
            simplifier = og.PathSimplifier(si)
            if c.simplify == "max":
                simplifier.simplifyMax(path)
            elif c.simplify == "timed":
                simplifier.simplify(path, max(0.0, deadline - time.perf_counter()))
            poses = np.array([[st.getX(), st.getY(), st.getYaw()] for st in path.getStates()])
            poses[0], poses[-1] = start, goal  # exact endpoints (OMPL may copy with rounding)
            return poses, counts, None
        finally:
            # Owners before what they hold: the validator outlives the SpaceInformation.
            del path, simplifier, planner, pdef, s, g, si, motion, space, bounds
            gc.collect()
            ou.setLogLevel(level)


