"""Issue 17: along-track fixes from the track's shape in long tunnels without landmarks.

A 3570 m curved tunnel (straights, clothoids, arcs of 300–2000 m, an S-curve) and a
straight one of the same length, 150 m of open line at each end, one GNSS fix while
standing before the tunnel (and one after it), no landmark. ``fusion.AlongTrackFilter``
is driven by ``tunnel.localize_tunnel`` in three modes: dead reckoning (GNSS only),
encoders-only shape matching, encoders + MEMS gyro. Reported: the along-track error
2 km into the tunnel (mean |error| over seeds), the RMS inside the tunnel, and the share
of samples inside the tunnel with |error| ≤ 3σ. Targets: curved tunnel ≥ 3× (encoders)
and ≥ 5× (gyro) below dead reckoning at 2 km; straight tunnel no worse than dead
reckoning; ≥ 95 % inside 3σ. Quick mode: one seed (instead of four).

The same runs through the one ``pipeline.Pipeline`` (``tunnel.run_pipeline``:
``on_joint_state`` with int-ns stamps, ``on_imu``; ``shape_matching`` / ``use_imu`` on)
give the ``shape_pipeline_*`` figures, with the RTS smoother
(``smoothing.rts_smoother``) over the pipeline's recording (shape fixes included); quick
mode drives the pipeline on the curved tunnel with the gyro only (the harness and the
pipeline agree to ~10 µm, `test/test_pipeline_shape.py`), to stay short.

    python -m bench.bench_shape [--quick]
"""

from __future__ import annotations

import sys

import numpy as np

from rail_localization.smoothing import rts_smoother
from rail_localization.tunnel import TunnelConfig, localize_tunnel, run_pipeline, simulate_tunnel

MODES = ("dead_reckoning", "encoders", "imu")
PIPELINE_MODES = ("encoders", "imu")


def _pipeline_figures(r, mode: str, entry: float, k2: int, inside: np.ndarray) -> dict:
    """2 km error, in-tunnel squared errors and 3σ hits of the live pipeline and of the RTS
    smoother over its recording."""
    got = run_pipeline(r, mode)
    rec = got.pipeline.recording.freeze()
    on = np.isin(got.stamps_ns, rec.stamps_ns)  # samples after the initialisation
    s_rts, _ = rts_smoother(rec, got.pipeline.solver, got.pipeline.config)
    e = got.s - r.s_model
    e_rts = np.full(len(e), np.nan)
    e_rts[on] = s_rts - r.s_model[on]
    sel = inside & on
    return {
        "err2": abs(float(e[k2])),
        "err2_rts": abs(float(e_rts[k2])),
        "sq": list(e[sel] ** 2),
        "sq_rts": list(e_rts[sel] ** 2),
        "ins": list(np.abs(e[sel]) <= 3.0 * got.sigma[sel]),
        "fixes": sum(1 for f in got.fixes if f[3]),
    }


def run(*, quick: bool = False) -> dict[str, float]:
    """Figures per line and mode, the targets as ``*_met`` flags."""
    seeds = (0,) if quick else (0, 1, 2, 3)
    out: dict[str, float] = {}
    inside_all: list[float] = []
    pipe: dict[tuple[str, str], list[dict]] = {}
    for kind in ("curved", "straight"):
        err2: dict[str, list[float]] = {m: [] for m in MODES}
        sq: dict[str, list[float]] = {m: [] for m in MODES}
        ins: dict[str, list[float]] = {m: [] for m in MODES}
        ins1: dict[str, list[float]] = {m: [] for m in MODES}
        fix_in: dict[str, list[float]] = {m: [] for m in MODES}
        nfix: dict[str, int] = {m: 0 for m in MODES}
        for seed in seeds:
            r = simulate_tunnel(TunnelConfig(seed=seed, kind=kind))
            entry, exit_ = r.tunnel_model
            k2 = int(np.searchsorted(r.s_model, entry + 2000.0))
            inside = (r.s_model >= entry) & (r.s_model <= exit_)
            for mode in MODES:
                loc = localize_tunnel(r, mode)
                e = loc.s - r.s_model
                err2[mode].append(abs(float(e[k2])))
                sq[mode] += list(e[inside] ** 2)
                ins[mode] += list(np.abs(e[inside]) <= 3.0 * loc.sigma[inside])
                ins1[mode] += list(np.abs(e[inside]) <= loc.sigma[inside])
                fix_in[mode] += [abs(s - r.s_model[k]) <= 3.0 * sg for k, s, sg, _ in loc.fixes]
                nfix[mode] += sum(1 for f in loc.fixes if f[3])
            if kind == "curved" or not quick:
                for mode in ("imu",) if quick else PIPELINE_MODES:
                    figs = _pipeline_figures(r, mode, entry, k2, inside)
                    pipe.setdefault((kind, mode), []).append(figs)
        for mode in MODES:
            p = f"shape_{kind}_{mode}"
            out[f"{p}_error_2km_m"] = float(np.mean(err2[mode]))
            out[f"{p}_rms_m"] = float(np.sqrt(np.mean(sq[mode])))
            out[f"{p}_inside_3sigma"] = float(np.mean(ins[mode]))
            out[f"{p}_inside_1sigma"] = float(np.mean(ins1[mode]))
            if fix_in[mode]:
                out[f"{p}_fixes_inside_3sigma"] = float(np.mean(fix_in[mode]))
            out[f"{p}_fixes_per_run"] = nfix[mode] / len(seeds)
            inside_all += ins[mode]
        dr = out[f"shape_{kind}_dead_reckoning_error_2km_m"]
        for mode in ("encoders", "imu"):
            out[f"shape_{kind}_{mode}_gain_2km"] = dr / max(
                out[f"shape_{kind}_{mode}_error_2km_m"], 1e-9
            )
    for (kind, mode), runs in pipe.items():
        p = f"shape_pipeline_{kind}_{mode}"
        dr = out[f"shape_{kind}_dead_reckoning_error_2km_m"]
        out[f"{p}_error_2km_m"] = float(np.mean([x["err2"] for x in runs]))
        out[f"{p}_gain_2km"] = dr / max(out[f"{p}_error_2km_m"], 1e-9)
        out[f"{p}_rms_m"] = float(np.sqrt(np.mean([v for x in runs for v in x["sq"]])))
        out[f"{p}_inside_3sigma"] = float(np.mean([v for x in runs for v in x["ins"]]))
        out[f"{p}_fixes_per_run"] = float(np.mean([x["fixes"] for x in runs]))
        out[f"{p}_rts_error_2km_m"] = float(np.mean([x["err2_rts"] for x in runs]))
        out[f"{p}_rts_rms_m"] = float(np.sqrt(np.mean([v for x in runs for v in x["sq_rts"]])))
    if "shape_pipeline_curved_encoders_gain_2km" in out:
        out["shape_pipeline_curved_encoders_3x_met"] = float(
            out["shape_pipeline_curved_encoders_gain_2km"] >= 3.0
        )
    out["shape_pipeline_curved_imu_5x_met"] = float(
        out["shape_pipeline_curved_imu_gain_2km"] >= 5.0
    )
    out["shape_pipeline_rts_no_worse_met"] = float(
        all(
            out[f"shape_pipeline_{k}_{m}_rts_rms_m"] <= out[f"shape_pipeline_{k}_{m}_rms_m"]
            for k, m in pipe
        )
    )
    out["shape_curved_encoders_3x_met"] = float(out["shape_curved_encoders_gain_2km"] >= 3.0)
    out["shape_curved_imu_5x_met"] = float(out["shape_curved_imu_gain_2km"] >= 5.0)
    out["shape_straight_no_worse_met"] = float(
        min(out["shape_straight_encoders_gain_2km"], out["shape_straight_imu_gain_2km"]) >= 0.99
    )
    out["shape_inside_3sigma_95_met"] = float(
        min(v for k, v in out.items() if k.endswith("_inside_3sigma")) >= 0.95
    )
    out["shape_seeds"] = float(len(seeds))
    return out


def _table(res: dict[str, float]) -> str:
    lines = [
        "| tunnel | method | error 2 km in (mean over seeds) | vs dead reckoning | RMS in tunnel | "
        "inside 3σ (1σ) | shape fixes per run (inside their 3σ) |",
        "|---|---|---|---|---|---|---|",
    ]
    names = {
        "dead_reckoning": "dead reckoning",
        "encoders": "encoders-only matching",
        "imu": "encoders + gyro",
    }
    for kind in ("curved", "straight"):
        dr = res[f"shape_{kind}_dead_reckoning_error_2km_m"]
        for mode in MODES:
            p = f"shape_{kind}_{mode}"
            gain = dr / max(res[f"{p}_error_2km_m"], 1e-9)
            fin = res.get(f"{p}_fixes_inside_3sigma")
            fixes = f"{res[f'{p}_fixes_per_run']:.1f}" + (f" ({100 * fin:.0f} %)" if fin else "")
            lines.append(
                f"| {kind} | {names[mode]} | {res[f'{p}_error_2km_m']:.3f} m | {gain:.1f}× | "
                f"{res[f'{p}_rms_m']:.3f} m | {100 * res[f'{p}_inside_3sigma']:.1f} % "
                f"({100 * res[f'{p}_inside_1sigma']:.0f} %) | {fixes} |"
            )
    for kind in ("curved", "straight"):
        dr = res[f"shape_{kind}_dead_reckoning_error_2km_m"]
        for mode in PIPELINE_MODES:
            p = f"shape_pipeline_{kind}_{mode}"
            if f"{p}_error_2km_m" not in res:
                continue
            lines.append(
                f"| {kind} | Pipeline, {names[mode]} | {res[f'{p}_error_2km_m']:.3f} m | "
                f"{dr / max(res[f'{p}_error_2km_m'], 1e-9):.1f}× | {res[f'{p}_rms_m']:.3f} m | "
                f"{100 * res[f'{p}_inside_3sigma']:.1f} % | {res[f'{p}_fixes_per_run']:.1f} |"
            )
            lines.append(
                f"| {kind} | RTS over that recording | {res[f'{p}_rts_error_2km_m']:.3f} m | "
                f"{dr / max(res[f'{p}_rts_error_2km_m'], 1e-9):.1f}× | "
                f"{res[f'{p}_rts_rms_m']:.3f} m | – | – |"
            )
    return "\n".join(lines)


if __name__ == "__main__":
    results = run(quick="--quick" in sys.argv)
    print(_table(results))
    for k, v in sorted(results.items()):
        if k.endswith("_met"):
            print(f"{k:40s} {v:.0f}")
