"""Scalars of a run: one JSON object per logged step in ``WORKDIR/metrics.jsonl``
(flushed at once) and TensorBoard event files in ``WORKDIR/tensorboard``.

A run resumed at step ``s`` first drops the JSONL records after ``s`` (written after
the checkpoint it resumes from, by the run that was killed; a torn last line is dropped
too) and asks TensorBoard to purge its events from ``s`` on, so a resumed run's logs
read like an uninterrupted run's.
"""

from __future__ import annotations

import json
import math
import os
import pathlib
from typing import Any

from tensorboardX import SummaryWriter

from jaxav import files

METRICS_FILE = "metrics.jsonl"
TENSORBOARD_DIR = "tensorboard"


def _json_value(x: Any) -> Any:
    """Floats as JSON allows them, in nested lists and dicts too: NaN and infinities
    become null."""
    if isinstance(x, dict):
        return {k: _json_value(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_value(v) for v in x]
    return None if isinstance(x, float) and not math.isfinite(x) else x


def to_json(record: dict[str, Any], indent: int | None = None) -> str:
    """Strict JSON of a record (one line unless ``indent``)."""
    return json.dumps({k: _json_value(v) for k, v in record.items()}, indent=indent)


def read_records(path: str | os.PathLike) -> list[dict[str, Any]]:
    """The parseable records of a JSONL file (a torn last line is skipped)."""
    records = []
    for line in pathlib.Path(path).read_text().splitlines():
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return records


class MetricsLog:
    """The scalar logs of a run in ``workdir``, resumed at ``start_step``."""

    def __init__(self, workdir: str | os.PathLike, start_step: int):
        workdir = pathlib.Path(workdir)
        self.path = workdir / METRICS_FILE
        if self.path.exists():
            kept = [r for r in read_records(self.path) if r.get("step", math.inf) <= start_step]
            files.atomic_write(self.path, "".join(to_json(r) + "\n" for r in kept).encode())
        self.file = self.path.open("a")
        self.writer = SummaryWriter(str(workdir / TENSORBOARD_DIR), purge_step=start_step if start_step else None)

    def write(self, step: int, scalars: dict[str, float], prefix: str = "train") -> None:
        """Logs ``scalars`` at ``step``: one JSONL record ``{"step", "split", **scalars}``
        and TensorBoard scalars ``prefix/name``."""
        self.file.write(to_json({"step": step, "split": prefix, **scalars}) + "\n")
        self.file.flush()
        for name, value in scalars.items():
            if isinstance(value, (int, float)) and math.isfinite(value):
                self.writer.add_scalar(f"{prefix}/{name}", value, step)
        self.writer.flush()

    def close(self) -> None:
        self.file.close()
        self.writer.close()
