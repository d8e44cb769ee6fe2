"""The simulated network survey never writes a cross-section the loader's gauge check
refuses: off-gauge cross-sections are redrawn (`network.generate.survey_network`)."""

from __future__ import annotations

import numpy as np

from rail_localization.network.generate import (
    KINDS,
    REDRAW_GAUGE_FRACTION,
    SurveyOptions,
    generate,
    survey_network,
)
from rail_localization.track.constants import GAUGE_TOLERANCE


def test_surveyed_gauge_within_the_redraw_limit_and_noise_kept() -> None:
    limit = REDRAW_GAUGE_FRACTION * GAUGE_TOLERANCE
    nets = {kind: generate(kind) for kind in KINDS}
    dev, errors = [], []
    for seed in range(40):
        rng = np.random.default_rng(seed)
        for net in nets.values():
            sv = survey_network(net, SurveyOptions(landmark_spacing=0.0), rng)
            for t in net.tracks:
                left, right = sv.rails[t.id]
                dev.append(np.abs(np.linalg.norm(left - right, axis=1) - net.gauge))
                n = len(left)
                v = t.u_of_s_left(np.linspace(0.0, t.length, n))
                v[0], v[-1] = 0.0, t.ulen
                true_left, _ = t.rails_ecef(v)
                errors.append(left - true_left)
    d = np.concatenate(dev)
    assert d.max() <= limit
    # without the redraw, 2 cm per axis on each rail gives a gauge error of σ 2.8 cm: over
    # this many cross-sections some are beyond 8 cm; the noise itself stays ~2 cm per axis
    e = np.concatenate(errors)
    assert len(d) > 2000
    assert 0.019 < float(np.std(e)) < 0.021
