"""Integrator accuracy: the 100 Hz solution against the same model with a 50x finer step."""
from __future__ import annotations

import numpy as np
import pytest

from trackdyn_odom.tools.simulation import scenarios
from trackdyn_odom.model.models import DynamicsModel

FINE = 50


@pytest.mark.parametrize("name", sorted(scenarios.ACCURACY_SCENARIOS))
def test_position_within_5mm_of_50x_finer_step_over_30s(sand, name):
    _, ul, ur = scenarios.ACCURACY_SCENARIOS[name](30.0, 100.0)
    coarse = DynamicsModel(sand, 100.0).run(ul, ur)
    fine = DynamicsModel(sand, 100.0 * FINE).run(np.repeat(ul, FINE),
                                                 np.repeat(ur, FINE))[FINE - 1::FINE]
    diff = np.hypot(*(coarse[:, :2] - fine[:, :2]).T)
    assert diff.max() < 5e-3, f"{name}: {diff.max() * 1000:.2f} mm"
    assert np.all(np.isfinite(coarse))


@pytest.mark.parametrize("seed", range(4))
def test_random_steps_other_seeds(sand, seed):
    _, ul, ur = scenarios.random_steps(30.0, seed=100 + seed)
    coarse = DynamicsModel(sand).run(ul, ur)
    fine = DynamicsModel(sand, 100.0 * FINE).run(np.repeat(ul, FINE),
                                                 np.repeat(ur, FINE))[FINE - 1::FINE]
    assert np.hypot(*(coarse[:, :2] - fine[:, :2]).T).max() < 5e-3


def test_symmetric_input_never_yaws(sand):
    _, u, _ = scenarios.start_stop(30.0)
    u = np.r_[u, np.full(300, -2.5), np.zeros(300)]     # and reversing, and stopping again
    out = DynamicsModel(sand).run(u, u)
    assert np.abs(out[:, 2]).max() < 1e-9
