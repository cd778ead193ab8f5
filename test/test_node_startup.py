"""Start-up refuses what the node cannot honour: one line, exit status 2; --help helps."""
from __future__ import annotations

import subprocess
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SAND = str(REPO / "config" / "sand.yaml")


def run_node(cli_cmd, *args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run([*cli_cmd, "node", *args], capture_output=True, text=True,
                          timeout=timeout)


def one_error_line(res: subprocess.CompletedProcess, words) -> None:
    assert res.returncode == 2, (res.returncode, res.stderr)
    assert "Traceback" not in res.stderr
    errors = [line for line in res.stderr.splitlines() if "error" in line.lower()]
    assert len(errors) == 1, res.stderr
    for w in words:
        assert w in errors[0], (w, errors[0])


BAD_PARAMETERS = [
    (["-p", "vehicle.mass_kgg:=1.0"], ["vehicle.mass_kgg", "unknown", "vehicle.mass_kg"]),
    (["-p", "rate_hz:=1e-300"], ["rate_hz", "1e-300", ">= 1"]),
    (["-p", "input_timeout_s:=1e300"], ["input_timeout_s", "<= 3600"]),
    (["-p", "diagnostics_period_s:=1e-6"], ["diagnostics_period_s", ">= 0.1"]),
    (["-p", "stale_covariance_factor:=1e305"], ["stale_covariance_factor", "<= 1e+06"]),
    (["-p", "left_sign:=0"], ["left_sign", "1 or -1"]),
    (["-p", "publish_rate_hz:=200.0"], ["publish_rate_hz", "rate_hz"]),
    (["-p", "publish_tf:=true"], ["publish_tf", "tf2_msgs"]),
]


def test_bad_parameters_exit_with_one_error_line(cli_cmd):
    """Names no spec defines, and values that overflow or starve the node (each in its own
    process; run two at a time)."""
    def one(case):
        args, words = case
        return run_node(cli_cmd, "--ros-args", "--params-file", SAND, *args), words

    with ThreadPoolExecutor(2) as pool:
        for res, words in pool.map(one, BAD_PARAMETERS):
            one_error_line(res, words)


def test_unknown_key_in_a_params_file(tmp_path, cli_cmd):
    path = tmp_path / "typo.yaml"
    path.write_text(Path(SAND).read_text().replace("shear_modulus_m", "shear_modulus_mm"))
    res = run_node(cli_cmd, "--ros-args", "--params-file", str(path))
    one_error_line(res, ["terrain.shear_modulus_mm", "did you mean 'terrain.shear_modulus_m'"])


@pytest.mark.parametrize("kind", ["missing", "binary", "directory", "not yaml", "not ros"])
def test_unusable_params_file(tmp_path, cli_cmd, kind):
    path = tmp_path / "p.yaml"
    if kind == "binary":
        path.write_bytes(bytes(range(256)) * 4)
    elif kind == "directory":
        path.mkdir()
    elif kind == "not yaml":
        path.write_text("trackdyn_odom:\n  ros__parameters:\n    rate_hz: [1, 2\n")
    elif kind == "not ros":
        path.write_text("- 1\n- 2\n")
    res = run_node(cli_cmd, "--ros-args", "--params-file", str(path), timeout=30)
    one_error_line(res, [str(path)])


def test_help_prints_help_and_does_not_start(cli_cmd):
    res = run_node(cli_cmd, "--help", timeout=30)
    assert res.returncode == 0, res.stderr
    assert "usage:" in res.stdout and "rate_hz = 100.0 [Hz]" in res.stdout
    assert "publish_tf" in res.stdout and res.stderr == ""
    res = run_node(cli_cmd, "--frobnicate", timeout=30)
    one_error_line(res, ["--frobnicate"])
