"""Installing on a robot: no second rclpy from pip on a ROS machine, rosdep
keys from rosdistro, one line without rclpy, and a warm-up step that makes a first start warm.
"""
from __future__ import annotations

import importlib.metadata
import signal
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[1]
#: the keys of package.xml that rosdistro's rosdep/python.yaml has (checked against
#: github.com/ros/rosdistro, 2026-08): they must not be redefined in resource/rosdep.yaml
ROSDISTRO_KEYS = {"python3-numpy", "python3-numba", "python3-yaml", "python3-scipy",
                  "python3-matplotlib", "python3-rosbags-pip", "python3-pytest",
                  "python3-hypothesis", "mcap-ros2-support",
                  "python3-colcon-common-extensions"}


def test_ros_wheels_are_an_extra_not_a_requirement():
    """A plain ``pip install .`` on a ROS machine must not pull a second rclpy from PyPI."""
    requires = importlib.metadata.requires("trackdyn_odom") or []
    plain = [r for r in requires if "extra ==" not in r]
    assert not [r for r in plain if r.startswith("ros-")], plain
    assert any(r.startswith("ros-jazzy-rclpy") and 'extra == "ros"' in r for r in requires)
    assert any(r.startswith("ros-jazzy-rclpy") and 'extra == "test"' in r for r in requires)


def test_rosdep_keys_come_from_rosdistro_where_it_has_them():
    deps = {e.text for e in ET.parse(REPO / "package.xml").getroot()
            if e.tag.endswith("depend") and e.text and e.text.startswith(("python3-", "mcap"))}
    custom = set(yaml.safe_load((REPO / "resource" / "rosdep.yaml").read_text()))
    assert not custom & ROSDISTRO_KEYS, custom & ROSDISTRO_KEYS
    assert deps <= ROSDISTRO_KEYS | custom, deps - ROSDISTRO_KEYS - custom
    readme = (REPO / "README.md").read_text()
    assert "PIP_BREAK_SYSTEM_PACKAGES=1" in readme and "pip install '.[ros]'" in readme


def test_readme_quick_start_and_ci_install_what_the_commands_need():
    readme = (REPO / "README.md").read_text()
    ci = (REPO / ".ci" / "run").read_text()
    test_cmd = "python3 -m venv .venv && .venv/bin/pip install '.[test]' && .venv/bin/pytest test"
    assert test_cmd in readme and test_cmd in ci
    assert ".venv/bin/pip install '.[ros]' && .venv/bin/trackdyn-odom demo" in readme


def test_without_rclpy_the_node_says_how_to_get_it(tmp_path):
    code = ("import sys; sys.modules['rclpy'] = None; from trackdyn_odom.cli import main; "
            "sys.exit(main(sys.argv[1:]))")
    for args in (["node"], ["play", "nothing"], ["demo", "--output", str(tmp_path / "demo")]):
        res = subprocess.run([sys.executable, "-c", code, *args], capture_output=True,
                             text=True, timeout=60)
        assert res.returncode == 2, res.stderr
        assert "Traceback" not in res.stderr and len(res.stderr.strip().splitlines()) == 1
        assert "pip install 'trackdyn_odom[ros]'" in res.stderr, res.stderr
        assert "/opt/ros/jazzy/setup.bash" in res.stderr


def test_warmup_makes_the_first_start_warm(cli_cmd, tmp_path):
    """A cold cache compiles (12-40 s here) and says so in one line; after ``warmup`` the node
    loads the kernels without compiling."""
    import os

    env = dict(os.environ, TRACKDYN_ODOM_CACHE_DIR=str(tmp_path / "cache"))
    env.pop("NUMBA_CACHE_DIR", None)
    cold = subprocess.run([*cli_cmd, "warmup"], capture_output=True, text=True, env=env,
                          timeout=300)
    assert cold.returncode == 0, cold.stderr
    assert cold.stderr.count("compiling the model kernels") == 1, cold.stderr
    assert "compiled in" in cold.stdout
    warm = subprocess.run([*cli_cmd, "warmup"], capture_output=True, text=True, env=env,
                          timeout=120)
    assert warm.returncode == 0 and "already cached" in warm.stdout, warm.stdout + warm.stderr
    assert "compiling" not in warm.stderr
    proc = subprocess.Popen([*cli_cmd, "node"], stderr=subprocess.PIPE, text=True, env=env)
    lines = []
    try:
        deadline = time.monotonic() + 120
        for line in proc.stderr:
            lines.append(line)
            if "stepping both models" in line or time.monotonic() > deadline:
                break
    finally:
        proc.send_signal(signal.SIGINT)
        rest = proc.communicate(timeout=30)[1]
    text = "".join(lines) + rest
    assert proc.returncode == 0, text
    assert "stepping both models" in text and "compil" not in text, text


def test_one_version_in_package_xml_setup_and_the_install():
    """package.xml holds the version: setup.py reads it, and the installed distribution,
    ``trackdyn_odom.__version__`` and the installed package.xml say the same."""
    import trackdyn_odom
    from trackdyn_odom.tools.io.resources import config_path

    xml_version = ET.parse(REPO / "package.xml").getroot().findtext("version")
    assert xml_version and xml_version.count(".") == 2, xml_version
    res = subprocess.run([sys.executable, "setup.py", "--version"], cwd=REPO,
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip().splitlines()[-1] == xml_version, res.stdout
    assert importlib.metadata.version("trackdyn_odom") == xml_version
    assert trackdyn_odom.__version__ == xml_version
    installed_xml = config_path("sand.yaml").parents[1] / "package.xml"
    assert ET.parse(installed_xml).getroot().findtext("version") == xml_version
    assert "__version__ =" not in (REPO / "trackdyn_odom" / "__init__.py").read_text()
    assert "version=\"" not in (REPO / "setup.py").read_text()


def test_package_xml_urls_are_the_maintainers_and_reach_the_distribution():
    """The three URL types ROS tooling links (website, repository, bugtracker), each on the
    maintainer address's domain, and the distribution's project URLs are the same ones."""
    root = ET.parse(REPO / "package.xml").getroot()
    urls = {u.get("type"): u.text for u in root.findall("url")}
    assert set(urls) == {"website", "repository", "bugtracker"}, urls
    domain = root.find("maintainer").get("email").split("@", 1)[1]
    for url in urls.values():
        assert url.startswith(f"https://{domain}/"), url
    meta = importlib.metadata.metadata("trackdyn_odom")
    project = {v.split(", ", 1)[0].lower(): v.split(", ", 1)[1]
               for v in meta.get_all("Project-URL") or []}
    assert project == urls
    assert meta["Maintainer-email"].endswith(f"@{domain}>") or \
        meta["Maintainer-email"].endswith(f"@{domain}")
