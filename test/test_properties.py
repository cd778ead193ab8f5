"""Property-based: any input sequence gives finite states bounded by the track speeds.

The bound is 1.2 max|u| plus the integrator's absolute tolerance (2e-5 m/s per sub-step): for
track speeds of micrometres per second the solution is only defined to that tolerance.
"""
from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from trackdyn_odom.model.models import DynamicsModel
from trackdyn_odom.model.parameters import Parameters

PARAMS = Parameters()
speeds = st.floats(min_value=-5.0, max_value=5.0, allow_nan=False)
segments = st.lists(st.tuples(speeds, speeds, st.integers(min_value=1, max_value=150)),
                    min_size=1, max_size=12)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(segments, st.sampled_from([0.3, 1.0]))
def test_random_inputs_stay_finite_and_bounded(segs, kappa):
    ul = np.concatenate([np.full(k, a) for a, _, k in segs])
    ur = np.concatenate([np.full(k, b) for _, b, k in segs])
    params = PARAMS if kappa == 1.0 else PARAMS.replace({"terrain.lateral_shear_ratio": kappa})
    m = DynamicsModel(params)
    out = m.run(ul, ur)
    assert np.all(np.isfinite(out))
    vmax = max(np.abs(ul).max(), np.abs(ur).max())
    atol = params.model.abs_tolerance_mps
    assert np.hypot(out[:, 3], out[:, 4]).max() <= 1.2 * vmax + atol
    assert m.counters["forced"] == 0
