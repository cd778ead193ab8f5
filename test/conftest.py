"""Shared fixtures: parameters, a per-session ROS domain, the installed command."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Optional

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def sand():
    from trackdyn_odom.tools.io.paramfile import load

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


@pytest.fixture(scope="session")
def launch_stack(request) -> Optional[Path]:
    """The install space of the Jazzy launch stack built from ../shared/ros2_launch (None: it
    is already in this environment, a ROS machine); skips with one line where it cannot be
    had (test/rosbuild.py says why the tests, not CI, build it)."""
    from rosbuild import build_launch_stack, launch_stack_missing

    why = launch_stack_missing()
    if why is not None:
        pytest.skip(why)
    return build_launch_stack(request.config.cache.mkdir("ros2_launch"))


@pytest.fixture(scope="session")
def demo_run(cli_cmd, tmp_path_factory) -> tuple[subprocess.CompletedProcess, Path]:
    """The quick start's main job, ``trackdyn-odom demo`` at its default rate, run once per
    session (about 100 s): its result (text) and its output folder, for every test of it."""
    out = tmp_path_factory.mktemp("demo") / "demo"
    res = subprocess.run([*cli_cmd, "demo", "--output", str(out)], capture_output=True,
                         text=True, timeout=900)
    return res, out


@pytest.fixture(scope="session")
def colcon_install(tmp_path_factory) -> Path:
    """This package built with ``colcon build`` (ament_python), once per session: the install
    space of ``ros2 run trackdyn_odom node`` and ``ros2 launch trackdyn_odom ...``."""
    from rosbuild import colcon_build

    return colcon_build([REPO], tmp_path_factory.mktemp("colcon_ws"), timeout_s=600.0)


#: the session's first ROS domain, kept for the xdist workers (each takes base + its index)
_DOMAIN_BASE = "TRACKDYN_ODOM_TEST_DOMAIN_BASE"

#: session fixtures that cost minutes (a colcon build, the demo): every test that uses one runs
#: in the same xdist worker, so that it is made once per run, not once per worker
_SHARED_FIXTURE_GROUPS = {"demo_run": "demo", "colcon_install": "ros_build",
                          "launch_stack": "ros_build"}


def pytest_configure(config: pytest.Config) -> None:
    """Each test session gets its own ROS_DOMAIN_ID so that stray nodes never talk to it, and
    each pytest-xdist worker a domain of its own (base + worker index): nodes of two workers
    publish the same topic names and must never hear each other. Set here, before any test
    module is imported, so that subprocesses and contexts all see the worker's domain."""
    base = os.environ.setdefault(_DOMAIN_BASE,
                                 os.environ.get("ROS_DOMAIN_ID", str(100 + os.getpid() % 100)))
    worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")    # gw0, gw1, ...; none: one process
    os.environ["ROS_DOMAIN_ID"] = str(int(base) + int(worker[2:]))


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        groups = {_SHARED_FIXTURE_GROUPS[f] for f in getattr(item, "fixturenames", ())
                  if f in _SHARED_FIXTURE_GROUPS}
        if groups:
            item.add_marker(pytest.mark.xdist_group(sorted(groups)[0]))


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
