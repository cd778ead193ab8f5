"""The live node on simulated time: clock jumps both ways, no /clock, a /clock that stops."""
from __future__ import annotations

import time
import tracemalloc

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticStatus

from roshelpers import SimHarness, pose_of

NS = 1_000_000_000
YEAR_NS = 365 * 24 * 3600 * NS
EPOCH_NS = 1_721_335_345_470_057_245          # a real bag's first stamp (2024-07-18)
#: the longest timer cycle allowed: one that steps through a gap takes seconds (an hour's
#: 360 000 steps: 3.3 s), one that does not a few ms idle and under 0.1 s at a load of 8
MAX_CYCLE_S = 0.5


def drive_straight(h: SimHarness, t0_s: float, seconds: float, u=(1.0, 1.2), hz=50.0,
                   clock_hz=100.0) -> None:
    t = t0_s + np.arange(int(seconds * hz)) / hz
    h.drive(t, np.full(t.size, u[0]), np.full(t.size, u[1]), clock_hz=clock_hz,
            until_s=t0_s + seconds, since_s=t0_s)


def stale_messages(msgs) -> int:
    return sum(1 for m in msgs if m.twist.covariance[0] >= 1e6)


@pytest.mark.parametrize("reset", [True, False])
def test_a_year_forward_jump_is_one_stale_interval(harness, reset):
    """1 year forward on /clock: one timer cycle well under 50 ms, flat memory, odometry
    continues at its rate; the models reset only with reset_on_time_jump."""
    h = harness(reset_on_time_jump=reset)
    drive_straight(h, 0.0, 2.0)
    h.settle()
    before = h.got.odom[-1]
    assert before.pose.pose.position.x > 1.0
    h.node.max_cycle_s = 0.0
    tracemalloc.start()
    t0 = time.perf_counter()
    h.set_clock(2 * NS + YEAR_NS)                 # /clock jumps a year ahead
    h.settle()
    elapsed = time.perf_counter() - t0
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert 0.0 < h.node.max_cycle_s < MAX_CYCLE_S, h.node.max_cycle_s   # measured, short
    assert peak < 2_000_000, peak                 # no per-step list or array (was 3.3 GB/100 h)
    assert elapsed < 5.0
    jumped = h.got.odom[-1]
    assert jumped.header.stamp.sec == (2 * NS + YEAR_NS) // NS
    assert h.node.jumps == 1
    if reset:
        assert jumped.pose.pose.position.x == 0.0
    else:
        assert pose_of(jumped) == pytest.approx(pose_of(before), abs=1e-9)
    # inputs again: odometry at its rate, fresh
    n0 = len(h.got.odom)
    drive_straight(h, (2 * NS + YEAR_NS) / NS, 1.0)
    h.settle()
    after = h.got.odom[n0:]
    assert len(after) >= 95
    assert stale_messages(after[5:]) == 0
    assert after[-1].pose.pose.position.x > jumped.pose.pose.position.x + 0.8
    assert h.node.max_cycle_s < MAX_CYCLE_S


def test_backward_jump_without_reset_keeps_the_pose(harness):
    h = harness(reset_on_time_jump=False)
    drive_straight(h, 0.0, 3.0)
    h.settle()
    x = h.got.odom[-1].pose.pose.position.x
    assert x > 2.0
    drive_straight(h, 1.0, 1.0)              # a bag played again from 1 s
    h.settle()
    assert h.node.jumps == 1
    assert h.got.odom[-1].pose.pose.position.x > x + 0.5      # continued from the old pose


def test_samples_before_the_first_clock_then_an_epoch_clock(harness):
    """Samples before any /clock (sim time 0), then /clock at a Unix-epoch time (used to die
    with std::bad_alloc): no crash, bounded queue, odometry at the new time."""
    h = harness(start_clock=False)
    for _ in range(300):
        h.send(1.0, 1.0)
    assert h.node.stepper.pending_samples <= 2          # same stamp, same side: replaced
    h.set_clock(EPOCH_NS)
    h.settle()
    drive_straight(h, EPOCH_NS / NS, 1.0)
    h.settle()
    last = h.got.odom[-1]
    assert last.header.stamp.sec * NS + last.header.stamp.nanosec > EPOCH_NS
    assert h.node.max_cycle_s < MAX_CYCLE_S
    assert last.twist.twist.linear.x > 0.9 and stale_messages(h.got.odom[-20:]) == 0


def test_inputs_after_a_forward_jump_are_never_stale(harness):
    """Played in real time with /clock at 40 Hz and interpolated stamps: after a 1 h jump the
    50 Hz inputs are fresh at once (the jump is not a tick interval to interpolate across)."""
    h = harness(interpolate_sim_time=True)
    t = np.arange(100) / 50.0
    h.drive(t, np.full(100, 1.0), np.full(100, 1.0), clock_hz=40.0, until_s=2.0, realtime=True)
    t2 = 3600.0 + 2.0 + np.arange(150) / 50.0
    n0 = len(h.got.odom)
    h.drive(t2, np.full(150, 1.0), np.full(150, 1.0), clock_hz=40.0, until_s=t2[-1],
            realtime=True, since_s=t2[0] - 0.001)
    h.settle()
    after = h.got.odom[n0:]
    assert len(after) > 100
    # the jump itself and the first tick after it may be stale; then never again
    first_fresh = next(i for i, m in enumerate(after) if m.twist.covariance[0] < 1e6)
    assert first_fresh <= 3 and stale_messages(after[first_fresh:]) == 0
    assert not h.node.stepper.stale


def test_no_clock_or_a_stopped_clock_is_diagnosed_and_the_queue_bounded(harness):
    h = harness(start_clock=False, diagnostics_period_s=0.2, interpolate_sim_time=True)
    for _ in range(2000):                                  # 2 kHz-like burst, no /clock
        h.send(1.0, 1.0)
    h.spin_until(lambda: any(d.status[0].level == DiagnosticStatus.ERROR
                             for d in h.got.diagnostics),
                 what="ERROR diagnostic")
    assert "no /clock" in h.got.diagnostics[-1].status[0].message
    assert h.node.stepper.pending_samples <= 2
    # the clock runs, then stops while samples keep coming
    drive_straight(h, 0.01, 1.0)
    for _ in range(3000):
        h.send(1.0, 1.0)
    # stamps interpolate up to one tick interval past the last tick, then stay: no growth
    pending = h.node.stepper.pending_samples
    assert pending <= 200
    for _ in range(3000):
        h.send(1.0, 1.0)
    assert h.node.stepper.pending_samples == pending
    h.got.diagnostics.clear()
    h.spin_until(lambda: any("/clock stopped" in d.status[0].message
                             for d in h.got.diagnostics), timeout_s=5.0,
                 what="/clock stopped diagnostic")
    assert h.node.stepper.pending_samples == pending


@pytest.mark.parametrize("reset, timeout_s, jump_s", [(True, 0.5, 60.0), (False, 0.5, 60.0),
                                                      (True, 3600.0, 7200.0)])
def test_a_forward_jump_right_after_a_sample_is_a_jump(harness, reset, timeout_s, jump_s):
    """One sample stamped between the last timer call and the jump hid it (no
    warning, no reset, and the pose drove on for input_timeout_s into the gap: +0.53 m; with
    input_timeout_s 3600 and a 2 h jump, 360 000 steps in one timer call, a 3.3 s stall)."""
    h = harness(interpolate_sim_time=True, reset_on_time_jump=reset, input_timeout_s=timeout_s)
    drive_straight(h, 0.0, 2.0)
    h.settle()
    before = pose_of(h.got.odom[-1])
    assert before[0] > 1.5
    # a sample received now is stamped after the last tick (and the last timer call)
    h.spin_until(lambda: h.node.clock.sample_time_ns() > h.now_ns, what="steady time to pass")
    h.send(1.0, 1.2)
    h.node.max_cycle_s = 0.0
    h.set_clock(int((2.0 + jump_s) * NS))           # /clock leaps ahead
    h.settle()
    assert h.node.jumps == 1
    assert h.node.max_cycle_s < MAX_CYCLE_S, h.node.max_cycle_s       # no steps in the gap
    after = pose_of(h.got.odom[-1])
    if reset:
        assert after == (0.0, 0.0, 0.0)
    else:                # held over the gap: at most the one sample's 25 ms before it
        assert after[0] == pytest.approx(before[0], abs=0.05)
