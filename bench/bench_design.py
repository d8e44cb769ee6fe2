"""Issue 13 benchmark: design alignments as the track.

``run(quick=False)`` returns metric -> value. Targets: a 20 km LandXML alignment loads
(parse + dense sampling + model build) in <= 2 s; its rails within 1 mm of the design; the
per-update cost (scalar position + tangent, a projection) within 1.5x of a survey-point
model of the same line loaded in the same run (the baseline); (full run only) a bag
simulated on the bundled design line, post-processed with the design, has a model floor
<= 2 mm, reported beside its best method, the survey-point line's floor, and the best
method with 10x more precise landmarks (what limits the localizer once the model is exact).
Run alone: ``python -m bench.bench_design [--quick]``.
"""

from __future__ import annotations

import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from rail_localization.design import load_design
from rail_localization.design.generate import bundled_spec, write_landxml
from rail_localization.track import load_track, write_track

N = 55.0


def long_spec(length_km: float) -> object:
    """The bundled line's elements repeated (curves alternating) to about ``length_km``."""
    spec = bundled_spec()
    base = list(spec.elements)
    one = sum(float(e[1]) for e in base)
    reps = max(1, math.ceil(length_km * 1000.0 / one))
    els = []
    for r in range(reps):
        for e in base:
            if r % 2 and e[0] != "line":  # mirror every other block: the line stays bounded
                els.append((e[0], e[1], *(-float(v) for v in e[2:])))
            else:
                els.append(e)
    total = one * reps
    sta0 = spec.sta_start
    pvis = [(sta0, 95.0, "pvi", 0.0)]
    k = 1
    while 700.0 * k < total - 400.0:
        pvis.append((sta0 + 700.0 * k, 95.0 + (4.0 if k % 2 else 0.0), "para", 200.0))
        k += 1
    pvis.append((sta0 + total, 95.0 + (4.0 if k % 2 else 0.0), "pvi", 0.0))
    cant = []
    u = 0.0
    for e in els:
        if e[0] == "arc":
            sgn = "ccw" if float(e[2]) > 0 else "cw"
            cant += [(sta0 + u, 0.08, sgn), (sta0 + u + float(e[1]), 0.08, sgn)]
        elif e[0] == "line":
            cant += [(sta0 + u, 0.0, ""), (sta0 + u + float(e[1]), 0.0, "")]
        u += float(e[1])
    spec.elements = els
    spec.pvis = pvis
    spec.cant = cant
    spec.equations = ()
    return spec


def postprocess_on_design(**noise: float) -> dict[str, float]:
    """Simulate a trolley-surveyed run on the bundled design, post-process it with the design
    model (Python API) and score it: design floor, best method, survey-point floor (m)."""
    from rail_localization import replay
    from rail_localization.design import load_design_alignment
    from rail_localization.design.truth import DesignTruth
    from rail_localization.nodes.simulate import write_bag, write_track_file
    from rail_localization.params import settings_from_values
    from rail_localization.simulation import SimulationConfig, simulate
    from rail_localization.track import Landmark

    cfg = Path(__file__).resolve().parents[1] / "config" / "design_line.xml"
    design = load_design_alignment(cfg, geoid_undulation=N)
    truth = DesignTruth(design)
    c = SimulationConfig(
        survey_model="trolley",
        line_length=truth.left_length,
        start_distance=100.0,
        forward_distance=300.0,
        **noise,  # type: ignore[arg-type]
    )
    run = simulate(c, alignment=truth)
    sv = run.survey
    lms = [Landmark(id=i, position=p) for i, p in zip(sv.landmark_ids, sv.landmarks, strict=True)]
    track = design.build(landmarks=lms)
    with tempfile.TemporaryDirectory() as tmp:
        write_bag(run, Path(tmp) / "bag")
        survey_path = write_track_file(run, Path(tmp) / "survey.yaml")
        settings = settings_from_values(
            dict(
                track_file=str(survey_path),
                wheel_radius=c.wheel_radius,
                ticks_per_revolution=c.ticks_per_revolution,
                wheelbase=c.wheelbase,
                initial_track_distance=float(track.project(run.truth.positions[0])),
            )
        )
        rep = replay.process_bag(Path(tmp) / "bag", Path(tmp) / "out", settings, track=track)
        survey_floor = replay.model_floor_rms(
            (run.truth.stamps, run.truth.positions, run.truth.quaternions),
            load_track(survey_path),
            settings.pipeline,
        )
    assert rep.summary is not None
    return {
        "floor": float(rep.summary["model_floor_rms_m"]),
        "best": min(float(m["position_rms_m"]) for m in rep.summary["methods"].values()),
        "survey_floor": float(survey_floor),
    }


def _per_call(fn, args, repeat: int) -> float:  # type: ignore[no-untyped-def]
    best = math.inf
    for _ in range(3):
        t0 = time.perf_counter()
        for a in args[:repeat]:
            fn(a)
        best = min(best, (time.perf_counter() - t0) / repeat)
    return best


def run(*, quick: bool = False) -> dict[str, float]:
    out: dict[str, float] = {}
    km = 5.0 if quick else 20.0
    with tempfile.TemporaryDirectory() as tmp:
        xml = write_landxml(long_spec(km), Path(tmp) / "long.xml")  # type: ignore[arg-type]
        times = []
        for _ in range(1 if quick else 3):
            t0 = time.perf_counter()
            track = load_design(xml, geoid_undulation=N)
            times.append(time.perf_counter() - t0)
        out["design_length_km"] = track.length / 1000.0
        out["design_load_s"] = min(times)
        out["design_samples"] = float(len(track.left.s_knots))
        d = track.design
        u = np.linspace(0.0, d.length, 20001 if quick else 100001)
        left, right = d.rails_ecef(u)
        err = max(
            float(np.max(np.asarray(track.left.closest(left).distance))),
            float(np.max(np.asarray(track.right.closest(right).distance))),
        )
        out["design_rail_max_error_mm"] = err * 1e3
        # baseline: a survey-point model of the same line (points every 5 m)
        us = np.arange(0.0, d.length, 5.0)
        sl, sr = d.rails_ecef(us)
        ypath = Path(tmp) / "survey.yaml"
        write_track(ypath, left=sl, right=sr)
        t0 = time.perf_counter()
        survey = load_track(ypath)
        out["survey_5m_load_s"] = time.perf_counter() - t0
    rng = np.random.default_rng(0)
    n = 500 if quick else 5000
    s = np.sort(rng.uniform(10.0, track.length - 10.0, n))
    t_design = _per_call(lambda v: track.left.position_tangent(float(v)), s, n)
    t_survey = _per_call(lambda v: survey.left.position_tangent(float(v)), s, n)
    out["design_position_tangent_us"] = t_design * 1e6
    out["survey_position_tangent_us"] = t_survey * 1e6
    pts = track.position(s) + rng.normal(0.0, 0.05, (n, 3))
    t_dp = _per_call(lambda p: track.project(p), pts, min(n, 1000))
    t_sp = _per_call(lambda p: survey.project(p), pts, min(n, 1000))
    out["design_project_us"] = t_dp * 1e6
    out["survey_project_us"] = t_sp * 1e6
    out["design_load_met"] = float(out["design_load_s"] <= 2.0 and km >= 20.0)
    out["design_rails_1mm_met"] = float(out["design_rail_max_error_mm"] <= 1.0)
    out["design_update_cost_met"] = float(t_design <= 1.5 * t_survey and t_dp <= 1.5 * t_sp)
    if not quick:  # accuracy on the design line (about a minute per run)
        r = postprocess_on_design()
        out["design_e2e_floor_mm"] = r["floor"] * 1e3
        out["design_e2e_best_mm"] = r["best"] * 1e3
        out["design_e2e_survey_point_floor_mm"] = r["survey_floor"] * 1e3
        out["design_e2e_floor_met"] = float(r["floor"] <= 0.002)
        precise = postprocess_on_design(landmark_sigma=0.0005, range_sigma=0.001, angle_sigma=1e-4)
        out["design_e2e_best_precise_landmarks_mm"] = precise["best"] * 1e3
    return out


if __name__ == "__main__":
    for k, v in sorted(run(quick="--quick" in sys.argv).items()):
        print(f"{k:32s} {v:.4g}")
