"""The trackdyn-odom command as a user runs it: real subprocesses, real files."""
from __future__ import annotations

import csv
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from trackdyn_odom.tools.simulation.simulate import OUTPUT_COLUMNS

REPO = Path(__file__).resolve().parents[1]


def cli(cli_cmd, *args, stdin=None, cwd=None):
    return subprocess.run([*cli_cmd, *args], capture_output=True, text=True, input=stdin,
                          cwd=cwd, timeout=300)


def write_csv(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def read_out(path: Path) -> tuple[list[str], np.ndarray]:
    with open(path) as f:
        header = next(csv.reader(f))
    return header, np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)


def test_simulate_writes_one_row_per_step(cli_cmd, tmp_path):
    inp = write_csv(tmp_path / "in.csv", "t,u_l,u_r\n0,0,0\n0.5,2.0,2.6\n3.0,1.0,1.0\n5.0,0,0\n")
    out = tmp_path / "out.csv"
    res = cli(cli_cmd, "simulate", "--params", str(REPO / "config/sand.yaml"),
              "--input", str(inp), "--output", str(out))
    assert res.returncode == 0, res.stderr
    assert "dynamics ends at" in res.stdout and res.stdout.count("\n") == 1
    header, rows = read_out(out)
    assert tuple(header) == OUTPUT_COLUMNS
    assert rows.shape == (501, 10)
    np.testing.assert_allclose(rows[:, 0], np.arange(501) * 0.01, atol=1e-9)
    assert np.all(rows[0, 1:] == 0.0)                 # starts at the origin, at rest
    assert np.all(rows[:51, 1:] == 0.0)               # and stays there while u = 0
    assert rows[300, 6] > 0 and rows[300, 9] > 0      # u_r > u_l: left turn, both models
    # kinematic columns follow the kinematic model exactly: v = 2.3 m/s, omega = 0.6/B
    assert rows[300, 9] == pytest.approx(0.6 / 1.64 * 2.5, rel=1e-9)


def test_simulate_bundled_example_and_set_override(cli_cmd, tmp_path):
    a = cli(cli_cmd, "simulate", "--output", str(tmp_path / "a.csv"))
    b = cli(cli_cmd, "simulate", "--set", "terrain.lateral_shear_ratio=0.4",
            "--output", str(tmp_path / "b.csv"))
    assert a.returncode == 0 and b.returncode == 0, a.stderr + b.stderr
    _, ra = read_out(tmp_path / "a.csv")
    _, rb = read_out(tmp_path / "b.csv")
    assert ra.shape == rb.shape == (9001, 10)
    assert np.abs(ra[:, 3] - rb[:, 3]).max() > 0.1    # kappa changed the turning
    np.testing.assert_array_equal(ra[:, 7:], rb[:, 7:])   # not the kinematic baseline


def test_simulate_rate_and_stdout(cli_cmd, tmp_path):
    inp = write_csv(tmp_path / "in.csv", "u_r,t,u_l,extra\n1,0,1,x\n1,2,1,y\n")
    res = cli(cli_cmd, "simulate", "--input", str(inp), "--output", "-", "--rate", "50")
    assert res.returncode == 0, res.stderr
    lines = res.stdout.strip().splitlines()
    assert lines[0] == ",".join(OUTPUT_COLUMNS) and len(lines) == 1 + 101
    assert "dynamics ends at" in res.stderr


@pytest.mark.parametrize("body, words", [
    ("", ["empty"]),
    ("t,u_l\n0,1\n", ["missing column", "u_r"]),
    ("t,u_l,u_r\n", ["no data rows"]),
    ("t,u_l,u_r\n0,1,1\n1,abc,1\n", ["line 3", "u_l", "abc", "not a number"]),
    ("t,u_l,u_r\n0,1,1\n0,1,1\n", ["line 3", "does not increase"]),
    ("t,u_l,u_r\n0,1,1\n2,1,1\n1,1,1\n", ["line 4", "does not increase"]),
    ("t,u_l,u_r\n0,nan,1\n", ["line 2", "not finite"]),
])
def test_bad_csv_exits_2_with_one_line(cli_cmd, tmp_path, body, words):
    inp = write_csv(tmp_path / "bad.csv", body)
    res = cli(cli_cmd, "simulate", "--input", str(inp), "--output", str(tmp_path / "o.csv"))
    assert res.returncode == 2
    err = res.stderr.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in res.stderr
    for w in words:
        assert w in err, (w, err)
    assert not (tmp_path / "o.csv").exists()


@pytest.mark.parametrize("args, words", [
    (["--input", "/nonexistent/in.csv"], ["cannot read", "/nonexistent/in.csv"]),
    (["--params", "/nonexistent/p.yaml"], ["not found", "/nonexistent/p.yaml"]),
    (["--set", "vehicle.mass_kg=-5"], ["vehicle.mass_kg", "-5", ">= 1"]),
    (["--set", "vehicle.nope=1"], ["unknown parameter", "vehicle.nope"]),
    (["--rate", "0"], ["--rate", "positive"]),
])
def test_bad_arguments_exit_2_with_one_line(cli_cmd, args, words):
    res = cli(cli_cmd, "simulate", *args)
    assert res.returncode == 2, res.stdout
    err = res.stderr.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in res.stderr
    for w in words:
        assert w in err, (w, err)


def test_cli_and_library_agree(cli_cmd, tmp_path, sand):
    from trackdyn_odom.tools.simulation import scenarios
    from trackdyn_odom.model.models import DynamicsModel

    t, ul, ur = scenarios.braked_track(10.0)
    inp = tmp_path / "in.csv"
    np.savetxt(inp, np.column_stack([t, ul, ur]), delimiter=",", header="t,u_l,u_r",
               comments="", fmt="%.10g")
    res = cli(cli_cmd, "simulate", "--input", str(inp), "--output", str(tmp_path / "o.csv"))
    assert res.returncode == 0, res.stderr
    _, rows = read_out(tmp_path / "o.csv")
    ref = DynamicsModel(sand).run(ul[:-1], ur[:-1])
    np.testing.assert_allclose(rows[1:, 1:4], ref[:, :3], rtol=0, atol=1e-8)
    assert math.isfinite(rows[-1, 3])


def test_no_console_script_named_node():
    """A pip install must not put `node` on PATH (it would shadow Node.js)."""
    from importlib.metadata import PackageNotFoundError, distribution

    try:
        dist = distribution("trackdyn_odom")
    except PackageNotFoundError:
        pytest.skip("package not installed in this environment")
    names = {ep.name for ep in dist.entry_points if ep.group == "console_scripts"}
    assert "trackdyn-odom" in names and "node" not in names
    assert not (Path(sys.prefix) / "bin" / "node").exists()


# -- the command's layout: one module per subcommand -----------------------------------------

#: every subcommand, in the order of --help's list: none may go missing
COMMANDS = ("simulate", "bench", "scenario", "replay", "calibrate", "evaluate", "play", "record",
            "demo", "warmup", "node", "params")


def _squeezed(text: str) -> str:
    """``text`` without whitespace: argparse re-wraps help (also at hyphens)."""
    return "".join(text.split())


def _subparsers(parser):
    import argparse

    return next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))


def _options(parser) -> list[tuple]:
    return [(a.dest, tuple(a.option_strings), a.nargs, a.default, a.required, a.help)
            for a in parser._actions]


def test_every_command_is_a_module_with_add_arguments_and_main():
    """trackdyn_odom/cli/<command>.py for each subcommand, its parser built by its
    add_arguments, its work done by its main; command modules import only the shared
    module (common.py), not one another."""
    import argparse
    import ast
    import importlib

    from trackdyn_odom import cli

    sub = _subparsers(cli.build_parser())
    assert tuple(sub.choices) == COMMANDS == tuple(cli.COMMANDS)
    for name, parser in sub.choices.items():
        module = importlib.import_module(f"trackdyn_odom.cli.{name}")
        assert cli.COMMANDS[name] is module
        assert callable(module.add_arguments) and callable(module.main)
        assert isinstance(module.HELP, str) and module.HELP
        assert parser.get_default("func") is module.main
        assert parser.description == module.DESCRIPTION
        alone = argparse.ArgumentParser(add_help=getattr(module, "ADD_HELP", True))
        module.add_arguments(alone)
        assert _options(alone) == _options(parser), name
        tree = ast.parse(Path(module.__file__).read_text())
        local = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)
                 and n.level == 1}
        assert local <= {"common"}, (name, local)
    choices = {a.dest: a.help for a in sub._choices_actions}
    assert choices == {name: cli.COMMANDS[name].HELP for name in COMMANDS}


def test_what_imports_the_command_still_resolves():
    """setup.py's entry points, the names tests and users import from trackdyn_odom.cli, and
    ``python -m trackdyn_odom.cli`` (tests, the demo and bench start the node that way)."""
    import importlib
    import re

    targets = re.findall(r"trackdyn_odom\.cli:(\w+)", (REPO / "setup.py").read_text())
    assert sorted(set(targets)) == ["main", "warmup_main"]
    cli = importlib.import_module("trackdyn_odom.cli")
    for name in (*targets, "build_parser", "load_params", "pinned_math_env",
                 "PINNED_GLIBC_TUNABLE", "CliError", "PROG"):
        assert hasattr(cli, name), name
    res = subprocess.run([sys.executable, "-m", "trackdyn_odom.cli", "replay", "--help"],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0 and res.stdout.startswith("usage: trackdyn-odom replay ")


def test_top_level_help_lists_every_command(cli_cmd):
    from trackdyn_odom import cli as package

    res = cli(cli_cmd, "--help")
    assert res.returncode == 0 and res.stderr == ""
    assert res.stdout.startswith("usage: trackdyn-odom [-h] COMMAND ...")
    listing = _squeezed(res.stdout)
    at = [listing.index(_squeezed(f"{name} {package.COMMANDS[name].HELP}"))
          for name in COMMANDS]
    assert at == sorted(at)                  # in the order of COMMANDS


@pytest.mark.parametrize("name", COMMANDS)
def test_help_of_each_command(cli_cmd, name):
    """``trackdyn-odom <command> --help``: its usage, description and every option of its
    module's add_arguments (node prints the node's own help, from the parameter spec)."""
    import argparse

    from trackdyn_odom import cli as package

    res = cli(cli_cmd, name, "--help")
    assert res.returncode == 0 and res.stderr == "", res.stderr
    assert res.stdout.startswith(f"usage: trackdyn-odom {name} ")
    if name == "node":
        assert "--ros-args" in res.stdout and "rate_hz" in res.stdout
        return
    module = package.COMMANDS[name]
    text = _squeezed(res.stdout)
    if module.DESCRIPTION:
        assert _squeezed(module.DESCRIPTION) in text
    alone = argparse.ArgumentParser()
    module.add_arguments(alone)
    for action in alone._actions:
        for option in action.option_strings:
            assert f"{option}" in res.stdout, option
