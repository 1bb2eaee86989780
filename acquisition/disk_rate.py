"""The plain sequential write rate of a directory's filesystem: the ceiling any recorder meets.

A recorder can only be judged against the disk it writes to (machines of one kind here write
400 MB/s to 1.1 GB/s), so both the recorder test and ``bench/recorder.py`` first measure this
ceiling in the same place and the same run: a bare ``os.write`` loop over a reused pool of
preallocated buffers, then ``fsync``, so the page cache cannot flatter the figure.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

POOL_BUFFERS = 128
BUFFER_BYTES = 1 << 20  # 1 MiB, the recorder's default buffer of 2**18 sc16 samples


def plain_write_seconds(path: str | os.PathLike[str], n_bytes: int) -> float:
    """Seconds to write ``n_bytes`` to ``path`` from a reused buffer pool, ``fsync`` included.

    The file is deleted afterwards. ``n_bytes`` must be positive.
    """
    if not isinstance(n_bytes, int) or n_bytes <= 0:
        raise ValueError(f"n_bytes must be a positive int (got {n_bytes!r})")
    pool = np.arange(POOL_BUFFERS * BUFFER_BYTES // 4, dtype="<u4").reshape(POOL_BUFFERS, -1)
    views = [memoryview(pool[i].view(np.uint8)) for i in range(POOL_BUFFERS)]
    path = Path(path)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    try:
        t0 = time.perf_counter()
        remaining, i = n_bytes, 0
        while remaining:
            view = views[i % POOL_BUFFERS][: min(remaining, BUFFER_BYTES)]
            remaining -= len(view)
            while len(view):
                view = view[os.write(fd, view) :]
            i += 1
        os.fsync(fd)
        return time.perf_counter() - t0
    finally:
        os.close(fd)
        path.unlink(missing_ok=True)


def write_rate_bytes_per_s(directory: str | os.PathLike[str], n_bytes: int = 1 << 31) -> float:
    """Sustained plain write rate (bytes/s) of ``directory``'s filesystem over ``n_bytes``."""
    return n_bytes / plain_write_seconds(Path(directory) / ".mmsense-write-rate.bin", n_bytes)
