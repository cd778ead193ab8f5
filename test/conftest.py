"""Shared fixtures: parameters, a per-session ROS domain, the installed command."""
from __future__ import annotations

import os
import shutil
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def sand():
    from trackdyn_odom.tools.paramfile import load

    params, _ = load(REPO / "config" / "sand.yaml")
    return params


@pytest.fixture(scope="session")
def cli_cmd() -> list[str]:
    """How to run the ``trackdyn-odom`` command of this environment."""
    exe = Path(sys.executable).parent / "trackdyn-odom"
    if exe.exists():
        return [str(exe)]
    found = shutil.which("trackdyn-odom")
    return [found] if found else [sys.executable, "-m", "trackdyn_odom.cli"]


@pytest.fixture(scope="session", autouse=True)
def _ros_domain():
    """Each test session gets its own ROS_DOMAIN_ID so that stray nodes never talk to it."""
    if "ROS_DOMAIN_ID" not in os.environ:
        os.environ["ROS_DOMAIN_ID"] = str(100 + os.getpid() % 100)
    yield


@pytest.fixture(scope="module")
def context():
    """An rclpy context of its own per test module, on this session's ROS domain."""
    import rclpy

    from roshelpers import new_context

    ctx = new_context(int(os.environ["ROS_DOMAIN_ID"]))
    yield ctx
    rclpy.shutdown(context=ctx)


@pytest.fixture
def harness(context):
    """``harness(start_clock=True, name="tester", namespace=None, **parameters)``: a node
    under test on simulated time (test/roshelpers.py), closed after the test."""
    from roshelpers import SimHarness

    made = []

    def make(start_clock=True, name="tester", namespace=None, **overrides):
        h = SimHarness(context, overrides, name=name, namespace=namespace,
                       start_clock=start_clock)
        made.append(h)
        return h

    yield make
    for h in made:
        h.close()
