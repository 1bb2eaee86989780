"""The captures processing reads: a run's intact captures and their SigMF metadata.

One reader for both pipelines. :func:`acquisition.integrity.intact_meta_paths` says which
captures are intact (metadata valid against sigmf's schema, size, sha512); their metadata is
then read as the JSON document it is (:func:`acquisition.recorder.read_metadata`, not
validated a second time) and the samples with numpy by :func:`read_samples`
(:func:`acquisition.recorder.read_capture`, again not validated: the plan's integrity check
did it once). Where a capture was taken
(location, direction, track, point, orientation pair) is in its first capture segment's
``mmsense:`` fields (ARCHITECTURE.md, "Run directory").
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from acquisition.integrity import META_EXT, intact_meta_paths
from acquisition.recorder import read_capture, read_metadata
from acquisition.run_dir import RunDirectory


@dataclass(frozen=True)
class CaptureMeta:
    """One intact capture's metadata: its global fields and its (single) capture segment."""

    capture_id: str
    meta_path: Path
    global_fields: Mapping[str, Any]
    segment: Mapping[str, Any]


def intact_captures(run_dir: RunDirectory) -> list[CaptureMeta]:
    """The run's intact captures (sha512 verified), sorted by capture id."""
    out = []
    for meta_path in intact_meta_paths(run_dir):
        cid = meta_path.name.removesuffix(META_EXT)
        meta = read_metadata(meta_path.parent, cid, validate=False)  # verified just now
        out.append(CaptureMeta(cid, meta_path, meta["global"], meta["captures"][0]))
    return out


def read_samples(
    directory: str | os.PathLike[str], capture_id: str
) -> tuple[np.ndarray, dict[str, Any]]:
    """(samples, metadata) of a capture that :func:`intact_captures` listed: its metadata was
    validated against the SigMF schema there, so it is read without a second validation
    (0.35 ms a capture saved)."""
    return read_capture(directory, capture_id, validate=False)
