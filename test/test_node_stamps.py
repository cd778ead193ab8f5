"""Truth time stamps in bags: header.stamp or log time, exact integer nanoseconds at epoch
times (~1.7e18 ns, beyond float64's 2^53), and a truth sample on a step boundary compared with
the state after that step."""
from __future__ import annotations

import numpy as np
import pytest

from trackdyn_odom.tools.io.bagio import BagWriter, float64, odometry, read_bag
from trackdyn_odom.tools.fitting.calibration import prepare

NS = 1_000_000_000
T0 = 1_721_335_345_000_000_001          # an epoch time whose last digit float64 cannot hold


@pytest.fixture
def bag(tmp_path):
    """Sprockets at 50 Hz from T0 for 12 s; truth at 10 Hz, logged 0.2 s after its stamp."""
    path = tmp_path / "stamped"
    with BagWriter(path) as w:
        for k in range(600):
            t = T0 + k * 20_000_000
            w.write("/left_sprocket_speed", "std_msgs/msg/Float64", t, float64(1.0))
            w.write("/right_sprocket_speed", "std_msgs/msg/Float64", t, float64(1.0))
        for k in range(120):
            stamp = T0 + 9 + k * 100_000_000            # stamps 9 ns after a 10 ms boundary
            w.write("/ground_truth/odom", "nav_msgs/msg/Odometry", stamp + 200_000_000,
                    odometry(stamp, 0.1 * k, 0.0, 0.0, 1.0, 0.0, 0.0))
    return path


def test_truth_is_timed_by_its_header_stamp_exactly(bag):
    header = read_bag(bag).truth
    log = read_bag(bag, truth_stamp="log").truth
    assert header.t_ns.dtype == np.int64
    assert int(header.t_ns[0]) == T0 + 9 and int(header.t_ns[-1]) == T0 + 9 + 119 * 100_000_000
    assert np.array_equal(log.t_ns - header.t_ns, np.full(120, 200_000_000))
    assert float(T0 + 9) == float(T0)        # what a float64 time would have lost


def test_a_truth_sample_is_compared_with_the_state_after_its_step(bag):
    """The steps start at the first sample's 10 ms boundary; a truth at T0 + 9 ns + k 0.1 s
    lies inside the step that starts at its boundary, so it is compared with the state after
    the previous step: 10 k - 1 (a float time would put some in other steps)."""
    run = prepare(read_bag(bag), 100.0, settle_s=0.0)
    t_start = T0 - T0 % 10_000_000
    k = np.arange(120)
    expected = (T0 + 9 + k * 100_000_000 - t_start) // 10_000_000 - 1
    assert np.array_equal(run.idx, expected[expected >= 0])
