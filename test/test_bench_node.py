"""bench's node measurement: the node and a bare rclpy node with its topics, side by side."""
from __future__ import annotations

import pytest


def test_the_node_is_measured_beside_a_bare_node_publishing_at_its_rate():
    """Both processes run at once, fed by the same publications: each publishes its odometry
    at the timer's rate on its own topic, and the ratio is of the same intervals."""
    from trackdyn_odom.ros.tools.bench import node_against_bare

    r = node_against_bare(2.0, rounds=1)
    bare = r["bare_rclpy_node"]
    # both processes ran, were fed and published odom at the timer's 100 Hz (a process starved
    # for moments under the suite's load skips timer periods: above 60, not a 50 Hz timer)
    assert 60.0 <= r["odom_rate_hz"] <= 110.0
    assert 60.0 <= bare["odom_rate_hz"] <= 110.0
    assert r["input_to_odom_latency_ms"]["samples"] >= 90
    assert bare["cpu_percent_of_one_core"] > 0.0
    assert r["ratio_to_bare"] == pytest.approx(
        r["node_cpu_percent_of_one_core"] / bare["cpu_percent_of_one_core"], abs=2e-3)
    assert "2 s measured" in r["setup"] and r["setup"].endswith("a bare rclpy node beside it")
    assert len(bare["cpu_percent_per_round"]) == len(r["ratio_to_bare_per_round"]) == 1
    assert r["ratio_to_bare_per_round"][0] == pytest.approx(r["ratio_to_bare"], abs=2e-3)
