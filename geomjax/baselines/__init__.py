"""Classical planner baselines for the evaluation (docs/design.md#metrics).

``prm_subgoal`` (:mod:`geomjax.baselines.prm`): the paper's sub-goal-decomposed PRM.
``rrtconnect`` (:mod:`geomjax.baselines.rrt`): OMPL RRT-Connect on SE(2), optional (needs
the ``ompl`` wheel). Both return a :class:`PlanResult` whose dense states, when ``ok``,
pass the verifier (exact mode). The whole-scene A* baseline is the expert's search
(:mod:`geomjax.expert`), not here.
"""

from __future__ import annotations

from collections.abc import Mapping

from geomjax.baselines.common import PlannerConfigError, PlanResult
from geomjax.kernels import KernelConfig

PLANNERS = ("prm_subgoal", "rrtconnect")


def make_planner(name: str, cfg: Mapping | None = None, kernel_cfg: KernelConfig | None = None):
    """The planner called ``name`` (one of :data:`PLANNERS`).

    ``rrtconnect`` raises :class:`geomjax.baselines.rrt.OMPLUnavailableError` (an
    ImportError) when OMPL is not installed.
    """
    if name == "prm_subgoal":
        from geomjax.baselines.prm import PRMSubgoalPlanner

        return PRMSubgoalPlanner(cfg, kernel_cfg)
    if name == "rrtconnect":
        from geomjax.baselines.rrt import RRTConnectPlanner

        return RRTConnectPlanner(cfg, kernel_cfg)
    raise PlannerConfigError(f"unknown planner {name!r} (one of {', '.join(PLANNERS)})")


__all__ = ["PLANNERS", "PlanResult", "PlannerConfigError", "make_planner"]
