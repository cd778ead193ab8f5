"""Parameter files: Table 1 as shipped, overrides, and refusal of bad input."""
from __future__ import annotations

import math

import pytest

from trackdyn_odom.model.parameters import ParameterError, Parameters
from trackdyn_odom.tools.io.paramfile import load, parse_assignments

TABLE_1 = {
    "terrain.cohesion_pa": 1.3, "terrain.friction_angle_deg": 31.1,
    "terrain.shear_modulus_m": 0.012, "terrain.rolling_resistance": 0.065,
    "vehicle.mass_kg": 13000.0, "vehicle.yaw_inertia_kgm2": 4500.0,
    "vehicle.contact_length_m": 2.78, "vehicle.tread_m": 1.64, "vehicle.track_width_m": 0.28,
    "vehicle.wheel_contact_length_m": 0.12, "vehicle.sprocket_radius_m": 0.183,
    "vehicle.cog_height_m": 1.059, "vehicle.road_wheels": 4,
    "terrain.lateral_shear_ratio": 1.0, "vehicle.approach_angle_deg": 0.0,
}


def write(tmp_path, body: str):
    path = tmp_path / "p.yaml"
    path.write_text(body)
    return path


def test_sand_yaml_is_table_1(sand):
    for name, value in TABLE_1.items():
        assert sand.get(name) == value, name


def test_defaults_are_table_1():
    p = Parameters()
    for name, value in TABLE_1.items():
        assert p.get(name) == value, name


def test_default_road_wheels_evenly_spaced_within_contact(sand):
    xs = sand.road_wheel_x()
    half = (2.78 - 0.12) / 2
    assert xs == pytest.approx((half, half / 3, -half / 3, -half))


def test_nested_dotted_and_wildcard_keys(tmp_path):
    path = write(tmp_path, "/**:\n  ros__parameters:\n    vehicle.mass_kg: 9000\n"
                           "    terrain: {lateral_shear_ratio: 0.4}\n")
    p, _ = load(path)
    assert p.vehicle.mass_kg == 9000.0 and p.terrain.lateral_shear_ratio == 0.4


def test_override_by_dotted_name(sand):
    p, _ = load(None, parse_assignments(["terrain.lateral_shear_ratio=0.4",
                                         "vehicle.road_wheel_x_m=[1.2, 0.4, -0.4, -1.2]"]))
    assert p.terrain.lateral_shear_ratio == 0.4
    assert p.road_wheel_x() == (1.2, 0.4, -0.4, -1.2)


def test_extra_keys_are_returned_not_refused(tmp_path):
    path = write(tmp_path, "trackdyn_odom:\n  ros__parameters:\n    rate_hz: 50.0\n"
                           "    use_sim_time: true\n")
    _, extras = load(path, extra_keys=["rate_hz"])
    assert extras == {"rate_hz": 50.0, "use_sim_time": True}


@pytest.mark.parametrize("body, words", [
    ("trackdyn_odom:\n  ros__parameters:\n    vehicle: {mass: 3}\n", ["vehicle.mass", "unknown"]),
    ("trackdyn_odom:\n  ros__parameters:\n    vehicle: {mass_kg: .nan}\n",
     ["vehicle.mass_kg", "nan", "finite"]),
    ("trackdyn_odom:\n  ros__parameters:\n    vehicle: {mass_kg: -1.0}\n",
     ["vehicle.mass_kg", "-1.0", ">= 1"]),
    ("trackdyn_odom:\n  ros__parameters:\n    vehicle: {mass_kg: 0}\n",
     ["vehicle.mass_kg", ">= 1"]),
    ("trackdyn_odom:\n  ros__parameters:\n    vehicle: {road_wheels: 1}\n",
     ["vehicle.road_wheels", "1", ">= 2"]),
    ("trackdyn_odom:\n  ros__parameters:\n    vehicle: {road_wheels: 2.5}\n",
     ["vehicle.road_wheels", "whole"]),
    ("trackdyn_odom:\n  ros__parameters:\n    vehicle: {road_wheel_x_m: [1.0, 0.0, -1.0]}\n",
     ["vehicle.road_wheel_x_m", "3 entries", "4"]),
    ("trackdyn_odom:\n  ros__parameters:\n    vehicle: {road_wheel_x_m: [1.0, 0.3, 0.4, -1.0]}\n",
     ["vehicle.road_wheel_x_m", "decreasing"]),
    ("trackdyn_odom:\n  ros__parameters:\n    terrain: {shear_modulus_m: abc}\n",
     ["terrain.shear_modulus_m", "abc", "number"]),
    ("trackdyn_odom:\n  ros__parameters:\n    model: {shear_displacement: both}\n",
     ["model.shear_displacement", "resultant"]),
    ("trackdyn_odom:\n  ros__parameters:\n    terrain: {friction_angle_deg: 95}\n",
     ["terrain.friction_angle_deg", "<= 60"]),
    ("other_node:\n  ros__parameters: {}\n", ["trackdyn_odom", "other_node"]),
    ("trackdyn_odom: [1, 2\n", ["not valid YAML"]),
])
def test_bad_files_are_refused_with_key_and_value(tmp_path, body, words):
    path = write(tmp_path, body)
    with pytest.raises(ParameterError) as info:
        load(path)
    message = str(info.value)
    assert "\n" not in message
    for w in words:
        assert w in message, (w, message)


def test_missing_file_is_refused(tmp_path):
    with pytest.raises(ParameterError, match="not found"):
        load(tmp_path / "nope.yaml")


def test_bad_assignment_syntax():
    with pytest.raises(ParameterError, match="key=value"):
        parse_assignments(["terrain.lateral_shear_ratio"])


def test_boolean_is_not_a_number():
    with pytest.raises(ParameterError, match="number"):
        Parameters().replace({"vehicle.mass_kg": True})


def test_parameters_are_immutable_and_finite(sand):
    with pytest.raises(Exception):
        sand.vehicle.mass_kg = 1.0  # type: ignore[misc]
    assert all(math.isfinite(v) for v in sand.to_flat().values() if isinstance(v, float))


def test_parameter_reference_tables_are_the_spec():
    """doc/parameters.md's tables are generated from the one parameter specification."""
    from pathlib import Path

    from trackdyn_odom.model.parameters import NODE_SPECS, markdown_table

    reference = (Path(__file__).resolve().parents[1] / "doc" / "parameters.md").read_text()
    assert markdown_table(NODE_SPECS) in reference


def test_node_settings_share_the_spec_checks():
    from trackdyn_odom.model.parameters import NodeSettings

    assert NodeSettings.from_values({"rate_hz": 50}).rate_hz == 50.0
    for values, words in (({"rate_hz": -5.0}, ">= 1"), ({"input_unit": "furlongs"}, "one of"),
                          ({"pose_covariance_diagonal": [0.0] * 6}, "not all be 0"),
                          ({"twist_covariance_diagonal": [1.0] * 5}, "list of 6"),
                          ({"rate_hz_typo": 5.0}, "unknown")):
        with pytest.raises(ParameterError, match=words):
            NodeSettings.from_values(values)


def test_the_model_holds_no_ros_naming_rules():
    """The names ROS defines for every node, QoS policy names and topic-name validity are
    tools/io/rosnames.py's: model/parameters.py defines none of them, and names no ROS key."""
    import ast
    from pathlib import Path

    from trackdyn_odom.tools.io import rosnames

    source = (Path(__file__).resolve().parents[1] / "trackdyn_odom" / "model"
              / "parameters.py").read_text()
    tree = ast.parse(source)
    defined = {n.name for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.ClassDef))}
    defined |= {t.id for n in ast.walk(tree) if isinstance(n, (ast.Assign, ast.AnnAssign))
                for t in (n.targets if isinstance(n, ast.Assign) else [n.target])
                if isinstance(t, ast.Name)}
    assert not defined & set(rosnames.__all__), defined & set(rosnames.__all__)
    strings = {n.value for n in ast.walk(tree) if isinstance(n, ast.Constant)
               and isinstance(n.value, str)}
    for word in (*rosnames.ROS_KEYS, *rosnames.ROS_PREFIXES, "best_effort", "keep_last"):
        assert not [s for s in strings if word in s], word


def test_imports_go_one_way():
    """model imports nothing of tools/ros/cli; tools never imports ros or rclpy; inside tools
    each subpackage imports only those before it (tools/__init__.py's order)."""
    import ast
    from pathlib import Path

    from trackdyn_odom import tools

    pkg = Path(__file__).resolve().parents[1] / "trackdyn_odom"
    layers = list(tools.__all__)
    assert sorted(layers) == sorted(d.name for d in (pkg / "tools").iterdir()
                                    if (d / "__init__.py").is_file())
    forbidden = {"model": ("tools", "ros", "cli", "rclpy", "yaml", "rosbags"),
                 "tools": ("ros", "cli", "rclpy")}
    checked = 0
    for sub, bad in forbidden.items():
        for path in (pkg / sub).rglob("*.py"):
            parts = path.relative_to(pkg.parent).with_suffix("").parts
            here = list(parts[:-1])      # the package the module is in
            for node in ast.walk(ast.parse(path.read_text())):
                names = []
                if isinstance(node, ast.ImportFrom):
                    base = here[:len(here) - node.level + 1] if node.level else []
                    names = [".".join(base + ([node.module] if node.module else []))]
                    if node.module is None:
                        names = [f"{names[0]}.{a.name}" for a in node.names]
                elif isinstance(node, ast.Import):
                    names = [a.name for a in node.names]
                for name in names:
                    dotted = name.split(".")
                    top = dotted[1] if dotted[0] == "trackdyn_odom" and len(dotted) > 1 \
                        else dotted[0]
                    assert top not in bad, f"{path.name}: {name}"
                    if sub == "tools" and len(parts) > 3 and dotted[:2] == [
                            "trackdyn_odom", "tools"] and len(dotted) > 2:
                        checked += 1
                        assert layers.index(dotted[2]) <= layers.index(parts[2]), \
                            f"{'/'.join(parts)} imports {name}: against tools' layer order"
    assert checked > 30     # the walk saw the tools' own imports
