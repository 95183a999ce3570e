"""Two identical runs write recordings of the same content but not the same bytes: Rerun
stamps every chunk and row with a time-based id (TUID), the recording with its start time,
and orders the chunks' metadata as a hash map does (README, "Recordings"). What a person sees
(entities, timelines, values) is equal, which is what this checks."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from rerun.chunk import RrdReader

from l2g.tracking.recording import record_predictions, record_scalars

STAMPS = ("rerun.controls.RowId",)  # the time-based row ids; the start time is a property


def content(path: Path) -> list[tuple[str, dict]]:
    """Every chunk's entity and columns but its row ids; the recording's properties (its
    start time) left out."""
    chunks = []
    for chunk in RrdReader(path).store().stream():
        entity = str(chunk.entity_path() if callable(chunk.entity_path) else chunk.entity_path)
        if entity == "/__properties":
            continue
        batch = chunk.to_record_batch()
        columns = {n: batch.column(n).to_pylist() for n in batch.schema.names if n not in STAMPS}
        chunks.append((entity, columns))
    return sorted(chunks, key=repr)


def test_identical_runs_record_the_same_content_in_other_bytes(tmp_path: Path) -> None:
    history = [{"step": 1, "loss": 2.0, "sigma": 0.5}, {"step": 2, "loss": 1.5, "sigma": 0.4}]
    rng = np.random.default_rng(0)
    view = {
        "name": "box-0/view_0",
        "points": rng.random((50, 3)),
        "centres": rng.random((4, 3)),
        "quaternions_wxyz": np.tile([1.0, 0, 0, 0], (4, 1)),
        "widths": np.full(4, 0.04),
        "scores": np.array([0.9, 0.7, 0.5, 0.2]),
        "sim_outcome": np.array([0, 1, 2, 0]),
    }
    for name, write in (
        ("train", lambda p: record_scalars(p, history)),
        ("eval", lambda p: record_predictions(p, [view])),
    ):
        a, b = tmp_path / f"{name}-a.rrd", tmp_path / f"{name}-b.rrd"
        write(a)
        write(b)
        assert a.read_bytes() != b.read_bytes()  # the stamps: why the README says so
        assert content(a) == content(b) and content(a)
