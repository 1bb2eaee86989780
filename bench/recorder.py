"""Benchmark of the SigMF recorder's sustained write rate (prints; never asserts).

At 122.88 MS/s (bistatic SSB capture rate) and 245.76 MS/s, sc16 (4 bytes per sample), for a
few seconds of samples each, on the same filesystem in the same run:

1. ``plain``: a bare ``os.write`` loop over the same pool of preallocated 1 MiB buffers, then
   ``fsync`` -- the ceiling for this disk;
2. ``recorder``: :class:`acquisition.recorder.Recorder` with an unpaced counter-pattern source
   and ``backpressure=True`` (as fast as the host allows). ``write`` is the time until the last
   byte was written and fsynced; ``final`` adds the wait for the SHA-512 to catch up and the
   atomic metadata; the ratio compares ``write`` with the plain loop (target: within 10 %);
3. ``real-time``: the same source paced to the sample rate with a 50 ms FIFO and
   ``backpressure=False``, as with hardware: any drop is counted. MB/s and MS/s are over the
   receive time (they equal the sample rate when the recorder keeps up); how long after the
   last sample the data was fsynced and the SHA-512 done is printed beside.

Plain and recorder runs alternate ``--repeats`` times and the best of each is kept (the disk is
shared). Files are deleted after each run.

4. ``sha512``: SHA-512 over one core, timed in the hashing thread's own CPU time (so other load
   on the host does not count), beside the byte rate of each sample rate: where the hash is
   slower than the disk, the recorder finishes it after the last byte and says how long after
   in the metadata (``mmsense:sha512_after_write_s``), printed here for the fast run.
Run: ``python bench/recorder.py [--dir DIR] [--seconds S] [--repeats R]``
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from acquisition.disk_rate import plain_write_seconds
from acquisition.recorder import CounterPatternSource, Recorder

RATES_HZ = (122.88e6, 245.76e6)
BUFFER_SAMPLES = 1 << 18  # 1 MiB of sc16
N_BUFFERS = 128
SAMPLE_BYTES = 4


def recorder_run(directory: Path, rate_hz: float, n_samples: int, *, real_time: bool):
    """One recording; returns its result and the metadata's ``mmsense:sha512_after_write_s``."""
    source = CounterPatternSource(rate_hz, real_time=real_time)
    rec = Recorder(
        source,
        directory,
        buffer_samples=BUFFER_SAMPLES,
        n_buffers=N_BUFFERS,
        backpressure=not real_time,
    )
    try:
        result = rec.record("bench", n_samples, frequency_hz=28e9)
        lag = None
        if result.complete and result.meta_path is not None:
            meta = json.loads(result.meta_path.read_text())
            lag = meta["global"].get("mmsense:sha512_after_write_s")
        return result, lag
    finally:
        for p in directory.glob("bench.*"):
            p.unlink()


def sha512_one_core_bytes_per_s(n_bytes: int = 1 << 30, chunk: int = 8 << 20) -> float:
    """SHA-512 throughput of one core, in this thread's CPU time (best of 3)."""
    data = memoryview(os.urandom(chunk))
    best = math.inf
    for _ in range(3):
        digest = hashlib.sha512()
        t0 = time.thread_time()
        for _ in range(n_bytes // chunk):
            digest.update(data)
        best = min(best, time.thread_time() - t0)
    return (n_bytes // chunk) * chunk / best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dir", type=Path, default=None, help="filesystem to test (default: tmp)")
    parser.add_argument("--seconds", type=float, default=2.0, help="seconds of samples per run")
    parser.add_argument("--repeats", type=int, default=2, help="plain/recorder runs, best kept")
    args = parser.parse_args()
    directory = Path(tempfile.mkdtemp(prefix="mmsense-bench-", dir=args.dir))
    try:
        need = int(max(RATES_HZ) * args.seconds * SAMPLE_BYTES * 1.2)
        free = shutil.disk_usage(directory).free
        if free < need:
            print(
                f"not enough space in {directory}: need {need / 1e9:.1f} GB, have {free / 1e9:.1f}"
            )
            return
        print(f"{directory}: {args.seconds:g} s of sc16 per run, pool {N_BUFFERS} x 1 MiB")
        header = f"{'rate MS/s':>9} {'mode':<10} {'MB/s':>8} {'MS/s':>8} {'drops':>6} {'ratio':>6}"
        print(header)
        print("-" * len(header))
        for rate_hz in RATES_HZ:
            n = int(rate_hz * args.seconds)
            n_bytes = n * SAMPLE_BYTES
            # alternate the two, keep the best of each: the disk is shared and noisy
            t_plain, fast, fast_lag = math.inf, None, None
            for _ in range(args.repeats):
                t_plain = min(t_plain, plain_write_seconds(directory / "plain.bin", n_bytes))
                run, lag = recorder_run(directory, rate_hz, n, real_time=False)
                if fast is None or run.write_s < fast.write_s:
                    fast, fast_lag = run, lag
            mbps_plain = n_bytes / t_plain / 1e6
            print(f"{rate_hz / 1e6:9.2f} {'plain':<10} {mbps_plain:8.0f} {n / t_plain / 1e6:8.1f}")
            for label, seconds in (("write", fast.write_s), ("final", fast.elapsed_s)):
                mbps = n_bytes / seconds / 1e6
                ratio = f"{mbps / mbps_plain:6.2f}" if label == "write" else ""
                print(
                    f"{'':9} {'rec ' + label:<10} {mbps:8.0f} {n / seconds / 1e6:8.1f} "
                    f"{fast.counts.losses:6d} {ratio}"
                )
            lag_text = "not recorded" if fast_lag is None else f"{fast_lag:.2f} s"
            print(f"{'':9} {'sha512':<10} done {lag_text} after the last byte (metadata)")
            live, _ = recorder_run(directory, rate_hz, n, real_time=True)
            state = "" if live.complete else f"  incomplete: {live.reason}"
            print(  # rate over the receive time (the source paces it to rate_hz)
                f"{'':9} {'real-time':<10} {n_bytes / live.receive_s / 1e6:8.0f} "
                f"{n / live.receive_s / 1e6:8.1f} {live.counts.losses:6d}{state}"
                f"  (fsync done +{live.write_s - live.receive_s:.2f} s, "
                f"sha512 +{live.elapsed_s - live.receive_s:.2f} s)"
            )
        hash_rate = sha512_one_core_bytes_per_s()
        print(
            f"SHA-512 on one core: {hash_rate / 1e6:.0f} MB/s (thread CPU time); the streams need "
            + ", ".join(f"{r * SAMPLE_BYTES / 1e6:.0f} MB/s at {r / 1e6:g} MS/s" for r in RATES_HZ)
        )
    finally:
        shutil.rmtree(directory, ignore_errors=True)


if __name__ == "__main__":
    main()
