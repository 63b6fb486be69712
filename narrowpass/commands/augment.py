"""``narrowpass augment data=train.jsonl out=DIR``: mirrored copies of certified demonstrations
(:mod:`narrowpass.data.augment`), each verified, beside the originals."""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path


def cmd_augment(overrides: Sequence[str]) -> dict:
    """Mirror demonstrations: data=train.jsonl out=DIR [transforms=[y,x,xy]] [canonical=true [canonical_x=exact] [canonical_turns=split]] [limit=N]."""
    from omegaconf import OmegaConf

    from narrowpass.compose import compose_command
    from narrowpass.data.augment import augment_file

    cfg = compose_command("augment_cmd", overrides)
    progress = sys.stderr.isatty() if str(cfg.progress) == "auto" else bool(cfg.progress)
    transforms = [str(t) for t in cfg.transforms]
    manifest = augment_file(Path(str(cfg.data)), Path(str(cfg.out)), transforms,
                            densify=OmegaConf.to_container(cfg.densify, resolve=True),
                            limit=None if cfg.limit is None else int(cfg.limit), progress=progress,
                            canonical=bool(cfg.canonical), canonical_x=str(cfg.canonical_x),
                            canonical_turns=str(cfg.canonical_turns))
    print(f"augment: {manifest['demonstrations']} demonstrations + {manifest['mirrors_kept']} mirrors "
          f"({', '.join(transforms)}) -> {Path(str(cfg.out)) / 'train.jsonl'}; rejected "
          f"{manifest['mirrors_rejected'] or 'none'}"
          + (f"; canonical openings {manifest['canonical_openings']}" if cfg.canonical else ""))
    return manifest
