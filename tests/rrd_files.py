"""Reading a Rerun recording back with rerun's own loader (for the tests)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
from rerun.chunk import Chunk, RrdReader


def chunks(path: Path) -> dict[str, list[Chunk]]:
    """The recording's chunks by entity path."""
    found: dict[str, list[Chunk]] = {}
    for chunk in RrdReader(path).stream().to_chunks():
        found.setdefault(chunk.entity_path, []).append(chunk)
    return found


def times(entity: list[Chunk], component: str) -> np.ndarray:
    """Sorted ``sim_time`` (s) of the temporal rows holding ``component``."""
    seconds: list[float] = []
    for chunk in entity:
        batch = chunk.to_record_batch()
        if not chunk.is_static and component in batch.schema.names:
            present = batch.column(component).is_valid().to_numpy(zero_copy_only=False)
            ns = batch.column("sim_time").cast(pa.int64()).to_numpy()
            seconds += list(ns[present] / 1e9)
    return np.sort(seconds)
