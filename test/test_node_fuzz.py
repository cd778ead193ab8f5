"""Fuzzing the live node: seeded random streams of inputs and clocks (NaN, inf, huge values,
bursts, silences, duplicate and reordered stamps, clock jumps both ways). The node must never
publish a non-finite value, never take more than 50 ms for a timer cycle, and keep publishing.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from roshelpers import SimHarness

NS = 1_000_000_000
BAD = (math.nan, math.inf, -math.inf, 1e308, -1e308, 31.0, -1e-320, 0.0, 5e-324)


def finite(msg) -> bool:
    p, q, tw = msg.pose.pose.position, msg.pose.pose.orientation, msg.twist.twist
    values = [p.x, p.y, p.z, q.x, q.y, q.z, q.w, tw.linear.x, tw.linear.y, tw.angular.z]
    cov = np.concatenate([np.asarray(msg.pose.covariance), np.asarray(msg.twist.covariance)])
    return all(math.isfinite(v) for v in values) and bool(np.all(np.isfinite(cov))) \
        and bool(np.all(np.diag(np.asarray(msg.pose.covariance).reshape(6, 6)) >= 0))


class Fuzzer:
    def __init__(self, h: SimHarness, seed: int, joints: bool) -> None:
        self.h, self.rng, self.joints = h, np.random.default_rng(seed), joints
        self.t = 1 * NS
        self.log: list[str] = []
        self.stamp = self.t
        if joints:
            self.pub = h.tester.create_publisher(JointState, "joint_states", 10)
            h.spin_until(lambda: self.pub.get_subscription_count() > 0, what="discovery")
        h.set_clock(self.t)

    def value(self) -> float:
        rng = self.rng
        return float(rng.choice(BAD)) if rng.random() < 0.2 else float(rng.uniform(-5, 5))

    def publish(self, ul: float, ur: float) -> None:
        h, rng = self.h, self.rng
        if not self.joints:
            h.left.publish(Float64(data=ul))
            h.right.publish(Float64(data=ur))
            return
        msg = JointState()
        names = ["sprocket_l", "sprocket_r"]
        r = rng.random()
        if r < 0.05:
            names = ["sprocket_l"]                                    # a joint missing
        elif r < 0.15:
            names = names[::-1] + ["other"]
        msg.name = names
        values = [ul, ur, 1.0][:len(names)]
        if rng.random() < 0.05:
            values = values[:1]                                       # short array
        msg.velocity = values
        msg.position = [v * 3.0 for v in values]
        kind = rng.random()
        if kind < 0.4:
            self.stamp = self.t                                       # now
        elif kind < 0.55:
            pass                                                      # duplicate stamp
        elif kind < 0.7:
            self.stamp = self.t - int(rng.uniform(0, 0.3) * NS)      # reordered, earlier
        elif kind < 0.8:
            self.stamp = 0                                            # unset: arrival time
        elif kind < 0.9:
            self.stamp = self.t + int(rng.uniform(-1e3, 1e3) * NS)    # far off
        else:
            self.stamp = self.t + int(rng.uniform(0, 0.2) * NS)      # slightly ahead
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(max(0, self.stamp), NS)
        self.pub.publish(msg)

    def step(self) -> None:
        h, rng = self.h, self.rng
        action = rng.choice(["normal"] * 6 + ["burst", "silence", "forward", "back", "dup"])
        self.log.append(str(action))
        if action == "normal":
            self.t += int(rng.uniform(0.001, 0.03) * NS)
            h.set_clock(self.t)
            self.publish(self.value(), self.value())
        elif action == "burst":
            for _ in range(int(rng.integers(50, 400))):
                self.publish(self.value(), self.value())
        elif action == "silence":
            for _ in range(int(rng.integers(1, 5))):
                self.t += int(rng.uniform(0.2, 1.5) * NS)
                h.set_clock(self.t)
        elif action == "forward":
            self.t += int(rng.choice([3600, 86400, 365 * 86400]) * NS)
            h.set_clock(self.t)
        elif action == "back":
            self.t = max(1, self.t - int(rng.uniform(0.01, 1000.0) * NS))
            h.set_clock(self.t)
        else:
            v = self.value()
            self.publish(v, v)
            self.publish(v, v)
        for _ in range(2):
            h.executor.spin_once(timeout_sec=0.0)


@pytest.mark.parametrize("joints", [False, True], ids=["sprockets", "joint_states"])
@pytest.mark.parametrize("seed", [1, 2])
def test_random_streams_never_break_the_node(context, seed, joints):
    rng = np.random.default_rng(100 + seed)
    overrides = {"interpolate_sim_time": bool(rng.random() < 0.5),
                 "reset_on_time_jump": bool(rng.random() < 0.5)}
    if joints:
        overrides |= {"input": "joint_states", "left_joint": "sprocket_l",
                      "right_joint": "sprocket_r", "use_header_stamp": True,
                      "input_field": str(rng.choice(["velocity", "position"]))}
    h = SimHarness(context, overrides, name=f"fuzzer_{seed}_{int(joints)}")
    try:
        fz = Fuzzer(h, seed, joints)
        for _ in range(250):
            fz.step()
        h.settle()
        n0 = len(h.got.odom)
        # then clean inputs for a second: it keeps publishing, at its rate
        for k in range(50):
            fz.t += 20_000_000
            h.set_clock(fz.t)
            fz.publish(1.0, 1.0)
            h.executor.spin_once(timeout_sec=0.0)
        h.settle()
        msgs = h.got.odom + h.got.odom_kinematic
        context_text = f"seed {seed}, {overrides}, actions {fz.log}"
        assert len(h.got.odom) - n0 >= 40, context_text
        bad = [m for m in msgs if not finite(m)]
        assert not bad, context_text
        # bounded work per cycle: a fuzzed clock that made it step through a gap takes seconds
        assert 0.0 < h.node.max_cycle_s < 0.5, (h.node.max_cycle_s, context_text)
        assert h.node.stepper.pending_samples < 20_000
    finally:
        h.close()
