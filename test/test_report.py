"""`bench/report.py`: the README's results section and parameter table are generated."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from bench import report
from rail_localization import params

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"


def _minimal() -> dict:
    return {
        "pose_update_us": 25.0,
        "reference_pose_update_us": 600.0,
        "pose_update_under_50us_met": 1.0,
        "postprocess_msgs_per_s": 30000.0,
        "bag_read_msgs_per_s": 60000.0,
        "postprocess_read_ratio_met": 0.0,
        "accuracy_default_survey_sigma_best_gain": 16.0,
        "accuracy_default_survey_sigma_smoothing_gain": 15.0,
        "accuracy_default_survey_sigma_dead_reckoning_position_rms_m": 0.378,
        "accuracy_default_survey_sigma_model_floor_rms_m": 0.023,
        "accuracy_default_survey_sigma_best_20x_met": 0.0,
        "quick": False,
        "failed_parts": [],
    }


def test_report_renders_ratios_and_targets_from_a_minimal_json() -> None:
    text = report.render(_minimal())
    assert "24.0× faster" in text  # 600 / 25, the same run's baseline
    assert "0.50× the baseline" in text  # 30 k / 60 k msg/s
    assert "30 k msg/s" in text and "60 k msg/s" in text
    assert "best ≥ 20× **missed**" in text
    assert "Targets met: 1 of 3. Missed: " in text and "Met: `pose_update_under_50us_met`." in text
    assert (
        "`postprocess_read_ratio_met`" in text
        and "`accuracy_default_survey_sigma_best_20x_met`" in text
    )
    # absent keys give no row
    assert "localizer" not in text


def test_report_renders_a_demo_summary() -> None:
    summary = {
        "methods": {
            "dead_reckoning": {
                "position_rms_m": 0.4,
                "position_max_m": 0.6,
                "orientation_max_deg": 0.9,
            },
            "rts": {"position_rms_m": 0.02, "position_max_m": 0.05, "orientation_max_deg": 0.8},
        },
        "model_floor_rms_m": 0.019,
    }
    text = report.render(None, summary)
    assert "| RTS smoother | 0.0200 | 0.0500 | 0.80 | 20.0× |" in text
    assert "0.0190" in text


def test_readme_replacement_keeps_the_rest(tmp_path: Path) -> None:
    readme = tmp_path / "README.md"
    readme.write_text(
        f"top\n{report.RESULTS_BEGIN}\nOLD-RESULTS\n{report.RESULTS_END}\nmiddle\n"
        f"{report.PARAMS_BEGIN}\nOLD-TABLE\n{report.PARAMS_END}\nbottom\n"
    )
    results = tmp_path / "bench_results.json"
    results.write_text(json.dumps(_minimal()))
    assert (
        report.main(
            ["--results", str(results), "--demo", str(tmp_path / "none"), "--readme", str(readme)]
        )
        == 0
    )
    text = readme.read_text()
    assert text.startswith("top\n") and "\nmiddle\n" in text and text.endswith("bottom\n")
    assert "OLD-RESULTS" not in text and "OLD-TABLE" not in text
    assert "24.0× faster" in text and "| `wheel_radius` |" in text
    with pytest.raises(ValueError):
        report.replace_between("no markers", report.RESULTS_BEGIN, report.RESULTS_END, "x")


def test_readme_has_the_markers() -> None:
    text = README.read_text()
    for marker in (
        report.RESULTS_BEGIN,
        report.RESULTS_END,
        report.PARAMS_BEGIN,
        report.PARAMS_END,
    ):
        assert text.count(marker) == 1, marker
    assert text.index(report.RESULTS_BEGIN) < text.index(report.RESULTS_END)


def test_readme_parameter_table_is_the_one_params_py_declares() -> None:
    """Regenerate with `python -m bench.report --readme README.md` when params.py changes."""
    text = README.read_text()
    i = text.index(report.PARAMS_BEGIN) + len(report.PARAMS_BEGIN)
    table = text[i : text.index(report.PARAMS_END)].strip()
    assert table == report.params_table().strip()
    for p in params.PARAMETERS:
        assert f"| `{p.name}` |" in table


def test_report_renders_the_design_demo_summary() -> None:
    design = {
        "design_file": "config/design_line.xml",
        "run": {"forward_distance": 300.0, "speed": 1.0},
        "tracks": {
            "design": {
                "model_floor_rms_m": 1e-7,
                "best_method": "smoothed",
                "best_position_rms_m": 0.00415,
                "best_position_max_m": 0.012,
            },
            "survey_points": {
                "model_floor_rms_m": 0.0157,
                "best_method": "rts",
                "best_position_rms_m": 0.0167,
                "best_position_max_m": 0.05,
            },
        },
    }
    text = report.render(None, None, design)
    assert "| design alignment | 0.0001 | `smoothed` | 4.2 | 12.0 |" in text
    assert "| survey points | 15.7000 | `rts` | 16.7 | 50.0 |" in text
    assert "300 m out and back at 1 m/s" in text


def test_report_renders_the_shape_rows_with_their_dead_reckoning_baseline() -> None:
    results = {
        "shape_curved_dead_reckoning_error_2km_m": 5.0,
        "shape_curved_dead_reckoning_rms_m": 5.1,
        "shape_pipeline_curved_encoders_error_2km_m": 0.25,
        "shape_pipeline_curved_encoders_gain_2km": 20.0,
        "shape_pipeline_curved_encoders_rts_error_2km_m": 0.1,
        "shape_pipeline_curved_encoders_rts_rms_m": 0.2,
        "shape_pipeline_curved_encoders_3x_met": 1.0,
        "shape_seeds": 4.0,
    }
    text = report.render(results)
    assert "| curved | dead reckoning | 5 m | 1× |" in text
    assert "| curved | `Pipeline`, encoders only | 0.25 m | 20× |" in text
    assert "| curved | RTS over that recording | 0.1 m | 50× | 0.2 m | – |" in text
    assert "Mean over 4 seeds" in text and "`Pipeline` encoders-only ≥ 3× met" in text
