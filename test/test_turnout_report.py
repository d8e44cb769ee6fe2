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
    assert "3 wrong decisions (uncorrected 1" in text
    assert "With a fix within 100 m after the toe (32 passages" in text
    assert "with a fix within 100 m after the switch 100 % met" in text
    assert report.turnout_table({"shape_seeds": 3}) == []
