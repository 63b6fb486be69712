"""``narrowpass demos out=DIR``: expert demonstrations and evaluation sets (geomjax.datasets)."""

from __future__ import annotations

from collections.abc import Sequence

from geomjax.compose import compose_command
from geomjax.datasets import build_demos


def cmd_demos(overrides: Sequence[str]) -> None:
    """Expert demonstrations and evaluation sets: out=DIR [n_train= n_eval_id= n_eval_ood= jobs=]."""
    cfg = compose_command("demos_cmd", overrides)
    manifest = build_demos(cfg)
    counts = manifest["counts"]
    rej = manifest["rejection"]
    print(f"wrote {counts['train']} demonstrations ({rej['train']['solved']}/{rej['train']['drawn']} "
          f"ID scenes solved), {counts['eval_id']} ID and {counts['eval_ood']} OOD evaluation "
          f"scenes (expert solved {rej['eval_id']['solved']} and {rej['eval_ood']['solved']}) "
          f"to {cfg.out}")
