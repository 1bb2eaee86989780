"""Benchmark of the sparse range-angle chart at the paper's size (prints; never asserts).

mmwave-mobile-sensing-and-mapping, sec. V-B and VI-A: N = 3168 subcarriers at 120 kHz, M = 28
symbols per direction, 101 scan directions (-50..50 deg, 1 deg steps), a 391 x 221 chart to
30 m over -50..50 deg, lambda = 0.08 (relative, see processing.range_angle), Hamming window.

Y is synthesised directly through the model of eq. (1)/(8) rather than through the simulated
world: a handful of point targets with bistatic radar-equation amplitudes at 0 dBm transmit
power seen through the two-way horn pattern (20 dBi, 17 deg), plus white noise of the
thermal level at 491.52 MS/s and an 8 dB noise figure (per RE: kTBF · N / FFT).

Timed, each beside its floor measured in the same run:

* coherent integration (eq. (16)) of the 101 x 28 x 3168 symbols against the FFT of the
  101 x 28 x 4096 time samples they were demodulated from (scipy.fft, one call);
* the sparse chart: Algorithm 1 as written (ISTA from the LS chart, beta = 1/2, stop on a
  relative change < 1e-3; with the structured normal operator, and its time with the dense
  Gram products estimated as iterations x one dense product), then FISTA + restart on the
  working set (the default) and on the full grid, both stopped as soon as they reach ISTA's
  final objective (equal objective), and the working-set FISTA by its own stopping rule at
  the pipeline's settings (tol 1e-3, at most 150 iterations). The floor of any solver is the
  back-projection C^H Z G^H (one adjoint of the model), timed alone;
* the full-grid continuation in float64 beside the mixed-precision one (complex64 iterations
  polished in float64, fista_chart's default) where the working set outgrows its 512 cells:
  at the noise-derived lambda (processing.detection.noise_lambda, the pipeline's
  ``ista_lambda_policy: noise``) on the same capture, and on a dense scene, the four
  targets plus the diffuse returns of two corridor side walls (Rayleigh scatterers 2 m to
  either side: ray-traced diffuse returns make the campaign's charts dense). Each:
  iterations (of which in complex64), time, F, the relative difference of F, non-zero
  cells, whether the detections are the same, and the time ratio.

Times are best of a few repeats where cheap; the machine may be shared, so read the ratios.

Run: ``python bench/range_angle.py``
"""

from __future__ import annotations

import math
import os
import sys
import time
from pathlib import Path

import numpy as np
import scipy.fft as sp_fft

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from acquisition.nr import UplinkRadarWaveform
from instruments.antennas import HornAntenna, combined_pattern
from processing.detection import detect_targets, noise_lambda
from processing.range_angle import (
    RangeAngleGrid,
    RangeAngleModel,
    coherent_integration,
    delay_from_range,
    estimate_noise_variance,
    fista_chart,
    ista_chart,
    ls_chart,
    ls_noise_std,
)

CARRIER_HZ = 28e9
D_ANT_M = 0.6
WAVELENGTH_M = 299_792_458.0 / CARRIER_HZ
NOISE_PER_SAMPLE_MW = 1.380649e-23 * 290.0 * 491.52e6 * 10**0.8 * 1e3
# (range m, angle deg relative to the heading, RCS dBsm): a locker, two wall points, a pillar
TARGETS = [(4.2, -31.0, 5.0), (7.9, 12.4, 10.0), (12.6, 35.5, 0.0), (21.3, -8.7, 10.0)]
TOL = 1e-3
MAX_ITER = 2000
#: The diffuse side walls of the dense scene: scatterers per wall, their RCS (dBsm, each with a
#: Rayleigh amplitude), the walls' distance either side of the cart and how far they run.
WALL_SCATTERERS = 200
WALL_RCS_DBSM = -10.0
WALL_OFFSET_M = 2.0
WALL_LENGTH_M = (1.0, 28.0)


def wall_scatterers(seed: int = 2) -> tuple[list[tuple[float, float, float]], np.ndarray]:
    """(range m, angle deg, RCS dBsm) of the diffuse side walls inside the chart, and their
    complex Rayleigh amplitudes (unit mean power)."""
    rng = np.random.default_rng(seed)
    along = rng.uniform(*WALL_LENGTH_M, 2 * WALL_SCATTERERS)
    side = np.repeat([WALL_OFFSET_M, -WALL_OFFSET_M], WALL_SCATTERERS)
    range_m, angle_deg = np.hypot(along, side), np.rad2deg(np.arctan2(side, along))
    inside = (np.abs(angle_deg) < 50.0) & (range_m < 29.5)
    walls = [
        (float(r), float(a), WALL_RCS_DBSM)
        for r, a in zip(range_m[inside], angle_deg[inside], strict=True)
    ]
    fading = rng.standard_normal((2, len(walls)))
    return walls, (fading[0] + 1j * fading[1]) / math.sqrt(2.0)


def synthesize_capture(
    wf: UplinkRadarWaveform,
    scan_deg: np.ndarray,
    seed: int = 1,
    targets: list[tuple[float, float, float]] = TARGETS,
    fading: np.ndarray | None = None,
):
    """Y (D, M, N): X_m ⊙ sum_k a_k g(phi_k - phi_i) exp(-j 2 pi f_n tau_k) + noise; ``fading``
    multiplies the amplitudes of the last targets (diffuse scatterers)."""
    horn = HornAntenna(20.0, 17.0)
    f_hz = np.asarray(wf.subcarrier_offsets_hz)
    rng_m = np.array([t[0] for t in targets])
    ang_deg = np.array([t[1] for t in targets])
    rcs_m2 = 10 ** (np.array([t[2] for t in targets]) / 10)
    tau_s = delay_from_range(rng_m, ang_deg, D_ANT_M)
    amp = np.sqrt(rcs_m2) * WAVELENGTH_M / ((4 * np.pi) ** 1.5 * rng_m**2)
    amp = amp * np.exp(-2j * np.pi * CARRIER_HZ * tau_s)  # carrier phase of eq. (2)
    if fading is not None:
        amp[amp.size - fading.size :] *= fading
    g = combined_pattern(horn, horn, ang_deg[None, :] - scan_deg[:, None])  # (I, K)
    h = (g * amp[None, :]) @ np.exp(-2j * np.pi * tau_s[:, None] * f_hz[None, :])  # (I, N)
    sigma = np.sqrt(NOISE_PER_SAMPLE_MW * wf.n_active / wf.fft_size / 2)
    rng = np.random.default_rng(seed)
    x = np.asarray(wf.symbols_freq)
    y = np.empty((scan_deg.size, *x.shape), dtype=complex)
    for i in range(scan_deg.size):  # one direction at a time keeps the temporaries small
        noise = rng.standard_normal((2, *x.shape))
        y[i] = x * h[i][None, :] + sigma * (noise[0] + 1j * noise[1])
    return y


#: Best CPU time (this process, all threads) of each timed call, by the label given.
CPU_S: dict[str, float] = {}


def timed(fn, repeats: int = 1, label: str | None = None):
    """(result, best wall time) over ``repeats``; the best CPU time goes to CPU_S[label]."""
    best, out = math.inf, None
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        best = min(best, time.perf_counter() - t0)
        if label:
            CPU_S[label] = min(CPU_S.get(label, math.inf), time.process_time() - c0)
    return out, best


def _problem() -> tuple[
    UplinkRadarWaveform, np.ndarray, RangeAngleGrid, np.ndarray, RangeAngleModel
]:
    """The paper-size waveform, scan, grid, a synthesised capture and its model."""
    wf = UplinkRadarWaveform(n_active=3168, fft_size=4096, n_symbols=28, seed=0)
    scan = np.linspace(-50.0, 50.0, 101)
    grid = RangeAngleGrid(30.0, 391, 221, (-50.0, 50.0))
    y, t_syn = timed(lambda: synthesize_capture(wf, scan))
    model, t_model = timed(lambda: RangeAngleModel.build(grid, wf.subcarrier_offsets_hz, scan))
    print(
        f"N = {wf.n_active}, M = {wf.n_symbols}, I = {scan.size}, chart {grid.n_range} x "
        f"{grid.n_angle} to {grid.max_range_m:g} m; Y {y.nbytes / 1e6:.0f} MB "
        f"(synthesised in {t_syn:.2f} s)"
    )
    print(
        f"model (C, G, Gram matrices, eigenvalues; once per grid/scan): {t_model:.2f} s; "
        f"lambda_max(C^H C) = {model.lmax_range:.4g}, lambda_max(G G^H) = {model.lmax_pattern:.4g}"
    )
    return wf, scan, grid, y, model


def _integration(wf: UplinkRadarWaveform, scan: np.ndarray, y: np.ndarray, model: RangeAngleModel):
    """Coherent integration against its FFT floor, the LS chart and the back-projection."""
    x = wf.symbols_freq
    rng = np.random.default_rng(0)
    shape = (scan.size, wf.n_symbols, wf.fft_size)
    samples = rng.standard_normal(shape) + 1j * rng.standard_normal(shape)
    _, t_fft = timed(lambda: sp_fft.fft(samples, axis=-1), 3)
    z, t_ci = timed(lambda: coherent_integration(y, x), 3)
    print(
        f"coherent integration {t_ci * 1e3:.0f} ms; FFT floor of the {scan.size} x "
        f"{wf.n_symbols} x {wf.fft_size} samples {t_fft * 1e3:.0f} ms; ratio {t_ci / t_fft:.2f}x"
    )
    ls, t_ls = timed(lambda: ls_chart(z, model), 3)
    _, t_bp = timed(lambda: model.back_projection(z), 3, "bp")
    print(f"LS chart (chirp-z + pattern) {t_ls * 1e3:.0f} ms; back-projection {t_bp * 1e3:.0f} ms")
    return z, ls, t_bp


def _solvers(z: np.ndarray, model: RangeAngleModel, ls: np.ndarray) -> dict:
    """Algorithm 1, and FISTA to its objective (working set, full grid) and by its own rule."""
    ista, t_ista = timed(
        lambda: ista_chart(z, model, beta=0.5, tol=TOL, max_iter=MAX_ITER), label="ista"
    )
    target = ista.final_objective
    _, t_dense = timed(lambda: model.gram_range @ ls @ model.gram_pattern, 3)
    t_ista_dense = t_dense * ista.iterations
    fista, t_fista = timed(
        lambda: fista_chart(z, model, tol=0.0, max_iter=MAX_ITER, target_objective=target),
        3,
        "fista",
    )
    full, t_full = timed(
        lambda: fista_chart(
            z, model, tol=0.0, max_iter=MAX_ITER, target_objective=target, working_set=False
        )
    )
    rule, t_rule = timed(lambda: fista_chart(z, model, tol=TOL, max_iter=150), 3)
    return {
        "ista": (ista, t_ista), "dense": t_ista_dense, "fista": (fista, t_fista),
        "full": (full, t_full), "rule": (rule, t_rule),
    }  # fmt: skip


def _report(runs: dict, t_bp: float) -> None:
    """One line a solver, then the equal-objective ratios by wall clock and CPU time."""
    (ista, t_ista), t_ista_dense = runs["ista"], runs["dense"]
    (fista, t_fista), (full, t_full), (rule, t_rule) = runs["fista"], runs["full"], runs["rule"]

    def line(name: str, res, t: float) -> str:
        per = t / max(res.iterations, 1)
        return (
            f"{name:<46} {res.iterations:5d} it {'(conv.)' if res.converged else '(limit)'} "
            f"{t * 1e3:8.1f} ms {per * 1e3:6.2f} ms/it  F = {res.final_objective:.6e}"
        )

    print(line("ISTA, Algorithm 1 (beta 0.5, tol 1e-3)", ista, t_ista))
    per_dense_s = t_ista_dense / max(ista.iterations, 1)
    print(
        f"{'  same with dense Gram products (estimated)':<46} {ista.iterations:5d} it"
        f"{'':9} {t_ista_dense * 1e3:8.1f} ms {per_dense_s * 1e3:6.2f} ms/it"
    )
    print(line("FISTA + restart, working set, to ISTA's F", fista, t_fista))
    print(line("FISTA + restart, full grid, to ISTA's F", full, t_full))
    print(line("FISTA, working set, own rule (tol 1e-3, <=150)", rule, t_rule))
    print(
        f"equal objective: working-set FISTA {t_fista * 1e3:.1f} ms = {t_fista / t_bp:.1f}x the "
        f"back-projection floor; {t_ista / t_fista:.0f}x faster than Algorithm 1 "
        f"(structured), {t_ista_dense / t_fista:.0f}x than Algorithm 1 with dense products, "
        f"{t_full / t_fista:.1f}x than full-grid FISTA "
        f"[load {' '.join(f'{v:.1f}' for v in os.getloadavg())}]"
    )
    cpu = CPU_S
    print(
        f"same by CPU time: working-set FISTA {cpu['fista'] * 1e3:.1f} ms = "
        f"{cpu['fista'] / cpu['bp']:.1f}x the back-projection's {cpu['bp'] * 1e3:.1f} ms; "
        f"Algorithm 1 (structured) {cpu['ista'] * 1e3:.0f} ms, {cpu['ista'] / cpu['fista']:.0f}x"
    )


def _detections(
    y: np.ndarray,
    wf: UplinkRadarWaveform,
    grid: RangeAngleGrid,
    model: RangeAngleModel,
    ls: np.ndarray,
    runs: dict,
) -> None:
    """Each solver's detections beside the synthesised targets."""
    x = wf.symbols_freq
    ista, fista, rule = runs["ista"][0], runs["fista"][0], runs["rule"][0]
    noise_std = ls_noise_std(model, estimate_noise_variance(y, x), x)
    gain_db = 20 * np.log10(model.boresight_gain)
    for name, res in (("ISTA", ista), ("FISTA (working set)", fista), ("FISTA own rule", rule)):
        dets = detect_targets(
            res.chart, grid, d_ant_m=D_ANT_M, reference_chart=ls, noise_std=noise_std,
            rss_offset_db=gain_db,
        )  # fmt: skip
        found = ", ".join(f"({d.range_m:.2f} m, {d.angle_deg:+.1f} deg)" for d in dets)
        print(f"{name + ' detections:':<30} {found}")
    truth = ", ".join(f"({r:.2f} m, {a:+.1f} deg)" for r, a, _ in TARGETS)
    print(f"{'truth:':<30} {truth}")


def _mixed_precision(
    name: str, y: np.ndarray, wf: UplinkRadarWaveform, grid: RangeAngleGrid, model: RangeAngleModel
) -> None:
    """Float64 and mixed-precision full-grid continuation at the noise lambda, side by side."""
    x = wf.symbols_freq
    z = coherent_integration(y, x)
    ls = ls_chart(z, model)
    noise_variance = estimate_noise_variance(y, x)
    noise_std = ls_noise_std(model, noise_variance, x)
    lam = noise_lambda(model, noise_variance, x)
    kw = {"lam": lam, "lam_scale": "absolute", "tol": TOL, "max_iter": 150}
    relative = lam / (2 * np.max(np.abs(model.back_projection(z))))
    print(f"{name}: noise lambda = {lam:.3g} (relative {relative:.2g})")
    runs = {}
    for label, mixed in (("float64", False), ("mixed", True)):
        res, t = timed(lambda mixed=mixed: fista_chart(z, model, mixed_precision=mixed, **kw), 3)
        dets = detect_targets(
            res.chart, grid, d_ant_m=D_ANT_M, reference_chart=ls, noise_std=noise_std,
            rss_offset_db=20 * np.log10(model.boresight_gain),
        )  # fmt: skip
        runs[label] = (res, t, [(d.range_index, d.angle_index) for d in dets])
    (ref, t_ref, d_ref) = runs["float64"]
    for label, (res, t, dets) in runs.items():
        rel = (res.final_objective - ref.final_objective) / ref.final_objective
        print(
            f"  {label:<8} {res.iterations:4d} it ({res.float32_iterations:3d} in complex64) "
            f"{'(conv.)' if res.converged else '(limit)'} {t * 1e3:7.1f} ms  "
            f"F = {res.final_objective:.9e} ({rel:+.1e})  {np.count_nonzero(res.chart):6d} "
            f"non-zero cells  {len(dets):2d} detections{', same' if dets == d_ref else ', DIFFER'}"
        )
    print(f"  mixed / float64 time: {runs['mixed'][1] / t_ref:.2f}")


def main() -> None:
    wf, scan, grid, y, model = _problem()
    z, ls, t_bp = _integration(wf, scan, y, model)
    runs = _solvers(z, model, ls)
    _report(runs, t_bp)
    _detections(y, wf, grid, model, ls, runs)
    print("full-grid continuation, float64 vs mixed precision (noise lambda, tol 1e-3, <=150):")
    _mixed_precision("the four targets", y, wf, grid, model)
    walls, fading = wall_scatterers()
    y = synthesize_capture(wf, scan, targets=TARGETS + walls, fading=fading)
    _mixed_precision(
        f"the four targets + {len(walls)} diffuse wall scatterers ({WALL_RCS_DBSM:g} dBsm)",
        y, wf, grid, model,
    )  # fmt: skip


if __name__ == "__main__":
    main()
