"""Parameter-file keys the way rcl reads them, one reader for the node and the offline tools.

The reader's precedence is checked against rcl itself: each case is also given to a real rclpy
node (with ``automatically_declare_parameters_from_overrides``) under the same name and
namespace, and both must give the same values.
"""
from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from trackdyn_odom.model.parameters import (OTHER_PACKAGE_NAMES, ParameterError, Parameters,
                                            other_names_table)
from trackdyn_odom.tools.io.paramfile import (WRITE_KEY, load, merge_sections, parameter_sections,
                                           read_ros_parameters, resolve, write_parameter_file)

REPO = Path(__file__).resolve().parents[1]


def block(**values) -> dict:
    return {"ros__parameters": values}


#: (files as {key: {name: value}}, the node's namespace, its name)
CASES = [
    ([{"/**": {"a": 2}, "trackdyn_odom": {"a": 1}}], "/", "trackdyn_odom"),
    ([{"trackdyn_odom": {"a": 1}, "/**": {"a": 2}}], "/", "trackdyn_odom"),
    ([{"/**/trackdyn_odom": {"a": 3}, "/trackdyn_odom": {"a": 1, "b": 1}}], "/", "trackdyn_odom"),
    ([{"/trackdyn_odom": {"a": 1}, "/**": {"a": 2}, "trackdyn_odom": {"a": 3}}], "/",
     "trackdyn_odom"),
    ([{"trackdyn_odom": {"a": 1}, "/ugv1/trackdyn_odom": {"a": 4, "e": 4}, "/ugv1/*": {"f": 5},
       "/**/trackdyn_odom": {"d": 3}, "/*": {"g": 6}, "/ugv1/**": {"h": 7}}], "/ugv1",
     "trackdyn_odom"),
    ([{"/ugv1/**": {"h": 7}, "/*/trackdyn_odom": {"i": 8}, "ugv1/sub/trackdyn_odom": {"j": 9}}],
     "/ugv1/sub", "trackdyn_odom"),
    ([{"/**": {"a": 2}}, {"trackdyn_odom": {"a": 1}, "/**": {"a": 5}}], "/", "trackdyn_odom"),
    ([{"trackdyn_odom": {"a": 1}, "/**": {"a": 2}}, {"/**": {"a": 3}, "trackdyn_odom": {"a": 4}}],
     "/", "trackdyn_odom"),
    ([{"/**": {"a": 2}, "/**/trackdyn_odom": {"b": 3}}], "/robot", "odom_left"),
]


def _write(tmp_path: Path, files: list[dict]) -> list[Path]:
    paths = []
    for i, f in enumerate(files):
        path = tmp_path / f"p{i}.yaml"
        path.write_text(yaml.safe_dump({k: block(**v) for k, v in f.items()}, sort_keys=False))
        paths.append(path)
    return paths


def _rcl_values(context, paths: list[Path], namespace: str, name: str) -> dict:
    from rclpy.node import Node

    args = ["--ros-args"] + [a for p in paths for a in ("--params-file", str(p))]
    node = Node(name, namespace=namespace, context=context, cli_args=args,
                automatically_declare_parameters_from_overrides=True)
    try:
        names = [n for n in node.list_parameters([], 0).names
                 if n not in ("use_sim_time", "start_type_description_service")]
        return {n: node.get_parameter(n).value for n in names}, node.get_fully_qualified_name()
    finally:
        node.destroy_node()


@pytest.mark.parametrize("files, namespace, name", CASES)
def test_reader_resolves_keys_as_rcl_does(context, tmp_path, files, namespace, name):
    paths = _write(tmp_path, files)
    expected, fqn = _rcl_values(context, paths, namespace, name)
    resolved = resolve(merge_sections(parameter_sections(p) for p in paths), fqn)
    assert resolved.values == expected, (resolved.keys, fqn)


@pytest.mark.parametrize("text, namespace", [
    ("ugv1:\n  trackdyn_odom:\n    ros__parameters:\n      a: 1\n"
     "/**:\n  ros__parameters:\n    a: 2\n    b: 2\n", "/ugv1"),
    ("/ugv1:\n  '*':\n    ros__parameters:\n      a: 1\n"
     "  trackdyn_odom:\n    ros__parameters:\n      a: 3\n", "/ugv1"),
    ("/**:\n  ros__parameters:\n    a: 2\nugv1:\n  trackdyn_odom:\n    ros__parameters:\n"
     "      a: 1\n", "/ugv1"),
])
def test_nested_namespaces_as_rcl_reads_them(context, tmp_path, text, namespace):
    path = tmp_path / "nested.yaml"
    path.write_text(text)
    expected, fqn = _rcl_values(context, [path], namespace, "trackdyn_odom")
    assert resolve(parameter_sections(path), fqn).values == expected


def test_tools_read_a_wildcard_and_a_node_block_as_the_node_does(tmp_path):
    """simulate/replay took the trackdyn_odom block and ignored /** (endpoint
    (91.9, 68.0) instead of the node's (36.5, 22.1))."""
    path = tmp_path / "both.yaml"
    path.write_text("/**:\n  ros__parameters:\n    terrain.lateral_shear_ratio: 0.4\n"
                    "    vehicle.mass_kg: 8000.0\n"
                    "trackdyn_odom:\n  ros__parameters:\n    vehicle.mass_kg: 9000.0\n")
    p, _ = load(path)
    assert p.terrain.lateral_shear_ratio == 0.4 and p.vehicle.mass_kg == 9000.0
    path.write_text("trackdyn_odom:\n  ros__parameters:\n    vehicle.mass_kg: 9000.0\n"
                    "/**:\n  ros__parameters:\n    vehicle.mass_kg: 8000.0\n")
    assert load(path)[0].vehicle.mass_kg == 8000.0        # the later key wins, as in rcl


@pytest.mark.parametrize("key", ["/ugv1/trackdyn_odom", "/**/trackdyn_odom", "ugv1/trackdyn_odom",
                                 "/**", "/*"])
def test_tools_accept_every_key_form_of_the_node(tmp_path, key):
    path = tmp_path / "k.yaml"
    path.write_text(f"{key}:\n  ros__parameters:\n    vehicle.mass_kg: 9000.0\n")
    assert load(path)[0].vehicle.mass_kg == 9000.0


def test_tools_refuse_a_file_for_several_nodes_and_one_for_no_node(tmp_path):
    path = tmp_path / "two.yaml"
    path.write_text("/ugv1/trackdyn_odom:\n  ros__parameters: {}\n"
                    "/ugv2/trackdyn_odom:\n  ros__parameters: {}\n")
    with pytest.raises(ParameterError, match="/ugv1/trackdyn_odom, /ugv2/trackdyn_odom"):
        load(path)
    path.write_text("/ugv1/other:\n  ros__parameters: {}\n")
    with pytest.raises(ParameterError, match="no entry for the node /trackdyn_odom"):
        load(path)


def test_shared_keys_may_carry_other_nodes_parameters(tmp_path):
    path = tmp_path / "bringup.yaml"
    path.write_text("/**:\n  ros__parameters:\n    use_sim_time: true\n"
                    "    wheel_radius: 0.2\n    publish_rate: 50.0\n"
                    "    qos_overrides./odom.publisher.reliability: best_effort\n"
                    "    vehicle.mass_kg: 9000.0\n"
                    "ekf_filter_node:\n  ros__parameters:\n    frequency: 30.0\n")
    p, extras = load(path)
    assert p.vehicle.mass_kg == 9000.0
    assert extras == {"use_sim_time": True,
                      "qos_overrides./odom.publisher.reliability": "best_effort"}
    # a name of ours mistyped under /** is refused, and so is any unknown name under our key
    path.write_text("/**:\n  ros__parameters:\n    vehicle.mass_kgg: 9000.0\n")
    with pytest.raises(ParameterError, match="vehicle.mass_kgg.*did you mean 'vehicle.mass_kg'"):
        load(path)
    path.write_text("trackdyn_odom:\n  ros__parameters:\n    wheel_separation_multiplier: 1.1\n")
    with pytest.raises(ParameterError,
                       match="wheel_separation_multiplier.*did you mean 'kinematic.tread_mult"):
        load(path)


def test_aliases_are_refused_before_anything_is_expanded(tmp_path):
    """rcl refuses aliases after expanding them (71 s and 926 MB for 358 bytes)."""
    path = tmp_path / "alias.yaml"
    path.write_text("/**:\n  ros__parameters:\n    vehicle.mass_kg: &m 9000.0\n"
                    "    vehicle.yaw_inertia_kgm2: *m\n")
    with pytest.raises(ParameterError, match="aliases .*line 3.*rcl refuses them"):
        load(path)


def test_written_files_apply_under_any_name_and_namespace(tmp_path):
    path = tmp_path / "w.yaml"
    write_parameter_file(path, Parameters().replace({"vehicle.mass_kg": 9000.0}), "test")
    assert list(yaml.safe_load(path.read_text())) == [WRITE_KEY] == ["/**"]
    sections = parameter_sections(path)
    for fqn in ("/trackdyn_odom", "/ugv1/trackdyn_odom", "/a/b/odom_left"):
        assert resolve(sections, fqn).values["vehicle.mass_kg"] == 9000.0


@pytest.mark.parametrize("name", sorted(p.name for p in (REPO / "config").glob("*.yaml")
                                        if p.name != "ekf_example.yaml"))
def test_shipped_files_apply_in_a_namespace(name):
    sections = parameter_sections(REPO / "config" / name)
    assert resolve(sections, "/ugv1/trackdyn_odom").values == \
        read_ros_parameters(REPO / "config" / name)


def test_reference_maps_diff_drive_and_robot_localization_names():
    reference = (REPO / "doc" / "parameters.md").read_text()
    assert other_names_table() in reference
    assert {"wheel_separation", "wheel_radius", "wheel_separation_multiplier", "odom_frame_id",
            "base_frame_id", "enable_odom_tf", "publish_rate"} <= set(OTHER_PACKAGE_NAMES)

