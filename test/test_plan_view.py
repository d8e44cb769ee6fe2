"""Plan view PNG of a short simulated run: rails, error colouring, fixes, a network."""

from __future__ import annotations

from io import BytesIO
from pathlib import Path

import numpy as np
import pytest
from matplotlib import colormaps
from matplotlib.image import imread

from rail_localization.mapframe import MapFrame, default_datum
from rail_localization.pipeline import FixRecord
from rail_localization.plan_view import fix_positions, plan_view
from rail_localization.simulation import SimulatedRun, SimulationConfig, simulate
from rail_localization.track import TrackModel, track_from_points


@pytest.fixture(scope="module")
def run() -> SimulatedRun:
    return simulate(SimulationConfig(forward_distance=40.0, landmarks=3, fixes=0, rate=20.0))


@pytest.fixture(scope="module")
def track(run: SimulatedRun) -> TrackModel:
    s = run.survey
    lms = [{"id": i, "position": p} for i, p in zip(s.landmark_ids, s.landmarks, strict=True)]
    return track_from_points(s.left, s.right, landmarks=lms)


def _size(png: bytes) -> tuple[int, int]:
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and png[12:16] == b"IHDR"
    return int.from_bytes(png[16:20], "big"), int.from_bytes(png[20:24], "big")


def _has_colour(png: bytes, rgb: tuple[float, float, float], tol: float = 0.06) -> bool:
    img = imread(BytesIO(png))[..., :3]
    return bool(np.any(np.all(np.abs(img - np.asarray(rgb)) < tol, axis=-1)))


@pytest.mark.slow
def test_plan_view_of_a_simulated_run(tmp_path: Path, run: SimulatedRun, track: TrackModel) -> None:
    frame = MapFrame(default_datum(track))
    truth = run.truth.positions
    rng = np.random.default_rng(4)
    drift = np.linspace(0.0, 0.5, len(truth))[:, None] * track.tangent(
        np.clip(run.truth.s, 0, track.length)
    )
    est = truth + drift + rng.normal(scale=0.005, size=truth.shape)
    err = np.linalg.norm(est - truth, axis=1)
    fixes = [
        FixRecord(
            stamp_ns=0,
            index=0,
            s_obs=float(s),
            variance=1e-4,
            source="landmark",
            accepted=bool(i != 1),
            landmark_id=None,
        )
        for i, s in enumerate(track.landmark_s)
    ]
    acc, rej = fix_positions(track, fixes)
    assert acc.shape == (2, 3) and rej.shape == (1, 3)
    assert np.allclose(rej[0], track.position(track.landmark_s[1]))
    out = tmp_path / "plots" / "plan_view.png"
    png = plan_view(
        frame,
        tracks=track,
        positions=est,
        errors=err,
        label="smoothed",
        truth=truth,
        fixes_accepted=acc,
        fixes_rejected=rej,
        path=out,
    )
    assert out.read_bytes() == png
    assert _size(png) == (800, 600)
    assert 20_000 < len(png) < 300_000
    # the largest error's colour (viridis top, yellow) is drawn, as are the fixes' markers
    assert _has_colour(png, colormaps["viridis"](1.0)[:3])
    assert _has_colour(png, (0.17, 0.63, 0.17))  # tab:green, accepted
    # without errors: no colour bar, a single-colour line
    plain = plan_view(frame, tracks=track, positions=est)
    assert not _has_colour(plain, colormaps["viridis"](1.0)[:3])
    # the zoom panel: wider figure, still a plausible PNG
    zoomed = plan_view(
        frame,
        tracks=track,
        positions=est,
        errors=err,
        truth=truth,
        zoom=1.0,
        others={"dead reckoning": truth + 0.2},
    )
    assert _size(zoomed) == (1300, 600)
    assert _has_colour(zoomed, colormaps["viridis"](1.0)[:3])
    with pytest.raises(ValueError, match="positions but"):
        plan_view(frame, positions=est, errors=err[:-1])


def test_plan_view_of_a_network_path(track: TrackModel) -> None:
    frame = MapFrame(default_datum(track))
    other = TrackModel(track.right, track.left)
    png = plan_view(
        frame, tracks={"main": track, "branch": other}, track_path=["main"], size=(4.0, 3.0), dpi=80
    )
    assert _size(png) == (320, 240)
