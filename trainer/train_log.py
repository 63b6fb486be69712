"""Training metrics to a CSV file and TensorBoard, generic for SFT and GRPO.

``TrainLog(out).log(step, {"loss": ..., "lr": ...})`` appends a CSV row (a fixed
``columns`` list) and writes the same scalars as TensorBoard events under ``out/tb``. On resume the CSV
keeps the rows up to the resumed step and drops later ones (a killed run may have logged
steps that the resumed run repeats). The trainers open it through
:meth:`trainer.engine.TrainingEngine.open_log` (main process only).
"""

from __future__ import annotations

import csv
from collections.abc import Mapping, Sequence
from pathlib import Path


class TrainLog:
    def __init__(self, out: Path, columns: Sequence[str], *, resume_step: int | None = None,
                 tensorboard: bool = True, csv_name: str = "log.csv") -> None:
        self.path = Path(out) / csv_name
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.columns = ["step", *[c for c in columns if c != "step"]]
        rows: list[dict] = []
        if resume_step is not None and self.path.is_file():
            with self.path.open(newline="") as handle:
                rows = [r for r in csv.DictReader(handle) if int(r["step"]) <= resume_step]
        with self.path.open("w", newline="") as handle:
            writer = csv.DictWriter(handle, self.columns, extrasaction="ignore")
            writer.writeheader()
            writer.writerows(rows)
        self._tb = None
        if tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter

                self._tb = SummaryWriter(str(Path(out) / "tb"), purge_step=resume_step + 1
                                         if resume_step is not None else None)
            except ImportError:  # tensorboard not installed: CSV only
                self._tb = None

    def log(self, step: int, values: Mapping[str, float], prefix: str = "train/") -> None:
        row = {"step": step, **{k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in values.items()}}
        with self.path.open("a", newline="") as handle:
            csv.DictWriter(handle, self.columns, extrasaction="ignore").writerow(row)
        if self._tb is not None:
            for key, value in values.items():
                if isinstance(value, (int, float)):
                    self._tb.add_scalar(prefix + key, float(value), step)

    def scalars(self, step: int, values: Mapping[str, float], prefix: str) -> None:
        """TensorBoard only (e.g. per-epoch note statistics)."""
        if self._tb is not None:
            for key, value in values.items():
                self._tb.add_scalar(prefix + key, float(value), step)

    def close(self) -> None:
        if self._tb is not None:
            self._tb.flush()
            self._tb.close()
            self._tb = None
