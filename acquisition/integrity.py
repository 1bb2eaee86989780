"""Is every capture of a run what was recorded? intact, corrupt, truncated or missing.

One verdict per capture, from the files in ``captures/`` and the run's manifest:

==========  ===================================================================================
status      meaning
==========  ===================================================================================
intact      metadata valid, data file as long as the metadata says, ``core:sha512`` matches
            the data, and (when the manifest recorded one) the manifest's sha512 too
truncated   the data file is shorter than ``mmsense:samples`` x bytes per sample (a copy cut
            short, a disk that filled up behind the recorder's back)
corrupt     the data's sha512 differs (a flipped bit), the data is longer than declared, the
            metadata is not valid SigMF, or it declares sample losses
missing     no data file (deleted), or no metadata (a capture never completed: interrupted,
            or never measured)
==========  ===================================================================================

``process`` verifies before it reads (:func:`intact_meta_paths`, :func:`damaged_captures`);
``status`` shows the verdicts; ``resume`` sets the damaged captures' files aside
(:func:`set_aside`, into ``captures/damaged/``, never deleting or overwriting them) and measures
them again. Verification reads every data file once per process: verdicts are remembered by the
files' (inode, size, mtime, ctime), so a second look at unchanged files does not hash again,
and any change to a file (its ctime cannot be set back) is looked at afresh.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Iterable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from acquisition.recorder import verify_capture
from acquisition.run_dir import RunDirectory, fsync_directory

Status = Literal["intact", "corrupt", "truncated", "missing"]
INTACT: Status = "intact"
CORRUPT: Status = "corrupt"
TRUNCATED: Status = "truncated"
MISSING: Status = "missing"

META_EXT = ".sigmf-meta"
DATA_EXT = ".sigmf-data"
DAMAGED_DIR = "damaged"
_BYTES_PER_SAMPLE = {"ci16_le": 4, "cf32_le": 8}

_memo: dict[tuple[Any, ...], CaptureVerdict] = {}


@dataclass(frozen=True)
class CaptureVerdict:
    """One capture's status and, unless intact, why."""

    capture_id: str
    status: Status
    reason: str = ""
    recorded: bool = False  # the manifest has a capture record for it
    on_disk: bool = False  # some file of it (data, metadata or a partial) is in captures/

    @property
    def intact(self) -> bool:
        return self.status == INTACT

    @property
    def damaged(self) -> bool:
        """Was complete once (recorded, or its metadata was published) and is not intact now:
        evidence to set aside, not a partial file to discard."""
        return not self.intact and (self.recorded or self.status in (CORRUPT, TRUNCATED))

    def to_record(self) -> dict[str, Any]:
        return {"capture_id": self.capture_id, "status": self.status, "reason": self.reason}


def forget_verdicts() -> None:
    """Drop the verdicts this process remembers: the next look hashes every file again, as a
    new process would (benchmarks timing verification use it)."""
    _memo.clear()


def _stat_key(path: Path) -> tuple[int, int, int, int] | None:
    try:
        st = path.stat()
    except FileNotFoundError:
        return None
    return (st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns)


def check_capture(
    captures_dir: str | os.PathLike[str], capture_id: str, record: dict[str, Any] | None = None
) -> CaptureVerdict:
    """The verdict on one capture; ``record`` is its manifest capture record, if any."""
    return _check_in(Path(captures_dir).resolve(), capture_id, record)


def _check_in(d: Path, capture_id: str, record: dict[str, Any] | None) -> CaptureVerdict:
    """:func:`check_capture` in the resolved captures directory ``d`` (resolved once a run)."""
    data, meta = d / f"{capture_id}{DATA_EXT}", d / f"{capture_id}{META_EXT}"
    tmp = meta.with_name(meta.name + ".tmp")
    recorded_sha = record.get("sha512") if record else None
    key = (str(d), capture_id, recorded_sha, record is not None)
    key += (_stat_key(data), _stat_key(meta), _stat_key(tmp))
    if key in _memo:
        return _memo[key]
    verdict = _check(data, meta, tmp, capture_id, record, recorded_sha)
    _memo[key] = verdict
    return verdict


def _check(
    data: Path,
    meta: Path,
    tmp: Path,
    cid: str,
    record: dict[str, Any] | None,
    recorded_sha: Any,
) -> CaptureVerdict:
    recorded = record is not None
    on_disk = data.exists() or meta.exists() or tmp.exists()

    def verdict(status: Status, reason: str = "") -> CaptureVerdict:
        return CaptureVerdict(cid, status, reason, recorded=recorded, on_disk=on_disk)

    if not meta.is_file():
        if data.exists():
            return verdict(MISSING, f"{meta.name} missing: the capture never completed")
        if recorded:
            return verdict(MISSING, f"{data.name} and {meta.name} are gone")
        return verdict(MISSING, "not measured")
    if not data.is_file():
        return verdict(MISSING, f"{data.name} is gone (its metadata is still there)")
    try:
        g = json.loads(meta.read_text(encoding="utf-8"))["global"]
        samples, datatype = g["mmsense:samples"], g["core:datatype"]
        expected = samples * _BYTES_PER_SAMPLE[datatype]
    except (ValueError, KeyError, TypeError, UnicodeDecodeError) as exc:
        return verdict(CORRUPT, f"{meta.name} is not the metadata the recorder writes ({exc!r})")
    size = data.stat().st_size
    if size < expected:
        return verdict(
            TRUNCATED, f"{data.name} holds {size} of {expected} bytes ({samples} samples)"
        )
    if size > expected:
        return verdict(
            CORRUPT, f"{data.name} holds {size} bytes, more than the {expected} declared"
        )
    check = verify_capture(data.parent, cid)
    if not check:
        return verdict(CORRUPT, check.reason)
    if recorded_sha is not None and g.get("core:sha512") != recorded_sha:
        return verdict(CORRUPT, f"{meta.name}'s sha512 is not the one the manifest recorded")
    return verdict(INTACT)


@dataclass
class IntegrityReport:
    """Verdicts on every capture of a run that was planned, recorded or is on disk."""

    verdicts: dict[str, CaptureVerdict]

    def with_status(self, *statuses: Status) -> list[CaptureVerdict]:
        return [v for v in self.verdicts.values() if v.status in statuses]

    @property
    def intact(self) -> list[str]:
        return [c for c, v in self.verdicts.items() if v.intact]

    @property
    def damaged(self) -> list[CaptureVerdict]:
        """Captures that were complete once and are not intact now."""
        return [v for v in self.verdicts.values() if v.damaged]

    def counts(self) -> dict[str, int]:
        out = {s: 0 for s in (INTACT, CORRUPT, TRUNCATED, MISSING)}
        for v in self.verdicts.values():
            out[v.status] += 1
        return out


def verify_run(run_dir: RunDirectory, planned: Sequence[str] = ()) -> IntegrityReport:
    """Verdicts on the ``planned`` captures, those the manifest recorded and those on disk.

    Captures are checked on a thread per core: hashlib's SHA-512 releases the GIL while it
    hashes, which is most of a check (1.7 of 2.6 ms for a 0.5 MB capture), so the hashing
    of a run's files runs on every core."""
    recorded = run_dir.manifest.read().completed_captures()
    ids = list(dict.fromkeys([*planned, *recorded, *_ids_on_disk(run_dir.captures)]))

    captures = run_dir.captures.resolve()

    def check(c: str) -> CaptureVerdict:
        return _check_in(captures, c, recorded.get(c))

    threads = min(os.cpu_count() or 1, len(ids))
    if threads <= 1:
        return IntegrityReport({c: check(c) for c in ids})
    with ThreadPoolExecutor(threads, thread_name_prefix="mmsense-verify") as pool:
        return IntegrityReport(dict(zip(ids, pool.map(check, ids), strict=True)))


def _ids_on_disk(captures_dir: Path) -> list[str]:
    """Capture ids with some file in ``captures_dir``, in file-name order (names compared as
    strings: a sort of 12 000 ``Path`` objects alone took 0.6 s)."""
    if not captures_dir.is_dir():
        return []
    ids = []
    with os.scandir(captures_dir) as entries:
        names = sorted(  # what the glob "*.sigmf-*" lists (no hidden files)
            e.name
            for e in entries
            if not e.name.startswith(".") and ".sigmf-" in e.name and e.is_file()
        )
    for name in names:
        for ext in (META_EXT + ".tmp", META_EXT, DATA_EXT):
            if name.endswith(ext):
                ids.append(name[: -len(ext)])
                break
    return ids


def intact_meta_paths(run_path: str | os.PathLike[str] | RunDirectory) -> list[Path]:
    """The metadata files of the run's intact captures, sorted: what processing may read."""
    run_dir = run_path if isinstance(run_path, RunDirectory) else RunDirectory(run_path)
    report = verify_run(run_dir)
    return sorted(run_dir.captures / f"{c}{META_EXT}" for c in report.intact)


def damaged_captures(run_path: str | os.PathLike[str] | RunDirectory) -> list[dict[str, Any]]:
    """Captures the manifest recorded (or whose files are there) that are not intact, with
    status and reason: what processing left out, for ``metrics.json``."""
    run_dir = run_path if isinstance(run_path, RunDirectory) else RunDirectory(run_path)
    return [v.to_record() for v in verify_run(run_dir).damaged]


def set_aside(run_dir: RunDirectory, capture_id: str) -> list[Path]:
    """Move every file of ``capture_id`` into ``captures/damaged/<UTC time>-<id>/`` (renames
    on one filesystem, durable); returns the new paths. Nothing is deleted or overwritten."""
    d = run_dir.captures
    files = [
        p
        for p in (
            d / f"{capture_id}{DATA_EXT}",
            d / f"{capture_id}{META_EXT}",
            d / f"{capture_id}{META_EXT}.tmp",
        )
        if p.exists()
    ]
    if not files:
        return []
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    target = d / DAMAGED_DIR / f"{stamp}-{capture_id}"
    n = 1
    while target.exists():
        n += 1
        target = d / DAMAGED_DIR / f"{stamp}-{capture_id}.{n}"
    target.mkdir(parents=True)
    moved = []
    for p in files:
        new = target / p.name
        os.rename(p, new)
        moved.append(new)
    fsync_directory(target)
    fsync_directory(d)
    return moved


def capture_record_from_disk(captures_dir: str | os.PathLike[str], capture: Any) -> dict[str, Any]:
    """A complete manifest record for an intact capture whose line a crash prevented: what the
    executors write (sha512, samples, bytes, where and in which direction), read back from its
    metadata and the plan's step ``capture``."""
    d = Path(captures_dir)
    cid = capture.capture_id
    meta = json.loads((d / f"{cid}{META_EXT}").read_text(encoding="utf-8"))
    g, seg = meta["global"], meta["captures"][0]
    record: dict[str, Any] = {
        "capture_id": cid,
        "samples": int(g["mmsense:samples"]),
        "sha512": g["core:sha512"],
        "bytes": (d / f"{cid}{DATA_EXT}").stat().st_size,
    }
    for key in ("location_index", "direction_index", "track", "point_index", "orientation_index"):
        if hasattr(capture, key):
            record["location" if key == "location_index" else key] = getattr(capture, key)
    if "mmsense:frame_start_s" in seg:
        record["frame_start_s"] = seg["mmsense:frame_start_s"]
    return record


def describe(verdicts: Iterable[CaptureVerdict]) -> list[str]:
    """One line per capture: ``<id>: <status> (<reason>)``."""
    return [f"{v.capture_id}: {v.status} ({v.reason})" for v in verdicts]
