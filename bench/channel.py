"""Benchmark of the geometric channel on the Tampere corridor (prints; never asserts).

The monostatic cart of the mapping paper stands mid-corridor with TX and RX 0.6 m apart and
both 20 dBi / 17 deg horns (Gaussian beams) turned together over 101 scan directions
(−50..50 deg). We time :func:`sims.channel.trace_paths` and the 3168-subcarrier response
(120 kHz spacing around 28 GHz) for all 101 directions in one call, and compare the response
with a naive per-direction, per-path Python loop measured on a subset in the same process
and scaled to the full size.

Then the two backends on the same pose, with the project's horn (azimuth and elevation,
instruments.antennas.HornAntenna): the image method and the ray-traced 3-D scene
(sims.raytrace, Sionna RT; skipped with the reason when unavailable): scene build, the first
trace (Dr.Jit compiles its kernels), the trace per pose afterwards (best of three poses
0.5 m apart, the cart's step), paths per kind, and the response per scan (101 directions x
3168 subcarriers).

Run: ``python bench/channel.py [--max-depth 2]``
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from acquisition.scenario import load_scenario
from bench.timing import best_of
from instruments.antennas import HornAntenna
from sims.channel import frequency_response, trace_paths, wrap_deg

CARRIER_HZ = 28e9
N_SUBCARRIERS = 3168
SCS_HZ = 120e3
GAIN_DBI = 20.0
BEAMWIDTH_DEG = 17.0
D_ANT_M = 0.6


def gaussian_horn(theta_deg: np.ndarray) -> np.ndarray:
    """Field of a Gaussian beam: power G exp(−4 ln2 (θ/θ3dB)²)."""
    amp = np.sqrt(10.0 ** (GAIN_DBI / 10.0))
    return amp * np.exp(-2.0 * np.log(2.0) * (np.asarray(theta_deg) / BEAMWIDTH_DEG) ** 2)


def naive_response(paths, freqs_hz, headings_deg) -> np.ndarray:
    """Reference: one direction at a time, one path at a time."""
    h = np.zeros((len(headings_deg), len(freqs_hz)), dtype=complex)
    for d, heading in enumerate(headings_deg):
        for p in range(len(paths)):
            g_tx = gaussian_horn(np.array([wrap_deg(paths.aod_deg[p] - heading)]))[0]
            g_rx = gaussian_horn(np.array([wrap_deg(paths.aoa_deg[p] - heading)]))[0]
            h[d] += paths.gain[p] * g_tx * g_rx * np.exp(-2j * np.pi * freqs_hz * paths.delay_s[p])
    return h


def compare_backends(scenario, tx, rx, freqs, headings, max_depth: int) -> None:
    """Image method and ray tracer on one pose: trace time, paths, response time per scan."""
    from sims.raytrace import RayTracer, raytrace_available

    horn = HornAntenna(GAIN_DBI, BEAMWIDTH_DEG)

    def scan(paths) -> float:
        return best_of(
            lambda: frequency_response(
                paths,
                freqs,
                tx_field=horn.field,
                rx_field=horn.field,
                tx_heading_deg=headings,
                rx_heading_deg=headings,
            ),
            repeats=1,
        )

    step = np.array([0.5, 0.0])
    poses = [(tx + k * step, rx + k * step) for k in range(1, 4)]
    print(f"\nbackends on the same pose, max depth {max_depth}, diffuse on, HornAntenna patterns")
    t_img = min(
        best_of(
            lambda a=a, b=b: trace_paths(
                scenario, a, b, carrier_hz=CARRIER_HZ, max_reflection_order=max_depth
            ),
            repeats=1,
        )
        for a, b in poses
    )
    img = trace_paths(scenario, tx, rx, carrier_hz=CARRIER_HZ, max_reflection_order=max_depth)
    print(
        f"  image:    trace {t_img * 1e3:8.1f} ms per pose; {len(img):6d} paths ("
        + ", ".join(f"{k}={v}" for k, v in img.counts().items())
        + f"); response per scan {scan(img):7.2f} s"
    )
    ok, why = raytrace_available()
    if not ok:
        print(f"  raytrace: skipped: {why}")
        return
    t0 = time.perf_counter()
    tracer = RayTracer(scenario, carrier_hz=CARRIER_HZ, max_depth=max_depth, diffuse=True)
    t_build = time.perf_counter() - t0
    t0 = time.perf_counter()
    traced = tracer.trace(tx, rx)
    t_first = time.perf_counter() - t0
    t_pose = min(best_of(lambda a=a, b=b: tracer.trace(a, b), repeats=1) for a, b in poses)
    print(
        f"  raytrace: scene build {t_build:.2f} s, first trace (JIT) {t_first:.2f} s, "
        f"trace {t_pose:.2f} s per pose; {len(traced)} paths ("
        + ", ".join(f"{k}={v}" for k, v in traced.counts().items())
        + f"); response per scan {scan(traced):7.2f} s"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--max-depth", type=int, default=2, help="bounces (both backends)")
    args = parser.parse_args()
    scenario = load_scenario("tampere_corridor")
    centre = np.array([30.0, 1.0])
    tx = centre + np.array([0.0, -D_ANT_M / 2])
    rx = centre + np.array([0.0, D_ANT_M / 2])
    freqs = CARRIER_HZ + (np.arange(N_SUBCARRIERS) - N_SUBCARRIERS // 2) * SCS_HZ
    headings = np.linspace(-50.0, 50.0, 101)

    def trace():
        return trace_paths(scenario, tx, rx, carrier_hz=CARRIER_HZ)

    t_trace = best_of(trace)
    paths = trace()

    def respond():
        return frequency_response(
            paths,
            freqs,
            tx_field=gaussian_horn,
            rx_field=gaussian_horn,
            tx_heading_deg=headings,
            rx_heading_deg=headings,
        )

    t_resp = best_of(respond)
    h = respond()

    sub_dirs = headings[::25]  # 5 directions
    sub_paths = paths.select(np.arange(min(len(paths), 40)))
    t0 = time.perf_counter()
    h_naive = naive_response(sub_paths, freqs, sub_dirs)
    t_naive_sub = time.perf_counter() - t0
    scale = (len(headings) / len(sub_dirs)) * (len(paths) / len(sub_paths))
    t_naive = t_naive_sub * scale
    h_check = frequency_response(
        sub_paths,
        freqs,
        tx_field=gaussian_horn,
        rx_field=gaussian_horn,
        tx_heading_deg=sub_dirs,
        rx_heading_deg=sub_dirs,
    )
    err = np.max(np.abs(h_check - h_naive)) / np.max(np.abs(h_naive))

    print(
        f"scenario {scenario.name}: {len(scenario.walls)} walls, "
        f"{len(scenario.scatterers)} scatterers; cart at {centre.tolist()} m, "
        f"TX-RX {D_ANT_M} m apart"
    )
    print("paths per kind: " + ", ".join(f"{k}={v}" for k, v in paths.counts().items()))
    print(f"trace_paths (order 2 + diffuse 0.5 m):   {t_trace * 1e3:8.2f} ms")
    print(
        f"frequency_response {h.shape[0]} dirs x {h.shape[1]} subcarriers x {len(paths)} paths: "
        f"{t_resp * 1e3:8.2f} ms"
    )
    print(
        f"naive loop, {len(sub_dirs)} dirs x {len(sub_paths)} paths measured "
        f"{t_naive_sub * 1e3:.1f} ms, scaled to full size: {t_naive * 1e3:8.1f} ms"
    )
    print(
        f"speed-up over naive: {t_naive / t_resp:6.1f}x "
        f"(max relative difference on the subset {err:.1e})"
    )
    strongest = np.argmax(np.mean(np.abs(h) ** 2, axis=1))
    print(f"strongest scan direction: {headings[strongest]:+.0f} deg")
    compare_backends(scenario, tx, rx, freqs, headings, args.max_depth)


if __name__ == "__main__":
    main()
