"""Fixed-rate stepping: silent intervals are one stale run, outages do not leak old speeds."""
from __future__ import annotations

import math
import time
import tracemalloc

import pytest

from trackdyn_odom.model.stepping import NS, FixedRateStepper

YEAR_NS = 365 * 24 * 3600 * NS


def feed(st, t0_s, t1_s, ul, ur, hz=50.0):
    n = int(round((t1_s - t0_s) * hz))
    for k in range(n):
        t = int(round((t0_s + k / hz) * NS))
        st.add_sample(t, 0, ul)
        st.add_sample(t, 1, ur)
    return int(round(t1_s * NS))


def test_a_year_of_silence_is_one_stale_run_in_constant_time_and_memory(sand):
    st = FixedRateStepper(sand, 100.0, 0.5)
    st.warm_up()
    end = feed(st, 0.0, 2.0, 1.0, 1.2)
    st.advance_to(end + NS)                       # past the input timeout: stale, pose held
    held = st.dynamics.pose
    tracemalloc.start()
    t0 = time.perf_counter()
    res = st.advance_to(end + YEAR_NS)
    elapsed = time.perf_counter() - t0
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert elapsed < 0.05 and peak < 1_000_000, (elapsed, peak)
    assert st.stale and res.steps == 0
    assert res.stale_steps == (YEAR_NS - NS) // st.dt_ns
    assert st.dynamics.pose == held                                  # held, not integrated
    # inputs again after the gap: odometry continues at its rate
    t = (end + YEAR_NS) / NS
    res = st.advance_to(feed(st, t, t + 1.0, 1.0, 1.0))
    assert res.became_fresh and res.steps >= 95


def test_first_step_after_an_outage_does_not_average_in_old_speeds(sand):
    """A pivot, 2 s of silence, then u_l == u_r: no heading change after the silence."""
    st = FixedRateStepper(sand, 100.0, 0.5)
    st.warm_up()
    end = feed(st, 0.0, 2.0, -1.0, 1.0)           # pivot
    st.advance_to(end)
    # 2 s of silence, then straight samples that do not fall on the step grid
    st.advance_to(end + 2 * NS)
    x, y, heading = st.dynamics.pose
    restart = end / NS + 2.0037
    st.advance_to(feed(st, restart, restart + 3.0, 1.0, 1.0))
    assert st.dynamics.pose[2] == pytest.approx(heading, abs=1e-9)
    assert math.hypot(st.dynamics.pose[0] - x, st.dynamics.pose[1] - y) > 2.0   # drove on


WARM_CHECK = r"""
import sys
from numba.core.registry import CPUDispatcher
from trackdyn_odom.model.parameters import Parameters
from trackdyn_odom.model.stepping import NS, FixedRateStepper

st = FixedRateStepper(Parameters(), 100.0, 0.5)
st.warm_up()
mods = [m for n, m in sys.modules.items() if n.startswith("trackdyn_odom.model")]
kernels = {f"{m.__name__}.{k}": v for m in mods for k, v in vars(m).items()
           if isinstance(v, CPUDispatcher)}
for name in ("covariance.propagate_kernel", "dynamics.dynamics_run", "kinematics.kinematic_run"):
    assert f"trackdyn_odom.model.{name}" in kernels, (name, sorted(kernels))
before = {k: len(v.signatures) for k, v in kernels.items()}
for k in range(200):
    st.add_sample(k * NS // 100, 0, 1.0)
    st.add_sample(k * NS // 100, 1, 1.4)
res = st.advance_to(2 * NS)
assert res.steps > 150, res
after = {k: len(v.signatures) for k, v in kernels.items()}
print([k for k in kernels if after[k] != before[k]])
"""


def test_warm_up_loads_every_kernel_a_step_uses():
    # a kernel first compiled inside a control cycle stalls the node for seconds on a cold
    # cache (inputs lost, the demo's dynamics error x8): warm_up must load all of them. A fresh
    # interpreter: a kernel gains its signature when first called, compiled or from the cache
    import subprocess
    import sys

    res = subprocess.run([sys.executable, "-c", WARM_CHECK], capture_output=True, text=True,
                         timeout=600)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "[]", f"compiled during the first step: {res.stdout}"


def test_the_published_state_is_each_models_pose_and_twist(sand):
    """The one-read state the node publishes is the models' pose + twist, bit for bit, fresh
    and stale; an overflowing step mean is refused as before (the checked path)."""
    st = FixedRateStepper(sand, 100.0, 0.5)
    now = feed(st, 0.0, 3.0, 1.2, 2.3)
    st.advance_to(now)
    for name, m in (("dynamics", st.dynamics), ("kinematic", st.kinematic)):
        assert m.pose_twist() == m.pose + m.twist
        assert st.state_of(name) == m.pose + m.twist
        assert len(set(m.pose + m.twist)) == 6            # every entry moved: the order shows
    st.advance_to(now + 2 * NS)                          # stale: twist zero, pose held
    assert st.state_of("dynamics") == st.dynamics.pose + (0.0, 0.0, 0.0)
    st2 = FixedRateStepper(sand, 100.0, 0.5)
    st2.add_sample(0, 0, 1.7e308)
    st2.add_sample(0, 1, 1.7e308)
    st2.add_sample(5_000_000, 0, 1.7e308)
    with pytest.raises(ValueError, match="finite"):
        st2.advance_to(30_000_000)
