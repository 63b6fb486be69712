"""``narrowpass demos out=DIR``: expert demonstrations and evaluation sets (narrowpass.data.demos)."""

from __future__ import annotations

from collections.abc import Sequence

from narrowpass.compose import compose_command
from narrowpass.data.demos import build_demos


def cmd_demos(overrides: Sequence[str]) -> None:
    """Expert demonstrations and evaluation sets: out=DIR [n_train= n_eval_id= n_eval_ood= jobs=]."""
    cfg = compose_command("demos_cmd", overrides)
    manifest = build_demos(cfg)
    counts = manifest["counts"]
    rej = manifest["rejection"]
    print(f"wrote {counts['train']} demonstrations, {counts['eval_id']} ID and "
          f"{counts['eval_ood']} OOD evaluation scenes to {cfg.out} (every scene certified)")
    for name, stats in rej.items():
        if not stats["layouts_tried"]:  # a set of 0 scenes (e.g. n_train=0): nothing was drawn
            continue
        print(f"  {name}: {stats['scenes']} kept of {stats['layouts_tried']} layouts tried "
              f"(rejection rate {stats['rejection_rate']:.1%})")
        for reason, rate in sorted(stats["rejection_rate_by_reason"].items()):
            print(f"    rejected {rate:.1%}: {reason}")
