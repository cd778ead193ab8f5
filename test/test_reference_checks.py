"""A pose reference the adaptation cannot use as it is — lagging more than it can measure, or
in other units — freezes the adaptation with a reason, offline and in the node alike."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from trackdyn_odom.tools.adaptation.adapt import (AdaptSettings, Adapter, outage_report,
                                                  refit_models)
from trackdyn_odom.tools.fitting.latency import shift_truth
from trackdyn_odom.tools.io.bagio import NS, read_bag
from trackdyn_odom.tools.simulation import scenarios
from trackdyn_odom.tools.simulation.scenario_bags import write_scenario_bag


@pytest.fixture(scope="module")
def drive(tmp_path_factory, sand):
    """100 s of random steps on the sand set (turning enough for the lag estimate)."""
    path = tmp_path_factory.mktemp("refdrive") / "bag"
    steps = scenarios.random_steps(100.0, 50.0, seed=4, max_speed_mps=3.0, hold_s=(1.0, 3.0))
    write_scenario_bag("refdrive", path, sand, "mcap", drive=steps)
    return read_bag(path), sand


def _scaled(data, factor: float):
    tr = data.truth
    return dataclasses.replace(data, truth=dataclasses.replace(
        tr, x_m=factor * tr.x_m, y_m=factor * tr.y_m, omega_radps=None))


def _window(data, start_s: float, seconds: float):
    """``seconds`` of the bag from ``start_s`` (all topics), as the adaptation's window."""
    from trackdyn_odom.tools.io.bagio import Samples

    first = min(int(data.left.t_ns[0]), int(data.right.t_ns[0]))
    a, b = first + int(start_s * NS), first + int((start_s + seconds) * NS)

    def cut(s):
        k = (s.t_ns >= a) & (s.t_ns <= b)
        return Samples(s.t_ns[k], s.u_mps[k])
    tr = data.truth
    k = (tr.t_ns >= a) & (tr.t_ns <= b)
    truth = dataclasses.replace(tr, t_ns=tr.t_ns[k], x_m=tr.x_m[k], y_m=tr.y_m[k],
                                yaw_rad=tr.yaw_rad[k], omega_radps=None)
    return dataclasses.replace(data, left=cut(data.left), right=cut(data.right), truth=truth,
                               start_ns=a, end_ns=b)


@pytest.mark.parametrize("fault", ["lag 2 s", "scale x2"])
def test_an_unusable_reference_freezes_the_adaptation_and_says_why(drive, fault):
    data, params = drive
    bad = shift_truth(data, -2.0) if fault == "lag 2 s" else _scaled(data, 2.0)
    window = _window(bad, 5.0, 60.0)
    out = refit_models(window, {"dynamics": params, "kinematic": params}, 100.0,
                       AdaptSettings())
    for o in out.values():
        assert o.frozen and not o.accepted and not o.pending, o.reason
        assert o.reason.startswith("adaptation frozen: ")
    reason = out["kinematic"].reason
    if fault == "lag 2 s":
        assert "lags the wheel speeds by 2.0 s" in reason and "1 s" in reason
        assert out["kinematic"].lag_beyond_s == pytest.approx(2.0, abs=0.05)
    else:
        from trackdyn_odom.tools.adaptation.adapt import distance_ratio

        ref_m, travel_m = distance_ratio(_window(data, 5.0, 60.0))
        assert f"ratio {2.0 * ref_m / travel_m:.2f}" in reason and "other units" in reason
    # the adapter: nothing counted, nothing switched, the fault kept until a usable window
    adapter = Adapter(params, 100.0, AdaptSettings())
    adapter.apply(out, int(window.end_ns))
    assert adapter.fault == reason and adapter.accepted == {"dynamics": 0, "kinematic": 0}
    assert adapter.rejected == {"dynamics": 0, "kinematic": 0}
    good = refit_models(_window(data, 5.0, 60.0), dict(adapter.params), 100.0,
                        AdaptSettings())
    assert not any(o.frozen for o in good.values())
    adapter.apply(good, int(window.end_ns))
    assert adapter.fault is None and adapter.lag_beyond_s is None


def test_a_reference_within_what_the_adaptation_measures_is_used(drive):
    """A lag inside max_lag_s is measured and removed, and a path up to the largest speed
    multiplier is slip: neither freezes."""
    data, params = drive
    for bad in (shift_truth(data, -0.5), _scaled(data, 1.3)):
        out = refit_models(_window(bad, 5.0, 60.0), {"kinematic": params}, 100.0,
                           AdaptSettings())
        assert not out["kinematic"].frozen, out["kinematic"].reason
    out = refit_models(_window(shift_truth(data, -0.5), 5.0, 60.0), {"kinematic": params},
                       100.0, AdaptSettings())
    assert out["kinematic"].lag_s == pytest.approx(0.5, abs=0.05)


@pytest.mark.parametrize("fault", ["lag 2 s", "scale x2"])
def test_replay_adapt_says_the_reference_froze_the_adaptation(drive, fault):
    """The offline twin (``replay --adapt --outage``) takes the same decisions and says
    them: no update accepted, a warning line with the reason."""
    data, params = drive
    bad = shift_truth(data, -2.0) if fault == "lag 2 s" else _scaled(data, 2.0)
    rep = outage_report(bad, params, 100.0, AdaptSettings(window_s=30.0, period_s=10.0),
                        80.0)
    adapt = rep["adaptation"]
    assert adapt["dynamics"]["accepted"] == adapt["kinematic"]["accepted"] == 0
    assert adapt["kinematic"]["frozen"] >= 3
    word = "lags the wheel speeds by 2.0 s" if fault == "lag 2 s" else "ratio 1."
    assert len(adapt["warnings"]) == 1 and word in adapt["warnings"][0], adapt["warnings"]
    assert np.isfinite(rep["models"]["kinematic_adaptive"]["mean_error_m"])
