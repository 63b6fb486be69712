"""The app's own config groups, ``eval`` and ``record``: frozen dataclasses whose fields
hold each default and its help (:func:`geomjax.config.setting`).

A module below every other of :mod:`narrowpass` (it imports geomjax only), so that the
composer (:mod:`narrowpass.compose`) can store their defaults in Hydra's ConfigStore
without importing the harness or the GUI; :mod:`narrowpass.eval.harness` and
:mod:`narrowpass.gui.record` re-export them.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from geomjax.config import config_from_mapping, setting
from geomjax.errors import UsageError


@dataclass(frozen=True)
class EvalSettings:
    """Evaluation harness settings (narrowpass/eval/harness.py), the ``eval`` group."""

    batch_size: int = setting(8,
                              "scenes asked of the policy at once (the llm policy generates them "
                              "as one batch)")
    retries: int = setting(0,
                           "verifier-feedback retries: a failed answer is asked again with its "
                           "failure note (text policies)")
    save_states: bool = setting(False,
                                "also write the dense states of every scene into scenes.jsonl")
    figures: int = setting(3, "best and worst scenes drawn per policy (0: no figures)")
    limit: int | None = setting(None, "evaluate only the first N scenes of the file")
    tolerant_parse: bool = setting(False,
                                   "strip code fences / prose before parsing; never for reported "
                                   "Parse % (off)")
    label: str | None = setting(None,
                                "folder and table row name (default: the policy name; llm+adapter "
                                "for an adapter)")
    merge_adapter: bool = setting(True,
                                  "fold a LoRA adapter into the base weights before answering "
                                  "(inference only: same answers up to float rounding; measured "
                                  "15-20% faster greedy decoding on a 2-core CPU)")
    threads: int = setting(0,
                           "torch CPU threads of this process (0: every core); 1 when another "
                           "model process shares the machine (two that use every core run 10-20x "
                           "slower)")

    def __post_init__(self) -> None:
        if self.threads < 0:
            raise ValueError(f"eval.threads={self.threads}: must be >= 0 (0: every core)")
        if self.batch_size < 1:
            raise ValueError(f"eval.batch_size={self.batch_size}: must be >= 1")
        for name in ("retries", "figures"):
            if getattr(self, name) < 0:
                raise ValueError(f"eval.{name}={getattr(self, name)}: must be >= 0")
        if self.limit is not None and self.limit < 0:
            raise ValueError(f"eval.limit={self.limit}: must be >= 0 or null")

    @classmethod
    def from_cfg(cls, cfg: Mapping | None) -> EvalSettings:
        return config_from_mapping(cls, cfg, "eval", UsageError)


@dataclass(frozen=True)
class RecordConfig:
    """Keyboard recorder (`narrowpass record`): step sizes and saving rules, the ``record`` group."""

    step_lin: float = setting(0.05, "arrow keys: translation per key press (m)")
    step_ang: float = setting(0.0872665, "A/D: rotation per key press (rad, 5 degrees)")
    fine: float = setting(0.2, "shift + key multiplies the step by this, for fine positioning")
    exact_count: bool = setting(True,
                                "S saves only K x openings waypoints (the model's fixed output "
                                "length)")
    verify_on_save: bool = setting(True,
                                   "S densifies + verifies first and stores states and verdict in "
                                   "the record")
    demos_file: str = setting("demonstrations.jsonl",
                              "file in out= that every save appends one demonstration record to")
    every: int = setting(2, "footprint of the densified trajectory at every this-many states (V)")
    decimals: int = setting(6, "numbers in the CSV and JSONL are rounded to this many decimals")

    def __post_init__(self) -> None:
        for name in ("step_lin", "step_ang", "fine"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise UsageError(f"record.{name}={value}: must be a finite number > 0")
        if self.every < 1 or not 0 <= self.decimals <= 12:
            raise UsageError("record.every must be >= 1 and record.decimals in 0..12")
        if not self.demos_file or Path(self.demos_file).name != self.demos_file:
            raise UsageError(f"record.demos_file={self.demos_file!r}: a plain file name (it "
                             "is written inside out=)")

    @classmethod
    def from_cfg(cls, cfg: Mapping) -> RecordConfig:
        """From the Hydra ``record`` group; an unknown key is a mistake, not ignored."""
        return config_from_mapping(cls, cfg, "record", UsageError)
