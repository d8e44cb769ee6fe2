"""The turnout section of `bench/report.py` renders `bench_turnout`'s keys."""

from __future__ import annotations

from bench import report


def test_turnout_section_renders_rows_and_targets() -> None:
    results = {
        "turnout_passages": 1000.0,
        "turnout_correct_within_d_share": 0.998,
        "turnout_190_1_9_correct_share": 1.0,
        "turnout_190_1_9_decision_median_m": 2.3,
        "turnout_190_1_9_decision_max_m": 6.5,
        "turnout_760_1_14_correct_share": 0.99,
        "turnout_760_1_14_decision_median_m": 5.6,
        "turnout_760_1_14_decision_max_m": 31.0,
        "turnout_wrong_decisions": 2.0,
        "turnout_uncorrected": 0.0,
        "turnout_correction_distance_max_m": 12.0,
        "turnout_wrong_track_share_outside": 0.0004,
        "turnout_r_le_300_15m_met": 1.0,
        "turnout_r_ge_500_30m_met": 0.0,
        "turnout_stress_passages": 250.0,
        "turnout_stress_wrong_decisions": 3.0,
        "turnout_stress_uncorrected": 1.0,
        "turnout_pipeline_fix_after_switch_passages": 32.0,
        "turnout_pipeline_fix_after_switch_correct_share": 1.0,
        "turnout_pipeline_fix_only_correct_share": 0.97,
        "turnout_pipeline_fix_after_switch_correct_share_100_met": 1.0,
        "quick": False,
        "failed_parts": [],
    }
    text = report.render(results)
    assert "### Turnouts" in text
    assert "| R 190-1:9 | 15 m | 100 % | 2.3 m | 6.5 m |" in text
    assert "| R 760-1:14 | 30 m | 99 % | 5.6 m | 31 m |" in text
    assert "R ≥ 500 m ≥ 99.5 % within 30 m **missed**" in text
    assert "R ≤ 300 m ≥ 99.5 % within 15 m met" in text
    assert "Wrong decisions 2 (uncorrected 0, largest distance to correction 12 m)" in text
    assert "Stress, 250 passages at 5× the slip rate" in text
    assert "wrong decisions 3 (uncorrected 1" in text
    assert "With a fix within 100 m after the toe (32 passages" in text
    assert "with a fix within 100 m after the switch 100 % met" in text
    assert report.turnout_table({"shape_seeds": 3}) == []


def test_turnout_section_renders_the_pipeline_and_post_processed_pose() -> None:
    results = {
        "turnout_correct_within_d_share": 0.998,
        "turnout_pipeline_passages": 1024.0,
        "turnout_pipeline_pose_passages": 128.0,
        "turnout_pipeline_correct_share": 0.999,
        "turnout_pipeline_tracker_term_passages": 256.0,
        "turnout_pipeline_tracker_term_correct_share": 0.2,
        "turnout_pipeline_r_le_300_correct_15m_share": 1.0,
        "turnout_pipeline_r_ge_500_correct_30m_share": 0.998,
        "turnout_pipeline_wrong_decisions": 1.0,
        "turnout_pipeline_uncorrected": 0.0,
        "turnout_pipeline_wrong_track_share_outside": 0.0,
        "turnout_pose_net_cross_track_rms_m": 0.000554,
        "turnout_pose_single_cross_track_rms_m": 0.000164,
        "turnout_pose_cross_track_rms_ratio": 3.38,
        "turnout_pose_smoothed_cross_track_rms_m": 0.00017,
        "turnout_pose_single_smoothed_cross_track_rms_m": 0.000164,
        "turnout_pose_smoothed_cross_track_rms_ratio": 1.04,
        "turnout_pose_smoothed_position_rms_ratio": 0.98,
        "turnout_pose_smoothed_true_leg_share": 1.0,
        "turnout_pose_within_2x_met": 0.0,
        "turnout_pose_smoothed_within_2x_met": 1.0,
        "turnout_pipeline_r_ge_500_30m_met": 1.0,
        "quick": False,
        "failed_parts": [],
    }
    text = report.render(results)
    assert "Through `NetworkPipeline` (1 024 facing passages" in text
    assert "alone, on 256: 20 %" in text
    assert "R ≥ 500 m within 30 m 99.8 %" in text
    assert "(128 of these passages" in text
    assert "on the true leg in 100 % of the passages" in text
    assert "| cross-track RMS | 0.554 mm | 0.164 mm | 3.38× | 0.17 mm | 0.164 mm | 1.04× |" in text
    assert "pose within 2× the single track **missed**" in text
    assert "post-processed pose within 2× the single track met" in text
    assert "NetworkPipeline R ≥ 500 m within 30 m met" in text
