"""SIGINT and SIGTERM stop the node process cleanly: exit status 0, no traceback, no FATAL.

Signals land at random moments: while the node starts (imports, numba cache, rcl init) and
while it runs with inputs at 50 Hz (timer callbacks publishing). The default run makes a few
runs per executor and signal; ``pytest -m slow`` makes 100.
"""
from __future__ import annotations

import os
import signal
import subprocess
import time

import numpy as np
import pytest
import rclpy

from roshelpers import new_context
from test_node import Listener, node_cmd


@pytest.fixture(scope="module")
def context():
    ctx = new_context(int(os.environ["ROS_DOMAIN_ID"]))
    yield ctx
    rclpy.shutdown(context=ctx)


def one_run(cli_cmd, listener: Listener, executor: str, sig: int, rng) -> str:
    """Start, signal, wait; '' if clean, else what went wrong."""
    proc = subprocess.Popen(node_cmd(cli_cmd), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=dict(os.environ, TRACKDYN_ODOM_EXECUTOR=executor))
    try:
        if rng.random() < 0.25:
            listener.run(rng.uniform(0.05, 1.0))             # during start-up
        else:
            deadline = time.monotonic() + 60.0
            while listener.left.get_subscription_count() == 0 and proc.poll() is None \
                    and time.monotonic() < deadline:
                listener.run(0.05)
            listener.run(rng.uniform(0.0, 0.6))              # running, inputs flowing
        proc.send_signal(sig)
        deadline = time.monotonic() + 20.0
        while proc.poll() is None and time.monotonic() < deadline:
            listener.run(0.02)                               # inputs go on while it stops
        if proc.poll() is None:
            proc.kill()
            out, err = proc.communicate()
            return f"did not exit within 20 s: {err[-300:]}"
        out, err = proc.communicate()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    text = out + err
    if proc.returncode != 0 or "Traceback" in text or "FATAL" in text:
        return f"status {proc.returncode}: {text[-400:]}"
    return ""


def signal_runs(cli_cmd, context, executor: str, sig: int, runs: int, seed: int) -> list[str]:
    listener = Listener(context, f"shutdown_listener_{executor}_{int(sig)}")
    rng = np.random.default_rng(seed)
    try:
        return [f for f in (one_run(cli_cmd, listener, executor, sig, rng)
                            for _ in range(runs)) if f]
    finally:
        listener.close()


CASES = [(ex, sig) for ex in ("events", "single") for sig in (signal.SIGINT, signal.SIGTERM)]
IDS = [f"{ex}-{sig.name}" for ex, sig in CASES]


@pytest.mark.parametrize("executor, sig", CASES, ids=IDS)
def test_signal_stops_the_node_cleanly(cli_cmd, context, executor, sig):
    failures = signal_runs(cli_cmd, context, executor, sig, runs=3, seed=int(sig))
    assert not failures, failures


@pytest.mark.slow
@pytest.mark.parametrize("executor, sig", CASES, ids=IDS)
def test_signal_stops_the_node_cleanly_100_times(cli_cmd, context, executor, sig):
    failures = signal_runs(cli_cmd, context, executor, sig, runs=100, seed=1000 + int(sig))
    print(f"{executor} {sig.name}: {100 - len(failures)}/100 clean")
    assert not failures, failures
