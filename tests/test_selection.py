"""Measurement selection, eqs. (18)-(19), on the paths of a simulated corridor."""

from __future__ import annotations

import numpy as np

from acquisition.scenario import Scenario
from instruments.antennas import cart_antenna_positions
from processing.detection import Detection, LocationScan
from processing.selection import MeasurementSelector, PathLossParameters, h0_posterior
from sims.channel import trace_paths

HORNS_DB = 40.0  # two 20 dBi horns pointed at the path: a constant in beta of eq. (18)


def _corridor(wall_loss_db: float) -> Scenario:
    """A 4 m wide corridor (walls y = 0 and y = 4), a concrete end wall at x = 40, a locker."""
    return Scenario.model_validate(
        {
            "name": "selection-corridor",
            "materials": {
                "board": {"reflection_loss_db": wall_loss_db, "scattering": 0.0},
                "concrete": {"reflection_loss_db": 4.0, "scattering": 0.0},
            },
            "walls": [
                {"a": [0.0, 0.0], "b": [40.0, 0.0], "material": "board"},
                {"a": [0.0, 4.0], "b": [40.0, 4.0], "material": "board"},
                {"a": [40.0, 0.0], "b": [40.0, 4.0], "material": "concrete"},
            ],
            "scatterers": [{"name": "locker", "position": [30.0, 0.4], "rcs_dbsm": 10.0}],
        }
    )


def _run(scenario: Scenario) -> list[tuple[str, int, float, bool, float, float]]:
    """Every path of a cart at y = 1 m (x = 10..24 m) as a detection at its half path length
    with its received power; (kind, order, range, kept, p_post, RSS - H0 mean) per path."""
    selector = MeasurementSelector()  # the paper's p_prior, p_th, d_th, sigma_H0, sigma_H1
    out = []
    for loc, x in enumerate(np.arange(10.0, 25.0, 1.0)):
        ue = (float(x), 1.0)
        tx, rx = cart_antenna_positions(ue, 0.0, 0.6)
        paths = trace_paths(
            scenario, tx, rx, carrier_hz=28e9, max_reflection_order=2, include_diffuse=False
        )
        info, dets = [], []
        for p in range(len(paths)):
            if paths.kind[p] == "los":
                continue
            rng, rss = float(paths.length_m[p]) / 2, float(paths.power_db[p]) + HORNS_DB
            info.append((str(paths.kind[p]), int(paths.order[p]), rng, rss))
            dets.append(Detection(rng, 0.0, 0.0, 0.0, 0.0, rss, 30.0, 0, 0, 0j))
        scan = LocationScan(loc, float(loc), ue, 0.0, tuple(tx), tuple(rx), tuple(dets))
        keep = selector.update(scan)
        mean0 = selector.params.mean_rss_h0_db(np.array([i[2] for i in info]))
        for (kind, order, rng, rss), k, post, m0 in zip(
            info, keep, selector.posterior_h0, mean0, strict=True
        ):
            out.append((kind, order, rng, k, float(post), rss - float(m0)))
    return out


def test_single_bounces_are_kept_and_the_double_bounce_ghost_across_the_corridor_rejected():
    """The double bounce north wall -> south wall -> cart appears 4 m away, beyond the north
    wall, with the spreading of a single bounce at 4 m and one wall reflection more: 10 dB
    below the single-bounce line, 5 sigma_H0, so eq. (19) rejects it. (With a 6 dB wall the
    ghost is only 3 sigma_H0 down and the paper's sigma_H0 = 2 dB, p_th = 0.01 keep it: the
    paper's "double reflections that have passed the measurement selection stage".)"""
    rows = _run(_corridor(10.0))
    singles = [r for r in rows if r[0] == "reflection" and r[1] == 1]
    ghosts = [r for r in rows if r[0] == "reflection" and r[1] == 2 and 2.3 < r[2] < 6.0]
    assert len(singles) == 45 and len(ghosts) == 30
    assert all(r[3] for r in singles)  # every specular single bounce: walls and the end wall
    assert not any(r[3] for r in ghosts)
    assert all(r[5] < -8.0 for r in ghosts)  # they are well below the H0 line, as derived


def test_a_return_stronger_than_the_single_bounce_line_is_never_called_multi_bounce():
    rows = _run(_corridor(10.0))
    above = [r for r in rows if r[5] >= 0.0]
    assert above  # the concrete end wall (4 dB loss) and the locker at short range
    assert all(r[3] and r[4] >= 0.5 for r in above)
    # the posterior is monotone in RSS: the literal two-sided E-step is not
    params = PathLossParameters(-40.0, -45.0, 3.0)
    rss = np.linspace(-90.0, -20.0, 71)
    one = h0_posterior(np.full(71, 10.0), rss, params)
    assert np.all(np.diff(one) >= -1e-12)
    two = h0_posterior(np.full(71, 10.0), rss, params, one_sided=False)
    assert two[-1] < 1e-6 < one[-1]  # 30 dB above the H0 line: literally "H1"
