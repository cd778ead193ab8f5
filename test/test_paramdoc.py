"""doc/parameters.md and config/node_example.yaml are generated from the parameter spec: each
says what the spec says, and the shipped files are what ``trackdyn-odom params`` prints."""
from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

from trackdyn_odom.model.parameters import (MODEL_SPECS, NODE_KEYS, NODE_SPECS, NodeSettings,
                                            Parameters)
from trackdyn_odom.tools.io import paramdoc
from trackdyn_odom.tools.io.paramfile import load

REPO = Path(__file__).resolve().parents[1]
REGENERATE = ("regenerate it: trackdyn-odom params --markdown --output doc/parameters.md; "
              "trackdyn-odom params --example-yaml --output config/node_example.yaml")


def test_parameters_md_is_the_generated_reference():
    assert (REPO / "doc" / "parameters.md").read_text() == paramdoc.markdown(), REGENERATE


def test_node_example_yaml_is_the_generated_file():
    assert (REPO / "config" / "node_example.yaml").read_text() == paramdoc.example_yaml(), \
        REGENERATE


def test_the_reference_has_one_row_per_parameter_with_its_unit_default_and_range():
    rows = [line for line in paramdoc.markdown().splitlines() if line.startswith("| `")]
    names = [row.split("`")[1] for row in rows]
    specs = MODEL_SPECS + NODE_SPECS
    assert set(s.name for s in specs) <= set(names)
    for s in specs:
        row = rows[names.index(s.name)]
        cells = [c.strip() for c in row.strip("|").split("|")]
        assert cells[1] == s.unit and cells[2] == s.doc_default() and s.text in row, row
        if s.lower is not None:
            assert f"{s.lower:g}" in cells[3], row


def test_the_example_file_loads_to_the_spec_defaults_and_its_stated_values():
    """Every parameter is in the file (set, or shown commented where its default is computed),
    and the file loads to the defaults except the few values it says it sets."""
    path = REPO / "config" / "node_example.yaml"
    params, settings = load(path, extra_keys=NODE_KEYS)
    assert params == Parameters() == load(REPO / "config" / "sand.yaml")[0]
    expected = {s.name: s.default for s in NODE_SPECS if s.default is not None}
    expected.update({k: v for k, (v, _) in paramdoc.EXAMPLE_VALUES.items()})
    node = NodeSettings.from_values(settings).as_dict()
    for name, value in expected.items():
        assert node[name] == (tuple(value) if isinstance(value, list) else value), name
    text = path.read_text()
    for s in NODE_SPECS + MODEL_SPECS:
        key = s.name.split(".")[-1]
        assert f" {key}: " in text, s.name
    # each entry's comment block names its default (and its unit where it has one)
    lines = text.splitlines()
    for s in NODE_SPECS:
        key = [i for i, line in enumerate(lines)
               if line.lstrip("# ").startswith(f"{s.name}: ") and line.startswith("    ")]
        assert len(key) == 1, s.name
        i, comment = key[0] - 1, []
        while lines[i].strip().startswith("#") and i > 0:
            comment.insert(0, lines[i].strip().lstrip("# "))
            i -= 1
        comment_text = " ".join(comment)
        assert f"Default: {s.doc_default()}." in comment_text, s.name
        assert s.unit == "–" or f"Unit: {s.unit}." in comment_text, s.name


def test_a_changed_spec_makes_the_check_fail(monkeypatch):
    """The comparison above is not vacuous: another default gives another text."""
    import dataclasses

    spec = NODE_SPECS[0]
    changed = dataclasses.replace(spec, default=spec.default * 2)
    monkeypatch.setattr(paramdoc, "NODE_SPECS", (changed,) + NODE_SPECS[1:])
    assert paramdoc.markdown() != (REPO / "doc" / "parameters.md").read_text()
    assert paramdoc.example_yaml() != (REPO / "config" / "node_example.yaml").read_text()


@pytest.mark.parametrize("flag, target", [("--markdown", "doc/parameters.md"),
                                          ("--example-yaml", "config/node_example.yaml")])
def test_params_command_prints_and_writes_the_generated_files(cli_cmd, tmp_path, flag, target):
    res = subprocess.run([*cli_cmd, "params", flag], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert res.stdout == (REPO / target).read_text()
    out = tmp_path / "out"
    res = subprocess.run([*cli_cmd, "params", flag, "--output", str(out)], capture_output=True,
                         text=True, timeout=120)
    assert res.returncode == 0 and out.read_text() == (REPO / target).read_text(), res.stderr


def test_params_command_refuses_what_it_cannot_do_in_one_line(cli_cmd, tmp_path):
    for args in (["params"], ["params", "--markdown", "--example-yaml"]):
        res = subprocess.run([*cli_cmd, *args], capture_output=True, text=True, timeout=120)
        assert res.returncode == 2 and "Traceback" not in res.stderr, res.stderr
    res = subprocess.run([*cli_cmd, "params", "--markdown", "--output",
                          str(tmp_path / "no" / "such" / "dir" / "p.md")],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and "Traceback" not in res.stderr, res.stderr
    assert len(res.stderr.strip().splitlines()) == 1, res.stderr
