"""Issue 15 benchmark: the branch at a facing turnout from the two wheel encoders alone.

``run(quick=False)`` simulates passages (``network.turnout_sim``) through every standard
turnout (``network.turnout``: 190-1:9, 300-1:9, 500-1:12, 760-1:14, left and right), half of
them on the diverging leg, with the simulator's default radius error (0.3 %) and a
right/left mismatch drawn per trolley within ±0.3 %, its slip episodes (4 per 440 m), encoder
quantisation and rail-path noise, speeds U(1, 4) m/s at 50 Hz, and a toe position error of
N(0, 0.3 m). Each of ``TROLLEYS`` trolleys first calibrates its scale ratio
(``branch.WheelScaleEstimator``) over twice 90 m out and back (360 m); every passage starts
from that calibration and goes on learning on its 20 m approach. Scores as Heirich's track
selectivity: the share of passages whose first decision (``p ≥ 0.999``) is the true leg
within D m after the toe (15 m for R ≤ 300 m, 30 m for R ≥ 500 m), the distance to the
decision, the share of distance on a wrong track (the most probable leg wrong) past the
turnout's own length, every wrong decision's distance to its correction (≤ 50 m). Baseline
in the same run: every second passage again without the per-wheel calibration (ratio
fixed at 1, ``turnout_uncalibrated_*``).
Trailing moves are certain from the topology (one successor): checked on every layout.
Stress (``turnout_stress_*``, a quarter as many passages, calibrated): 5× the slip rate.

:func:`pipeline_passages` (``turnout_pipeline_*``, also part of :func:`run`): the same kind
of passages through the real ``NetworkPipeline`` on encoders only (the branch stage inside
the tracker, the scale ratio learnt on a 120 m approach, no prior calibration), ``PIPE_PASSAGES``
(1024) of them, drawn first as a plan (:func:`pipeline_plan`, seeded) and run on ``WORKERS``
processes (:func:`pipeline_passage` is a pure function of its plan entry, so the figures do
not depend on the worker count). Decision metrics on all of them as in :func:`run`: correct =
decided, p ≥ 0.999, on the true leg within D m and never wrong past D m; every change of the
decided leg, the wrong ones' distance to correction; the distance with the best hypothesis
off the true leg past the turnout's own length. The tracker's own wheel-difference term alone
is the baseline in the same run (on a quarter of the passages). On the first
``PIPE_POSE_PASSAGES`` (128) the 6-DoF pose through the turnout (toe − 5 m … toe + 60 m)
against the single-track floor: a single-track ``Pipeline`` on one track model of the
approach and the true leg (the same surveyed points), the same encoder messages; both against
the true pose on the network's models. Live: the network pose as published (while undecided:
weighted over the legs, ``NetworkPoseBuilder``); in the same run the best leg alone
(``turnout_pose_best_*``, the pose before) and equal weight per leg (``turnout_pose_mid_*``),
the share of undecided samples whose cross-track error is within 3σ of the pose covariance,
and a diagnostic split by the passages with a simulated slip episode within D m of the toe.
Post-processed (``turnout_pose_smoothed_*``): the network's ``smoothed`` method
(``network.offline.along_path`` + ``method_trajectory`` on the pipeline's recording, as
``postprocess`` computes it) against the single track's RTS smoother
(``smoothing.rts_smoother`` on its recording, ``turnout_pose_single_smoothed_*``) and against
the single track's live pose; the share of passages whose smoothed path is the approach then
the true leg, and the worst passage.

:func:`fix_passages` (``turnout_pipeline_fix_*``, also part of :func:`run`): pipeline
passages with one landmark fix or GNSS fixes within 100 m after the toe.
"""

from __future__ import annotations

import copy
import functools
import math
import multiprocessing
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rail_localization.network.branch import WheelScaleEstimator
from rail_localization.network.pipeline import NetworkPipeline
from rail_localization.network.turnout import STANDARD_TURNOUTS, facing_legs, turnout_layout
from rail_localization.network.turnout_sim import (
    BranchOutcome,
    PassageConfig,
    facing_route,
    run_facing,
    simulate_passage,
)
from rail_localization.odometry import TwoWheelCombiner
from rail_localization.pipeline import Pipeline, PipelineConfig
from rail_localization.pose import quaternion_from_rows
from rail_localization.track import track_from_points

BEFORE, AFTER = 20.0, 75.0  # m of the passage before / after the toe
TOE_SIGMA = 0.3  # m, 1σ of the dead-reckoned position at the toe
TROLLEYS = 20
MISMATCH = 0.003  # right/left radius mismatch drawn within ±0.3 %
CORRECTION_LIMIT = 50.0  # m
STRESS_SLIP = 5.0  # × the simulator's slip rate in the stress passages
PIPE_BEFORE, PIPE_AFTER = 120.0, 60.0  # m before / after the toe in pipeline_passages
PIPE_PASSAGES = 1024  # facing passages through NetworkPipeline (a multiple of 16)
PIPE_POSE_PASSAGES = 128  # ... of them (the first) with the pose comparison
WORKERS = 2  # processes for pipeline_passages (the figures do not depend on it)
FIX_PASSAGES = 32  # ... of them with a fix after the toe (a multiple of 32)
FIX_AFTER = 100.0  # m after the toe in fix_passages: a fix somewhere in it
FIX_WINDOW = (10.0, 90.0)  # m after the toe: where the one landmark fix is drawn


def _limit(radius: float) -> float:
    return 15.0 if radius <= 300.0 else 30.0


def _calibrate(models, cfg: PassageConfig, seed: int) -> WheelScaleEstimator:  # type: ignore[no-untyped-def]
    sc = WheelScaleEstimator()
    route = [("straight", 0.0, 90.0), ("straight", 90.0, 0.0)] * 2
    p = simulate_passage(models, route, cfg, seed=seed)
    comb = TwoWheelCombiner(slip_threshold=0.01, quantisation=2.0 * cfg.resolution)
    for dl, dr in zip(p.d_left.tolist(), p.d_right.tolist(), strict=True):
        sc.update(dl, dr, 1.0, usable=not comb.combine(dl, dr, p.dt)[1])
    sc.close()
    return sc


def run(*, quick: bool = False) -> dict[str, float]:
    n_pass = 200 if quick else 1000
    trolleys = 5 if quick else TROLLEYS
    rng = np.random.default_rng(15)
    layouts = {
        (n, h): turnout_layout(n, h, approach=40.0, leg=100.0)
        for n in STANDARD_TURNOUTS
        for h in ("left", "right")
    }
    models = {k: v.models() for k, v in layouts.items()}
    keys = sorted(layouts)
    # trolleys: their radius errors and calibrations
    fleet = []
    for t in range(trolleys):
        mism = float(rng.uniform(-MISMATCH, MISMATCH))
        base = PassageConfig(right_radius_error=PassageConfig().radius_error + mism)
        fleet.append((base, _calibrate(models[keys[0]], base, seed=1000 + t)))
    cal_err = [
        abs(sc.ratio - (1 + base.radius_error) / (1 + float(base.right_radius_error or 0.0)))
        for base, sc in fleet
    ]
    out: dict[str, float] = {
        "turnout_passages": float(n_pass),
        "turnout_calibration_ratio_error_max": float(max(cal_err)),
        "turnout_calibration_met": float(max(cal_err) <= 5e-4),
    }
    rows: dict[str, list[tuple[BranchOutcome, float]]] = {"cal": [], "raw": []}
    by_type: dict[str, list[BranchOutcome]] = {n: [] for n in STANDARD_TURNOUTS}
    t0 = time.perf_counter()
    for i in range(n_pass):
        key = keys[i % len(keys)]
        lay, ms = layouts[key], models[key]
        truth = "diverging" if (i // len(keys)) % 2 else "straight"
        base, sc = fleet[int(rng.integers(trolleys))]
        speed = float(rng.uniform(1.0, 4.0))
        cfg = PassageConfig(
            speed=speed,
            radius_error=base.radius_error,
            right_radius_error=base.right_radius_error,
        )
        p = simulate_passage(ms, facing_route(ms, truth, before=BEFORE, after=AFTER), cfg, seed=i)
        toe_error = float(rng.normal(0.0, TOE_SIGMA))
        modes = [("cal", copy.deepcopy(sc))] + ([("raw", None)] if i % 2 == 0 else [])
        for mode, scale in modes:
            o = run_facing(
                p,
                ms,
                truth,
                toe_route=BEFORE,
                turnout_length=lay.kind.length,
                toe_error=toe_error,
                s_sigma=TOE_SIGMA,
                scale=scale,
                quantisation=2.0 * cfg.resolution,
            )
            rows[mode].append((o, lay.kind.radius))
            if mode == "cal":
                by_type[lay.kind.name].append(o)
    out["turnout_run_s"] = time.perf_counter() - t0
    # stress: 5× the slip rate, calibrated (what makes wrong decisions and corrections)
    rows["stress"] = []
    for i in range(n_pass // 4):
        key = keys[i % len(keys)]
        lay, ms = layouts[key], models[key]
        truth = "diverging" if (i // len(keys)) % 2 else "straight"
        base, sc = fleet[int(rng.integers(trolleys))]
        cfg = PassageConfig(
            speed=float(rng.uniform(1.0, 4.0)),
            radius_error=base.radius_error,
            right_radius_error=base.right_radius_error,
            slip_per_m=STRESS_SLIP * PassageConfig().slip_per_m,
        )
        route = facing_route(ms, truth, before=BEFORE, after=AFTER)
        p = simulate_passage(ms, route, cfg, seed=100_000 + i)
        o = run_facing(
            p,
            ms,
            truth,
            toe_route=BEFORE,
            turnout_length=lay.kind.length,
            toe_error=float(rng.normal(0.0, TOE_SIGMA)),
            s_sigma=TOE_SIGMA,
            scale=copy.deepcopy(sc),
            quantisation=2.0 * cfg.resolution,
        )
        rows["stress"].append((o, lay.kind.radius))
    out["turnout_stress_passages"] = float(len(rows["stress"]))
    for mode, prefix in (
        ("cal", "turnout"),
        ("raw", "turnout_uncalibrated"),
        ("stress", "turnout_stress"),
    ):
        res = rows[mode]
        ok = [o.correct_within(_limit(r)) for o, r in res]
        small = [o.correct_within(15.0) for o, r in res if r <= 300.0]
        large = [o.correct_within(30.0) for o, r in res if r >= 500.0]
        out[f"{prefix}_correct_within_d_share"] = float(np.mean(ok))
        out[f"{prefix}_r_le_300_correct_15m_share"] = float(np.mean(small))
        out[f"{prefix}_r_ge_500_correct_30m_share"] = float(np.mean(large))
        dist = [o.first[2] for o, _ in res if o.first is not None]
        out[f"{prefix}_undecided"] = float(sum(o.first is None for o, _ in res))
        out[f"{prefix}_decision_distance_median_m"] = float(np.median(dist)) if dist else math.nan
        out[f"{prefix}_decision_distance_p95_m"] = (
            float(np.percentile(dist, 95)) if dist else math.nan
        )
        wrong = [w for o, _ in res for w in o.wrong_decisions]
        out[f"{prefix}_wrong_decisions"] = float(len(wrong))
        corr = [c for _, c in wrong]
        out[f"{prefix}_uncorrected"] = float(sum(not math.isfinite(c) for c in corr))
        finite = [c for c in corr if math.isfinite(c)]
        out[f"{prefix}_correction_distance_max_m"] = max(finite) if finite else 0.0
        outside = sum(o.outside for o, _ in res)
        out[f"{prefix}_wrong_track_share_outside"] = (
            sum(o.wrong_outside for o, _ in res) / outside if outside else 0.0
        )
    out["turnout_r_le_300_15m_met"] = float(out["turnout_r_le_300_correct_15m_share"] >= 0.995)
    out["turnout_r_ge_500_30m_met"] = float(out["turnout_r_ge_500_correct_30m_share"] >= 0.995)
    out["turnout_corrected_50m_met"] = float(
        out["turnout_uncorrected"] == 0
        and out["turnout_correction_distance_max_m"] <= CORRECTION_LIMIT
    )
    out["turnout_wrong_track_met"] = float(out["turnout_wrong_track_share_outside"] <= 1e-3)
    for name, res2 in by_type.items():
        tag = name.replace("-1:", "_1_")
        limit = _limit(STANDARD_TURNOUTS[name].radius)
        out[f"turnout_{tag}_correct_share"] = float(
            np.mean([o.correct_within(limit) for o in res2])
        )
        d = [o.first[2] for o in res2 if o.first is not None]
        out[f"turnout_{tag}_decision_median_m"] = float(np.median(d)) if d else math.nan
        out[f"turnout_{tag}_decision_max_m"] = float(np.max(d)) if d else math.nan
    # trailing: leaving either leg through the toe has one successor on every layout
    trailing = [
        facing_legs(lay.network(), leg, "first") == ["approach"]
        for lay in layouts.values()
        for leg in ("straight", "diverging")
    ]
    out["turnout_trailing_certain_share"] = float(np.mean(trailing))
    out.update(pipeline_passages(quick=quick))
    out.update(fix_passages(quick=quick))
    print(
        f"[bench turnout] {n_pass} passages (+ {len(rows['raw'])} uncalibrated)"
        f" in {out['turnout_run_s']:.1f} s",
        file=sys.stderr,
    )
    return out


def _angle_deg(q1: np.ndarray, q2: np.ndarray) -> float:
    """Angle (deg) between two unit quaternions (xyzw)."""
    d = abs(float(np.dot(q1, q2)))
    return math.degrees(2.0 * math.acos(min(d, 1.0)))


def _midway(tr, legs):  # type: ignore[no-untyped-def]
    """The alternative 'hold between the legs': equal weight per leg (within a leg by
    probability), (position, quaternion); (None, None) when decided."""
    from rail_localization.network.pipeline import weighted_pose

    if not legs:
        return None, None
    per_leg: dict[str, float] = {}
    for h in legs:
        per_leg[h.track] = per_leg.get(h.track, 0.0) + h.probability
    w = [h.probability / per_leg[h.track] for h in legs]
    tuples = [tr.pose_tuple(h) for h in legs]
    pos, quat, _ = weighted_pose(
        w,
        [t[:3] for t in tuples],
        [quaternion_from_rows(*t[3:12]) for t in tuples],
        np.zeros((len(legs), 6, 6)),
    )
    return pos, quat


_Layouts = tuple[dict[Any, Any], list[Any], dict[Any, Any], dict[Any, Any]]


def _pipeline_layouts(leg: float) -> _Layouts:
    """Every standard turnout and hand with ``leg`` m of legs after the toe: the layouts,
    their sorted keys, and their models and networks, built once per layout (immutable)."""
    layouts = {
        (k, h): turnout_layout(k, h, approach=PIPE_BEFORE + 5.0, leg=leg)
        for k in STANDARD_TURNOUTS
        for h in ("left", "right")
    }
    model_of = {k: lay.models() for k, lay in layouts.items()}
    net_of = {k: lay.network() for k, lay in layouts.items()}
    return layouts, sorted(layouts), model_of, net_of


POSE_TAGS = ("net", "best", "mid", "single", "smoothed", "single_smoothed")
_PIPE_CFG = PipelineConfig(wheel_radius=PassageConfig().wheel_radius, wheelbase=1.0)


@dataclass(frozen=True)
class PipePassage:
    """One passage of :func:`pipeline_passages`, drawn before any is run (the figures do not
    depend on the worker count): ``index`` (the simulator's seed), the layout ``key`` (type,
    hand), the true leg, the speed (m/s), the right wheel's radius error, and whether the
    tracker-term baseline (``baseline``) and the pose comparison (``pose``) run on it."""

    index: int
    key: tuple[str, str]
    truth: str
    speed: float
    right_radius_error: float
    baseline: bool
    pose: bool


def pipeline_plan(n: int, pose_n: int) -> list[PipePassage]:
    """The ``n`` passages of :func:`pipeline_passages`: every layout in turn, straight and
    diverging by rounds of layouts, the baseline on two rounds in eight, the pose comparison
    on the first ``pose_n``; speed and mismatch drawn in order from one seeded generator (the
    first ``pose_n`` are the passages of the 128-passage bench before)."""
    keys = sorted((k, h) for k in STANDARD_TURNOUTS for h in ("left", "right"))
    rng = np.random.default_rng(151)
    plan = []
    for i in range(n):
        rnd = i // len(keys)
        speed = float(rng.uniform(1.0, 4.0))
        mism = PassageConfig().radius_error + float(rng.uniform(-MISMATCH, MISMATCH))
        truth = ("straight", "diverging")[rnd % 2]
        plan.append(
            PipePassage(i, keys[i % len(keys)], truth, speed, mism, rnd % 8 < 2, i < pose_n)
        )
    return plan


@dataclass
class PipeResult:
    """One passage of :func:`pipeline_passages` (distances m past the true toe).

    ``correct``: decided (p ≥ 0.999) on the true leg within D m and never wrong past D m;
    ``decisions``: (leg, distance) at each change of the decided leg (the first is the
    decision); ``wrong_outside`` / ``outside``: m travelled with the best hypothesis off the
    true leg / in all, past the turnout's own length; ``baseline_correct``: the same with the
    tracker's own wheel term (None: not run); with the pose comparison, per tag of
    ``POSE_TAGS`` the (m, 3) errors of the compared samples (position m, cross-track m,
    orientation deg), the undecided samples' 3σ checks, a slip episode within D of the toe,
    and the tracks of the smoothed method's path."""

    index: int
    correct: bool
    decisions: tuple[tuple[str, float], ...]
    wrong_outside: float
    outside: float
    baseline_correct: bool | None = None
    toe_slip: bool = False
    errors: dict[str, np.ndarray] = field(default_factory=dict)
    within: dict[str, list[bool]] = field(default_factory=dict)
    smoothed_path: tuple[str, ...] = ()

    def wrong_decisions(self, truth: str) -> list[tuple[float, float]]:
        """Each decision for a wrong leg: (distance, distance to the next decision for
        ``truth``; inf if none)."""
        out = []
        for k, (leg, d) in enumerate(self.decisions):
            if leg != truth:
                nxt = next((e[1] for e in self.decisions[k + 1 :] if e[0] == truth), math.inf)
                out.append((d, nxt - d))
        return out


@functools.lru_cache(maxsize=1)
def _pipeline_world() -> tuple[dict[Any, Any], dict[Any, Any], dict[Any, Any], dict[Any, Any]]:
    """Layouts, models, networks and the single-track models (approach + one leg, the same
    surveyed points) of :func:`pipeline_passages`, built once per process."""
    layouts, _, model_of, net_of = _pipeline_layouts(PIPE_AFTER + 10.0)
    single_of = {
        (k, t): track_from_points(
            np.vstack([lay.legs["approach"].left, lay.legs[t].left[1:]]),
            np.vstack([lay.legs["approach"].right, lay.legs[t].right[1:]]),
            rail_head_distance=lay.gauge,
            source="approach+" + t,
        )
        for k, lay in layouts.items()
        for t in ("straight", "diverging")
    }
    return layouts, model_of, net_of, single_of


def _errors(pos: np.ndarray, quat: np.ndarray, ref: tuple[np.ndarray, ...]) -> list[float]:
    """[position error m, cross-track error m, orientation error deg] against ``ref`` =
    (true position, unit tangent, true quaternion)."""
    rp, tang, rq = ref
    err = np.asarray(pos, dtype=float) - rp
    cross = float(np.linalg.norm(err - float(err @ tang) * tang))
    return [float(np.linalg.norm(err)), cross, _angle_deg(np.asarray(quat), rq)]


def pipeline_passage(plan: PipePassage) -> PipeResult:
    """Run one passage of :func:`pipeline_passages` (a pure function of ``plan``)."""
    from rail_localization.network.offline import along_path, method_trajectory
    from rail_localization.smoothing import rts_smoother

    layouts, model_of, net_of, single_of = _pipeline_world()
    cfg = _PIPE_CFG
    key, truth = plan.key, plan.truth
    lay, models = layouts[key], model_of[key]
    pc = PassageConfig(speed=plan.speed, rate=25.0, right_radius_error=plan.right_radius_error)
    route = facing_route(models, truth, before=PIPE_BEFORE, after=PIPE_AFTER)
    p = simulate_passage(models, route, pc, seed=plan.index)
    a_len = models["approach"].length
    left = np.cumsum(p.d_left) / pc.wheel_radius
    right = np.cumsum(p.d_right) / pc.wheel_radius
    dt = round(p.dt * 1e9)
    past = p.route_distance - PIPE_BEFORE
    lim, length = _limit(lay.kind.radius), lay.kind.length
    single = None
    if plan.pose:
        single = Pipeline(single_of[(key, truth)], cfg, record=True)
        single.initialise(s=a_len - PIPE_BEFORE, sigma=0.05, stamp_ns=0)
        single.on_joint_state(0, 0.0, 0.0)
    res = PipeResult(plan.index, False, (), 0.0, 0.0)
    rows: dict[str, list[list[float]]] = {t: [] for t in POSE_TAGS}
    refs: list[tuple[int, tuple[np.ndarray, ...]]] = []  # (step, truth) of the compared samples
    for branch in (True, False) if plan.baseline else (True,):
        pose = branch and single is not None
        pipe = NetworkPipeline(net_of[key], cfg, branch_evidence=branch, record=pose)
        pipe.initialise(track="approach", s=a_len - PIPE_BEFORE, sigma=0.05, facing=1, stamp_ns=0)
        pipe.on_joint_state(0, 0.0, 0.0)
        tr = pipe.tracker
        good = True
        decisions: list[tuple[str, float]] = []
        wrong = outside = 0.0
        prev = -PIPE_BEFORE
        for j in range(len(left)):
            x = pipe.on_joint_state((j + 1) * dt, float(left[j]), float(right[j]))
            assert x is not None
            d = float(past[j])
            if d >= lim and x.track != truth:
                good = False
            decided = x.track != "approach" and x.probability >= 0.999
            if decided and (not decisions or decisions[-1][0] != x.track):
                decisions.append((x.track, d))
            if d > length:  # the best hypothesis off the true leg past the turnout
                step = d - max(prev, length)
                outside += step
                wrong += step if x.track != truth else 0.0
            prev = d
            if not pose:
                continue
            assert single is not None
            s1 = single.on_joint_state((j + 1) * dt, float(left[j]), float(right[j]))
            if d < -5.0 or s1 is None:
                continue
            on = p.track[j]
            ref = tr.pose_on(
                tr.view(on, 1), float(p.s[j]), "approach" if on != "approach" else None
            )
            tang = np.array(ref[12:15])
            truth_pose = (
                np.array(ref[:3]),
                tang / np.linalg.norm(tang),
                np.array(quaternion_from_rows(*ref[3:12])),
            )
            refs.append((j, truth_pose))
            bp = tr.pose_tuple(tr.best)  # the best hypothesis alone (the old pose)
            net, one = pipe.pose(), single.pose()
            assert net is not None and one is not None and pipe.branch is not None
            best_q = np.array(quaternion_from_rows(*bp[3:12]))
            mid_p, mid_q = _midway(tr, pipe.branch.leg_hypotheses(tr))
            if mid_p is None:
                mid_p, mid_q = np.array(bp[:3]), best_q
            res.toe_slip = res.toe_slip or bool(p.slipping[j] and 0.0 <= d <= lim)
            b_cov = pipe.poses.covariance.build(bp, tr.best.variance)
            for tag, e_pos, cov in (("net", net.position, net.covariance), ("best", bp, b_cov)):
                ec = np.asarray(e_pos[:3]) - truth_pose[0]
                ec = ec - float(ec @ truth_pose[1]) * truth_pose[1]
                size = float(np.linalg.norm(ec))
                var = float(ec @ cov[:3, :3] @ ec) / size**2 if size > 0.0 else 0.0
                if pipe.leg_probabilities:  # only while undecided (the spread matters)
                    res.within.setdefault(tag, []).append(size <= 3.0 * math.sqrt(max(var, 0.0)))
            for tag, e_pos, e_q in (
                ("net", net.position, net.quaternion),
                ("best", np.array(bp[:3]), best_q),
                ("mid", mid_p, mid_q),
                ("single", one.position, one.quaternion),
            ):
                rows[tag].append(_errors(e_pos, e_q, truth_pose))
        # correct: decided (p ≥ 0.999) on the true leg within D m, never wrong past D m
        # (a 50/50 tie never decided is not correct, whichever leg sorts first)
        first = decisions[0] if decisions else None
        good = good and first is not None and first[0] == truth and first[1] <= lim
        if not branch:
            res.baseline_correct = good
            continue
        res.correct, res.decisions = good, tuple(decisions)
        res.wrong_outside, res.outside = wrong, outside
        if pose:  # the post-processed poses of the same data, at the compared samples
            assert single is not None
            rec, srec = pipe.recording, single.recording
            assert rec is not None and srec is not None
            path = along_path(tr, rec, cfg, fixes=True, method="smoothed")
            sm = method_trajectory(tr, path, pipe.poses.covariance)
            want = np.array([(j + 1) * dt for j, _ in refs], dtype=np.int64)
            k_net = np.searchsorted(np.asarray(rec.stamps_ns, dtype=np.int64), want)
            assert np.array_equal(np.asarray(rec.stamps_ns)[k_net], want)
            s_rts, _ = rts_smoother(srec, single.track, cfg)
            k_one = np.searchsorted(np.asarray(srec.stamps_ns, dtype=np.int64), want)
            assert np.array_equal(np.asarray(srec.stamps_ns)[k_one], want)
            one_sm = single.solver.solve_batch(np.asarray(s_rts)[k_one], clamp=True)
            pos_sm, quat_sm = np.asarray(sm.positions), np.asarray(sm.quaternions)
            for n_ref, (_, truth_pose) in enumerate(refs):
                k = int(k_net[n_ref])
                rows["smoothed"].append(_errors(pos_sm[k], quat_sm[k], truth_pose))
                rows["single_smoothed"].append(
                    _errors(one_sm.positions[n_ref], one_sm.quaternions[n_ref], truth_pose)
                )
            res.smoothed_path = tuple(e.track for e in rec.final_lineage)
    if plan.pose:
        res.errors = {t: np.array(v, dtype=float).reshape(-1, 3) for t, v in rows.items()}
    return res


def _run_passages(plan: list[PipePassage], workers: int) -> list[PipeResult]:
    """:func:`pipeline_passage` on every passage of ``plan``, in order, on ``workers``
    processes (forked after the layouts are built: the children inherit them)."""
    if workers <= 1 or len(plan) < 2:
        return [pipeline_passage(x) for x in plan]
    _pipeline_world()
    ctx = multiprocessing.get_context("fork")
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        return list(pool.map(pipeline_passage, plan, chunksize=4))


def _mean(x: list[bool]) -> float:
    """The share of True in ``x`` (nan when empty)."""
    return float(np.mean(x)) if x else math.nan


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.asarray(x, dtype=float) ** 2))) if len(x) else math.nan


def pipeline_passages(
    *,
    quick: bool = False,
    n: int | None = None,
    pose_n: int | None = None,
    workers: int | None = None,
) -> dict[str, float]:
    """Facing passages through ``NetworkPipeline`` (encoders only), every layout, half
    diverging, 1–4 m/s at 25 Hz, a right/left mismatch within ±0.3 % learnt on the
    approach: the decision metrics on all ``n`` (default 16 quick, else ``PIPE_PASSAGES``),
    the branch stage vs the tracker's own wheel term on a quarter, the pose vs the
    single-track floor over the toe − 5 m … toe + 60 m on the first ``pose_n`` (default 16
    quick, else ``PIPE_POSE_PASSAGES``), live and post-processed (see the module docstring);
    on ``workers`` processes (default ``WORKERS``: the figures do not depend on it)."""
    n = n if n is not None else 16 if quick else PIPE_PASSAGES
    pose_n = min(n, pose_n if pose_n is not None else 16 if quick else PIPE_POSE_PASSAGES)
    plan = pipeline_plan(n, pose_n)
    t0 = time.perf_counter()
    results = _run_passages(plan, WORKERS if workers is None else workers)
    run_s = time.perf_counter() - t0
    layouts = _pipeline_world()[0]
    radius = {x.index: layouts[x.key].kind.radius for x in plan}
    truth = {x.index: x.truth for x in plan}
    first = {r.index: r.decisions[0] if r.decisions else None for r in results}
    dist = [f[1] for i, f in first.items() if f is not None and f[0] == truth[i]]
    base = [r.baseline_correct for r in results if r.baseline_correct is not None]
    wrong = [w for r in results for w in r.wrong_decisions(truth[r.index])]
    corr = [c for _, c in wrong]
    finite = [c for c in corr if math.isfinite(c)]
    outside = sum(r.outside for r in results)

    def within_d(r: PipeResult, d: float) -> bool:
        f = first[r.index]
        return r.correct and f is not None and f[1] <= d

    out: dict[str, float] = {
        "turnout_pipeline_passages": float(n),
        "turnout_pipeline_correct_share": float(np.mean([r.correct for r in results])),
        "turnout_pipeline_r_le_300_correct_15m_share": _mean(
            [within_d(r, 15.0) for r in results if radius[r.index] <= 300.0]
        ),
        "turnout_pipeline_r_ge_500_correct_30m_share": _mean(
            [within_d(r, 30.0) for r in results if radius[r.index] >= 500.0]
        ),
        "turnout_pipeline_undecided": float(sum(f is None for f in first.values())),
        "turnout_pipeline_wrong_decisions": float(len(wrong)),
        "turnout_pipeline_uncorrected": float(sum(not math.isfinite(c) for c in corr)),
        "turnout_pipeline_correction_distance_max_m": max(finite) if finite else 0.0,
        "turnout_pipeline_wrong_track_share_outside": (
            sum(r.wrong_outside for r in results) / outside if outside else 0.0
        ),
        "turnout_pipeline_tracker_term_passages": float(len(base)),
        "turnout_pipeline_tracker_term_correct_share": _mean(base),
        "turnout_pipeline_decision_median_m": float(np.median(dist)) if dist else math.nan,
        "turnout_pipeline_decision_max_m": float(np.max(dist)) if dist else math.nan,
        "turnout_pipeline_run_s": run_s,
        "turnout_pipeline_workers": float(WORKERS if workers is None else workers),
    }
    out["turnout_pipeline_r_le_300_15m_met"] = float(
        out["turnout_pipeline_r_le_300_correct_15m_share"] >= 0.995
    )
    out["turnout_pipeline_r_ge_500_30m_met"] = float(
        out["turnout_pipeline_r_ge_500_correct_30m_share"] >= 0.995
    )
    out["turnout_pipeline_corrected_50m_met"] = float(
        out["turnout_pipeline_uncorrected"] == 0
        and out["turnout_pipeline_correction_distance_max_m"] <= CORRECTION_LIMIT
    )
    out["turnout_pipeline_wrong_track_met"] = float(
        out["turnout_pipeline_wrong_track_share_outside"] <= 1e-3
    )
    out.update(_pose_figures([r for r in results if r.errors], truth))
    return out


def _pose_figures(results: list[PipeResult], truth: dict[int, str]) -> dict[str, float]:
    """The pose keys of :func:`pipeline_passages` from its pose passages."""
    out: dict[str, float] = {"turnout_pipeline_pose_passages": float(len(results))}
    if not results:
        return out
    err = {t: np.vstack([r.errors[t] for r in results]) for t in POSE_TAGS}
    for tag in POSE_TAGS:
        e = err[tag]
        for col, name, unit in (
            (0, "position", "m"),
            (1, "cross_track", "m"),
            (2, "orientation", "deg"),
        ):
            out[f"turnout_pose_{tag}_{name}_rms_{unit}"] = _rms(e[:, col])
            out[f"turnout_pose_{tag}_{name}_max_{unit}"] = float(np.max(e[:, col]))
    for name, unit in (("position", "m"), ("cross_track", "m"), ("orientation", "deg")):
        single = out[f"turnout_pose_single_{name}_rms_{unit}"]
        out[f"turnout_pose_{name}_rms_ratio"] = out[f"turnout_pose_net_{name}_rms_{unit}"] / single
        # post-processed: against the single track's post-processed pose and its live pose
        sm = out[f"turnout_pose_smoothed_{name}_rms_{unit}"]
        out[f"turnout_pose_smoothed_{name}_rms_ratio"] = (
            sm / out[f"turnout_pose_single_smoothed_{name}_rms_{unit}"]
        )
        out[f"turnout_pose_smoothed_vs_live_single_{name}_rms_ratio"] = sm / single
    single_cross = out["turnout_pose_single_cross_track_rms_m"]
    out["turnout_pose_best_leg_cross_track_rms_ratio"] = (
        out["turnout_pose_best_cross_track_rms_m"] / single_cross
    )
    out["turnout_pose_midway_cross_track_rms_ratio"] = (
        out["turnout_pose_mid_cross_track_rms_m"] / single_cross
    )
    for tag in ("net", "best"):
        checks = [c for r in results for c in r.within.get(tag, [])]
        out[f"turnout_pose_{tag}_cross_track_within_3sigma_share"] = (
            float(np.mean(checks)) if checks else math.nan
        )
    # diagnostic split (not the target): passages with a slip episode within D m of the toe
    out["turnout_pose_toe_slip_passages"] = float(sum(r.toe_slip for r in results))
    for part, keep in (("toe_slip", True), ("no_toe_slip", False)):
        sel = [r for r in results if r.toe_slip == keep]
        for t in ("net", "best", "single"):
            c = np.concatenate([r.errors[t][:, 1] for r in sel]) if sel else np.zeros(0)
            out[f"turnout_pose_{part}_{t}_cross_track_rms_m"] = _rms(c)
    # (a ratio only where the floor is not ~0: a straight true leg has no cross-track error)
    out["turnout_pose_no_toe_slip_cross_track_rms_ratio"] = (
        out["turnout_pose_no_toe_slip_net_cross_track_rms_m"]
        / out["turnout_pose_no_toe_slip_single_cross_track_rms_m"]
    )
    out["turnout_pose_within_2x_met"] = float(
        all(
            out[f"turnout_pose_{k}_rms_ratio"] <= 2.0
            for k in ("position", "cross_track", "orientation")
        )
    )
    # the post-processed path: on the true leg (approach, then the true leg) in every passage?
    out["turnout_pose_smoothed_true_leg_share"] = float(
        np.mean([r.smoothed_path == ("approach", truth[r.index]) for r in results])
    )
    worst = max(results, key=lambda r: _rms(r.errors["smoothed"][:, 1]))
    out["turnout_pose_smoothed_worst_passage"] = float(worst.index)
    out["turnout_pose_smoothed_worst_passage_cross_track_rms_m"] = _rms(
        worst.errors["smoothed"][:, 1]
    )
    out["turnout_pose_smoothed_worst_passage_single_cross_track_rms_m"] = _rms(
        worst.errors["single_smoothed"][:, 1]
    )
    out["turnout_pose_smoothed_within_2x_met"] = float(
        all(
            out[f"turnout_pose_smoothed_{k}_rms_ratio"] <= 2.0
            for k in ("position", "cross_track", "orientation")
        )
    )
    return out


def fix_passages(*, quick: bool = False, n: int | None = None) -> dict[str, float]:
    """Facing passages through ``NetworkPipeline`` as in :func:`pipeline_passages` (encoders
    as before, a 120 m approach), with a fix within ``FIX_AFTER`` m after the toe: every
    second group of layouts one landmark fix (an observed base_link position, σ 0.02 m, at
    U(10, 90) m after the toe, ``on_landmark_earth``), the others GNSS fixes at 1 Hz from the
    toe on (σ 0.05 m, ``on_navsat``). Correct: the true leg at p ≥ 0.999 at toe +
    ``FIX_AFTER`` m and no wrong track from the landmark fix on (GNSS: past D m after the
    toe, D as in :func:`run`). Twice: with the branch stage
    (``..._correct_share``, the target) and with no wheel-difference evidence at all
    (``..._fix_only_...``: the fix alone decides)."""
    from rail_localization.geodesy import ecef_to_lla
    from rail_localization.network.tracker import TrackerConfig

    n = n if n is not None else 8 if quick else FIX_PASSAGES
    rng = np.random.default_rng(152)
    cfg = PipelineConfig(wheel_radius=PassageConfig().wheel_radius, wheelbase=1.0)
    layouts, keys, model_of, net_of = _pipeline_layouts(FIX_AFTER + 10.0)
    ok: dict[str, list[bool]] = {"branch": [], "fix_only": []}
    kinds: dict[str, list[bool]] = {"landmark": [], "gnss": []}
    t0 = time.perf_counter()
    for i in range(n):
        key = keys[i % len(keys)]
        # every layout × leg × kind once per 4 layouts' rounds
        truth = ("straight", "diverging")[(i + i // len(keys)) % 2]
        kind = ("landmark", "gnss")[(i // 2 + i // (2 * len(keys))) % 2]
        lay = layouts[key]
        models = model_of[key]
        pc = PassageConfig(
            speed=float(rng.uniform(1.0, 4.0)),
            rate=25.0,
            right_radius_error=PassageConfig().radius_error
            + float(rng.uniform(-MISMATCH, MISMATCH)),
        )
        p = simulate_passage(
            models,
            facing_route(models, truth, before=PIPE_BEFORE, after=FIX_AFTER),
            pc,
            seed=5000 + i,
        )
        left = np.cumsum(p.d_left) / pc.wheel_radius
        right = np.cumsum(p.d_right) / pc.wheel_radius
        dt = round(p.dt * 1e9)
        past = p.route_distance - PIPE_BEFORE
        if kind == "landmark":
            at = float(rng.uniform(*FIX_WINDOW))
            steps = [int(np.searchsorted(past, at))]
            sigma = cfg.landmark_sigma
        else:
            every = max(1, round(1.0 / p.dt))
            first = int(np.searchsorted(past, 0.0))
            steps = list(range(first, len(past), every))
            sigma = cfg.gnss_sigma
        # wrong track counted from the landmark fix on, or (GNSS) past D m after the toe
        check_from = float(past[steps[0]]) if kind == "landmark" else _limit(lay.kind.radius)
        noise = rng.normal(0.0, sigma, size=(len(steps), 3))
        a_len = models["approach"].length
        net = net_of[key]
        for variant in ("branch", "fix_only"):
            tc = TrackerConfig(wheel_difference=variant == "branch")
            pipe = NetworkPipeline(net, cfg, tracker_config=tc)
            pipe.initialise(
                track="approach", s=a_len - PIPE_BEFORE, sigma=0.05, facing=1, stamp_ns=0
            )
            pipe.on_joint_state(0, 0.0, 0.0)
            good, k = True, 0
            x = None
            for j in range(len(left)):
                stamp = (j + 1) * dt
                x = pipe.on_joint_state(stamp, float(left[j]), float(right[j]))
                assert x is not None
                if k < len(steps) and j == steps[k]:
                    on = p.track[j]
                    tr = pipe.tracker
                    ref = tr.pose_on(
                        tr.view(on, 1), float(p.s[j]), "approach" if on != "approach" else None
                    )
                    obs = np.array(ref[:3]) + noise[k]
                    if kind == "landmark":
                        pipe.on_landmark_earth(stamp, obs, np.eye(3) * sigma**2)
                    else:
                        pipe.on_navsat(stamp, *ecef_to_lla(obs).reshape(3).tolist())
                    k += 1
                    x = pipe.sample()
                    assert x is not None
                if past[j] >= check_from and x.track != truth:
                    good = False
            assert x is not None
            good = good and x.track == truth and x.probability >= 0.999
            ok[variant].append(good)
            if variant == "branch":
                kinds[kind].append(good)
    out = {
        "turnout_pipeline_fix_after_switch_passages": float(n),
        "turnout_pipeline_fix_after_switch_correct_share": float(np.mean(ok["branch"])),
        "turnout_pipeline_fix_after_switch_landmark_correct_share": float(
            np.mean(kinds["landmark"])
        ),
        "turnout_pipeline_fix_after_switch_gnss_correct_share": float(np.mean(kinds["gnss"])),
        "turnout_pipeline_fix_only_correct_share": float(np.mean(ok["fix_only"])),
        "turnout_pipeline_fix_after_switch_run_s": time.perf_counter() - t0,
    }
    out["turnout_pipeline_fix_after_switch_correct_share_100_met"] = float(
        out["turnout_pipeline_fix_after_switch_correct_share"] == 1.0
    )
    return out


if __name__ == "__main__":
    part = run
    if "--n" in sys.argv:  # a passage count for --pipeline / --fix (timing, not the bench)
        count = int(sys.argv[sys.argv.index("--n") + 1])
        PIPE_PASSAGES = FIX_PASSAGES = count
    if "--pipeline" in sys.argv:
        part = pipeline_passages
    elif "--fix" in sys.argv:
        part = fix_passages
    for k, v in sorted(part(quick="--quick" in sys.argv).items()):
        print(f"{k:52s} {v:.4g}")
