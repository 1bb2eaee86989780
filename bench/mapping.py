"""A monostatic campaign end to end, every stage beside its floor, and how it scales (prints).

    .venv/bin/python bench/mapping.py [RUN_DIR] [--config CFG] [--workers N] [--out DIR]
                                      [--no-campaign] [--no-scale] [--quick]
    .venv/bin/python bench/mapping.py [RUN_DIR] [--config CFG] [--quick] --scheduler [ADDRESS]

``--quick``: the same stages at a small size (``configs/corridor_dry_run.yaml``, 11 x 21
captures, unless ``--config`` is given; smaller scale sizes, one synthetic location each).

1. Campaign (skipped with ``--no-campaign``). Without RUN_DIR, a dry run of ``--config``
   (default ``configs/corridor_paper.yaml``: 61 locations x 101 directions x 28 symbols, the
   paper's size, about 3 GB) into ``--out`` (a temporary directory by default, removed after),
   timed with the process's user/system CPU and minor page faults. Floors measured in the same
   run: drawing the receiver noise of every capture (2n float32 Gaussians per capture, as
   ``sims.world`` draws them) and writing the run's bytes with a plain write loop
   (``acquisition.disk_rate``). Then the run's captures are verified as ``process`` verifies
   them (``acquisition.integrity``, no verdict remembered), beside the SHA-512 of the run's
   bytes at this process's hash rate over all cores, and the run is processed with 1 worker
   and with N (each from no remembered verdict), beside the read + FFT floor: reading every
   capture file and the FFTs of its OFDM symbols (measured on every 10th capture and scaled
   to all).
2. Scale (skipped with ``--no-scale``): charts per location on synthetic captures (the model of
   ``bench/range_angle.py``, no disk) for 4 sizes of locations x directions, measured on two
   locations and scaled to all of them (the locations are independent); and one monostatic
   capture's receive time against the number of paths: the image method with more and more
   diffuse wall patches, and the ray-tracing backend when Sionna RT can run here.

3. Dask (only this, with ``--scheduler``): RUN_DIR (or a dry run of ``--config``) processed
   as ``run_campaign.py process`` does (:mod:`processing.cluster`, figures off): in this
   process, then on local clusters of 1 and 2 worker processes (or on the scheduler at
   ADDRESS), and 1, 2 and 4 copies of the run (hard links) in one call on the 2-worker (or
   given) cluster: how the wall time grows with the number of runs. Cluster start-up is timed
   apart.

Times are wall clock on whatever else runs on the machine: read the ratios to the floors
(each section prints the load average it ran at).
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as run_campaign.py runs: see there

import numpy as np
import scipy.fft as sp_fft

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from bench.timing import best_of  # noqa: E402 (after the sys.path lines above)

#: (locations, directions) of the processing scale: from the dry-run config to the paper's.
SCALE_SIZES = ((11, 21), (21, 51), (41, 101), (61, 101))


def usage() -> tuple[float, float, int]:
    """(user s, system s, minor page faults) of this process and its finished children."""
    me = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return (
        me.ru_utime + kids.ru_utime,
        me.ru_stime + kids.ru_stime,
        me.ru_minflt + kids.ru_minflt,
    )


def line(name: str, seconds: float, floor: float | None = None, floor_name: str = "") -> str:
    text = f"  {name:<44} {seconds:9.1f} s"
    if floor:
        text += f"   floor {floor:7.1f} s ({floor_name}), ratio {seconds / floor:5.1f}x"
    return text + f"   [load {load_average()}]"


def load_average() -> str:
    return " ".join(f"{v:.1f}" for v in os.getloadavg())


def capture_files(run: Path) -> list[tuple[Path, dict]]:
    """(data file, global metadata) of each intact capture, read by the pipelines' reader."""
    from acquisition.integrity import DATA_EXT
    from acquisition.run_dir import RunDirectory
    from processing.captures import intact_captures

    return [
        (c.meta_path.parent / (c.capture_id + DATA_EXT), dict(c.global_fields))
        for c in intact_captures(RunDirectory(run))
    ]


def dry_run_floors(run: Path) -> tuple[float, float, int, int]:
    """(noise-drawing floor s, plain-write floor s, captures, bytes) of a finished run."""
    from acquisition.disk_rate import plain_write_seconds

    files = capture_files(run)
    sizes = [int(g["mmsense:samples"]) for _, g in files]
    n_bytes = sum(p.stat().st_size for p, _ in files)
    rng = np.random.default_rng(0)
    per = {n: best_of(lambda n=n: rng.standard_normal(2 * n, dtype=np.float32)) for n in set(sizes)}
    noise_s = sum(per[n] for n in sizes)
    write_s = plain_write_seconds(run / "bench-plain-write.tmp", n_bytes)
    return noise_s, write_s, len(files), n_bytes


def processing_floor(run: Path) -> float:
    """Reading every capture and the FFTs of its symbols (every 10th measured, scaled)."""
    from processing.monostatic import load_monostatic

    _, campaign = load_monostatic(run)
    w = campaign.waveform
    files = capture_files(run)
    sample = files[::10]
    t = time.perf_counter()
    for path, _ in sample:
        raw = np.fromfile(path, dtype="<i2").astype(np.float32).view(np.complex64)
        n_sym = min(w.n_symbols, raw.size // w.fft_size)
        sp_fft.fft(raw[: n_sym * w.fft_size].reshape(n_sym, w.fft_size), axis=-1)
    return (time.perf_counter() - t) * len(files) / max(len(sample), 1)


def verify_and_hash_floor(run: Path) -> tuple[float, float]:
    """(seconds to verify every capture of the run as ``process`` does, from no remembered
    verdicts; the SHA-512 of the same bytes at this process's one-core hash rate, over all
    cores): how far verification is from the hashing it cannot avoid."""
    import hashlib

    from acquisition.integrity import forget_verdicts, verify_run
    from acquisition.run_dir import RunDirectory

    n_bytes = sum(p.stat().st_size for p in (run / "captures").glob("*.sigmf-data"))
    block = np.random.default_rng(0).bytes(64 << 20)
    per_byte_s = best_of(lambda: hashlib.sha512(block).digest()) / len(block)
    forget_verdicts()
    t = time.perf_counter()
    verify_run(RunDirectory(run))
    return time.perf_counter() - t, n_bytes * per_byte_s / (os.cpu_count() or 1)


def campaign(args: argparse.Namespace) -> None:
    from acquisition import session
    from processing.monostatic import load_monostatic, process_run

    tmp = None
    if args.run_dir is None:
        out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="mmsense-bench-"))
        tmp = None if args.out else out
        run_path = out / "run"
        print(f"dry run of {args.config} ...", flush=True)
        u0, t0 = usage(), time.perf_counter()
        run_dir, outcome = session.start(args.config, run_path, dry=True, live=False)
        wall = time.perf_counter() - t0
        u1 = usage()
        noise_s, write_s, _, n_bytes = dry_run_floors(run_dir.path)
        print(
            f"  {len(outcome.completed)} captures, {n_bytes / 1e9:.2f} GB: user "
            f"{u1[0] - u0[0]:.0f} s, system {u1[1] - u0[1]:.0f} s, "
            f"{(u1[2] - u0[2]) / 1e6:.2f} M minor page faults"
        )
        print(line("dry run", wall, noise_s + write_s, "noise + plain write"))
        print(line("  noise floor alone", noise_s))
        print(line("  plain write floor alone", write_s))
        path = run_dir.path
    else:
        path = Path(args.run_dir)
    floor = processing_floor(path)
    verify_s, hash_floor_s = verify_and_hash_floor(path)
    print(line("  verify every capture (integrity)", verify_s, hash_floor_s, "SHA-512, all cores"))
    cap = load_monostatic(path)[1].processing.ista_max_iter
    timings = {}
    from acquisition.integrity import forget_verdicts

    for workers in sorted({1, args.workers}):
        forget_verdicts()  # each run verifies the captures again, as a new process does
        t = time.perf_counter()
        metrics = process_run(path, workers=workers, figures=False)
        timings[workers] = time.perf_counter() - t
        s = metrics["seconds"]
        per_loc = s["per_location_s"]
        its = metrics.get("sparse_iterations", [])
        print(line(f"process, {workers} worker(s)", timings[workers], floor, "read + FFT"))
        print(
            f"    charts + detections {s['charts_and_detections_s']:.1f} s ({len(per_loc)} "
            f"locations, median {np.median(per_loc):.2f} s); static maps "
            f"{s['static_maps_s']:.2f} s; tracking + smoothing {s['tracking_s']:.2f} s"
        )
        if its:
            print(
                f"    sparse solver iterations: median {np.median(its):.0f}, max {max(its)} "
                f"(cap {cap}, {sum(i >= cap for i in its)} location(s) at it)"
            )
    if len(timings) > 1:
        print(f"  speed-up with {args.workers} workers: {timings[1] / timings[args.workers]:.2f}x")
    if tmp is not None:
        shutil.rmtree(tmp, ignore_errors=True)


def scale_processing(quick: bool = False) -> None:
    from range_angle import synthesize_capture

    from acquisition.nr import UplinkRadarWaveform
    from processing.range_angle import (
        RangeAngleGrid,
        RangeAngleModel,
        coherent_integration,
        estimate_noise_variance,
        fista_chart,
        ls_chart,
        ls_noise_std,
    )

    wf = UplinkRadarWaveform(n_active=3168, fft_size=4096, n_symbols=28, seed=0)
    grid = RangeAngleGrid()
    print(
        "charts per location on synthetic captures (391 x 221 cells, M = 28), scaled "
        f"[load {load_average()}]:"
    )
    print(f"  {'locations x directions':>24} {'per location':>14} {'all locations':>14}")
    sizes = ((3, 6), (5, 11), (7, 21), (11, 21)) if quick else SCALE_SIZES
    for locations, directions in sizes:
        scan = np.linspace(-50.0, 50.0, directions)
        times = []
        for seed in (1,) if quick else (1, 2):
            y = synthesize_capture(wf, scan, seed)
            t = time.perf_counter()
            model = RangeAngleModel.build(grid, wf.subcarrier_offsets_hz, scan)
            z = coherent_integration(y, wf.symbols_freq)
            ls_chart(z, model)
            ls_noise_std(model, estimate_noise_variance(y, wf.symbols_freq), wf.symbols_freq)
            fista_chart(z, model, tol=1e-3, max_iter=150)
            times.append(time.perf_counter() - t)
        per = float(np.mean(times))
        print(f"  {f'{locations} x {directions}':>24} {per:12.2f} s {per * locations:12.1f} s")


def scale_paths(quick: bool = False) -> None:
    from acquisition.nr import UplinkRadarWaveform
    from acquisition.scenario import load_scenario
    from instruments.antennas import HornAntenna, cart_antenna_positions
    from sims.world import World

    wf = UplinkRadarWaveform()
    fs, n = wf.sample_rate_hz, wf.n_samples
    x = wf.time_samples() * 1e-2
    rng = np.random.default_rng(0)
    noise_s = best_of(lambda: rng.standard_normal(2 * n, dtype=np.float32))
    print(
        f"one monostatic capture ({n:,} samples at {fs / 1e6:.2f} MS/s) against the number of "
        f"paths; noise floor {noise_s * 1e3:.1f} ms [load {load_average()}]:"
    )
    cases = [("image, specular only", "image", {"include_diffuse": False})]
    cases += [
        (f"image, diffuse patches {p:g} m", "image", {"diffuse_patch_m": p})
        for p in ((1.0, 0.5) if quick else (1.0, 0.5, 0.25, 0.1))
    ]
    cases += [("raytrace (Sionna RT)", "raytrace", {})]
    for name, channel, options in cases:
        try:
            world = World(load_scenario("tampere_corridor"), seed=1, channel=channel, **options)
            tx, rx = cart_antenna_positions((31.0, 1.0), 0.0, 0.6)
            world.add_node("tx", tx, 0.0, antenna=HornAntenna())
            world.add_node("rx", rx, 0.0, antenna=HornAntenna())
            world.transmit("tx", 0.0, x, fs, 28e9, periodic=True)
            t = time.perf_counter()
            n_paths = len(world.paths("tx", "rx"))
            trace_s = time.perf_counter() - t
        except Exception as exc:  # the ray tracer needs LLVM/Dr.Jit: say why, go on
            print(f"  {name:<32} unavailable here: {type(exc).__name__}: {exc}"[:160])
            continue
        t_s = n / fs
        world.receive("rx", t_s, 1000, fs, 28e9)
        receive_s = best_of(lambda w=world, t_s=t_s: w.receive("rx", t_s, n, fs, 28e9))
        print(
            f"  {name:<32} {n_paths:6d} paths: trace {trace_s * 1e3:8.1f} ms once per pose, "
            f"receive {receive_s * 1e3:6.1f} ms ({receive_s / noise_s:4.1f}x the noise floor)"
        )


def _dask_run(args: argparse.Namespace, tmp: Path) -> Path:
    """RUN_DIR, or a dry run of ``--config`` under ``tmp``."""
    if args.run_dir is not None:
        return Path(args.run_dir).resolve()
    from acquisition import session

    print(f"dry run of {args.config} ...", flush=True)
    return session.start(args.config, tmp / "run", dry=True, live=False)[0].path


def _run_copies(run: Path, k: int, tmp: Path) -> list[Path]:
    """``k`` copies of ``run`` (hard links to its files, processed/ left out) under ``tmp``."""
    out = []
    for i in range(k):
        dst = tmp / f"copy-{k}-{i}"
        ignore = shutil.ignore_patterns("processed")
        shutil.copytree(run, dst, copy_function=os.link, ignore=ignore)
        out.append(dst)
    return out


def _import_pipelines() -> None:
    import processing.bistatic
    import processing.monostatic  # noqa: F401


def dask_section(args: argparse.Namespace) -> None:
    """Section 3 (module docstring): one run in this process and on Dask, then k runs."""
    from processing.cluster import dashboard_link, open_client, process_many
    from processing.pipeline import pipeline_for, run_in_process

    near = args.out or (Path(args.run_dir).resolve().parent if args.run_dir else None)
    tmp = Path(tempfile.mkdtemp(prefix="mmsense-bench-dask-", dir=near))  # hard links: one fs
    try:
        run = _dask_run(args, tmp)
        kind = _run_kind(run)
        pipeline = pipeline_for(kind)
        t = time.perf_counter()
        run_in_process(pipeline, pipeline.plan(run, figures=False))
        print(line(f"{run.name}: process, in this process", time.perf_counter() - t))
        local = args.scheduler == "local"
        for workers in (1, 2) if local else (None,):
            where = f"{workers} local worker(s)" if local else args.scheduler
            t = time.perf_counter()
            with open_client(None if local else args.scheduler, workers) as client:
                client.run(_import_pipelines)  # worker start-up and imports, timed apart
                print(line(f"cluster start-up, {where}", time.perf_counter() - t))
                if dashboard_link(client):
                    print(f"    dashboard {dashboard_link(client)}")
                for k in (1, 2, 4) if workers != 1 else (1,):
                    copies = _run_copies(run, k, tmp)
                    runs = [(pipeline, pipeline.plan(c, figures=False)) for c in copies]
                    t = time.perf_counter()
                    for _, outcome in process_many(client, runs):
                        if isinstance(outcome, BaseException):
                            raise outcome
                    wall = time.perf_counter() - t
                    print(line(f"  {k} run(s) in one call, {where}", wall))
                    print(f"    {wall / k:.1f} s per run")
                    for c in copies:
                        shutil.rmtree(c)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _run_kind(run: Path) -> str:
    from acquisition.config import parse_config
    from instruments.validation import read_yaml

    return parse_config(read_yaml(run / "config.yaml"), str(run / "config.yaml")).kind


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("run_dir", nargs="?")
    parser.add_argument("--config", help="campaign config (default: corridor_paper.yaml)")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--out", help="keep the dry run's directory here")
    parser.add_argument("--no-campaign", action="store_true")
    parser.add_argument("--no-scale", action="store_true")
    parser.add_argument("--quick", action="store_true", help="a small size (see the docstring)")
    parser.add_argument(
        "--scheduler",
        nargs="?",
        const="local",
        metavar="ADDRESS",
        help="only the Dask section: local clusters of 1 and 2 workers, or this scheduler",
    )
    args = parser.parse_args()
    if args.config is None:
        name = "corridor_dry_run.yaml" if args.quick else "corridor_paper.yaml"
        args.config = str(ROOT / "configs" / name)
    if args.scheduler:
        dask_section(args)
        return 0
    if not args.no_campaign:
        campaign(args)
    if not args.no_scale:
        scale_processing(args.quick)
        scale_paths(args.quick)
    return 0


if __name__ == "__main__":
    sys.exit(main())
