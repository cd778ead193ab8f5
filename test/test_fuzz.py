"""Fuzzing every subcommand in real subprocesses on random and hostile inputs (hypothesis).

Each case asserts what every entry point promises: exit status 0 or 2, never a
traceback on stderr, an error is one line, no output file changed when the command fails, a
bounded run time, and on success a valid output (JSON without NaN tokens, a CSV with the
header, a readable bag). The inputs are generated files: CSVs and parameter YAMLs from
hypothesis strategies (structured rows and documents, then mutated with hostile bytes), and
real rosbag2 bags whose sides, truth, gaps, payloads and files are each drawn from normal and
hostile variants.

The default profile is a few examples per subcommand, derandomised (the same in every CI
run); TRACKDYN_ODOM_FUZZ=large draws 10x as many, at random.
"""
from __future__ import annotations

import json
import math
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from test_input_validation import digest, leftovers, run_cli, text, write_bag

LARGE = os.environ.get("TRACKDYN_ODOM_FUZZ", "").lower() == "large"
REPO = Path(__file__).resolve().parents[1]


def fuzz_settings(examples: int):
    return settings(max_examples=examples * (10 if LARGE else 1), deadline=None,
                    derandomize=not LARGE, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                           HealthCheck.function_scoped_fixture])


def strict_json(raw: str):
    def refuse(token: str):
        raise AssertionError(f"invalid JSON token {token}")
    return json.loads(raw, parse_constant=refuse)


def check(res, elapsed: float, bound_s: float, before: dict[Path, object]) -> bool:
    """The promises of every entry point; returns whether the command succeeded."""
    err = text(res)
    assert res.returncode in (0, 2), (res.returncode, err[-3000:])
    assert "Traceback" not in err, err[-3000:]
    assert elapsed < bound_s, elapsed
    if res.returncode == 2:
        lines = [ln for ln in err.strip().splitlines() if ": error: " in ln or "usage:" in ln
                 or ln.startswith(("usage", "trackdyn-odom"))]
        assert lines, err[-2000:]
        assert all(len(ln) <= 400 for ln in err.strip().splitlines()), err[:2000]
        for path, old in before.items():
            assert digest(path) == old, f"{path} changed although the command failed"
    for path in before:
        if path.parent.exists():
            assert leftovers(path.parent) == [], leftovers(path.parent)
    return res.returncode == 0


# -- generated inputs --------------------------------------------------------------------------

HOSTILE_NUMBERS = ["nan", "inf", "-inf", "1e308", "-1e308", "1e-320", "0", "-0", "1e9",
                   "9" * 400, "0x10", "1_000", " 2 ", "", "abc", "\x00", "é"]
numbers = st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(repr),
                    st.floats(-6, 6).map(lambda v: f"{v:.3f}"), st.sampled_from(HOSTILE_NUMBERS))


@st.composite
def csv_files(draw) -> bytes:
    header = draw(st.sampled_from(["t,u_l,u_r", "u_r,t,u_l,extra", "t,u_l", "time,left,right",
                                   "t,u_l,u_r,t", ""]))
    rows = []
    t = draw(st.floats(-10, 10))
    for _ in range(draw(st.integers(0, 12))):
        t += draw(st.sampled_from([0.01, 0.5, 3.0, -1.0, 0.0, 1e6, 1e9]))
        cells = [f"{t:g}", draw(numbers), draw(numbers)]
        if draw(st.booleans()):
            cells = draw(st.permutations(cells))
        rows.append(",".join(cells[:draw(st.integers(1, 4))]))
    body = (header + "\n" + "\n".join(rows) + "\n").encode("utf-8", "surrogatepass")
    mutation = draw(st.sampled_from(["none", "none", "bytes", "truncate", "latin1", "nul",
                                     "crlf", "bom"]))
    if mutation == "bytes":
        at = draw(st.integers(0, len(body)))
        body = body[:at] + draw(st.binary(min_size=1, max_size=40)) + body[at:]
    elif mutation == "truncate":
        body = body[:draw(st.integers(0, len(body)))]
    elif mutation == "latin1":
        body = body.replace(b"t", "\xe9".encode("latin-1"), 1)
    elif mutation == "nul":
        body = body.replace(b",", b",\x00", 1)
    elif mutation == "crlf":
        body = body.replace(b"\n", b"\r\n")
    elif mutation == "bom":
        body = b"\xef\xbb\xbf" + body
    return body


yaml_scalars = st.one_of(st.none(), st.booleans(), st.integers(-10 ** 20, 10 ** 20),
                         st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=20))
KEYS = ["vehicle", "terrain", "model", "kinematic", "mass_kg", "friction_angle_deg",
        "rate_hz", "input_timeout_s", "vehicle.mass_kg", "terrain.lateral_shear_ratio",
        "road_wheel_x_m", "quadrature_points", "bogus", "/**", "ros__parameters"]
yaml_trees = st.recursive(yaml_scalars, lambda children: st.one_of(
    st.lists(children, max_size=5), st.dictionaries(st.sampled_from(KEYS), children,
                                                    max_size=5)), max_leaves=25)


@st.composite
def yaml_files(draw) -> bytes:
    import yaml

    tree = draw(yaml_trees)
    if draw(st.booleans()):
        tree = {"trackdyn_odom": {"ros__parameters": tree if isinstance(tree, dict)
                                  else {"vehicle": tree}}}
    body = yaml.safe_dump(tree, allow_unicode=True).encode()
    mutation = draw(st.sampled_from(["none", "none", "bytes", "truncate", "alias", "dup",
                                     "tabs"]))
    if mutation == "bytes":
        at = draw(st.integers(0, len(body)))
        body = body[:at] + draw(st.binary(min_size=1, max_size=30)) + body[at:]
    elif mutation == "truncate":
        body = body[:draw(st.integers(0, len(body)))]
    elif mutation == "alias":
        levels = draw(st.integers(1, 12))
        bomb = ["a0: &a0 [x, x, x, x, x, x, x, x]"] + [
            f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 8) + "]" for i in range(1, levels)]
        body = ("\n".join(bomb) + "\n").encode() + body.replace(b"null", f"*a{levels - 1}"
                                                                .encode(), 1)
    elif mutation == "dup":
        body = body + body
    elif mutation == "tabs":
        body = body.replace(b"  ", b"\t")
    return body


@dataclass(frozen=True)
class BagSpec:
    seconds: float
    left: str
    right: str
    truth: str
    gap_s: float
    corrupt: str


SIDES = ["ok", "ok", "nan", "inf", "huge", "garbage", "missing"]
#: hostile truth: quaternions scaled or zero, an absurd yaw rate, a teleport, one
#: sample, epoch header stamps in a bag on bag time
TRUTH_17 = ["scaled_q", "zero_q", "wild_rate", "jump", "one", "epoch"]
bag_specs = st.builds(BagSpec, seconds=st.sampled_from([0.2, 1.0, 6.0, 12.0]),
                      left=st.sampled_from(SIDES), right=st.sampled_from(SIDES),
                      truth=st.sampled_from(["ok", "ok", "none", "nan", "still", "huge", "dup",
                                             *TRUTH_17]),
                      gap_s=st.sampled_from([0.0, 0.0, 2.0, 3.6e6]),
                      corrupt=st.sampled_from(["none", "none", "none", "truncate",
                                               "metadata_junk", "metadata_bomb",
                                               "no_metadata"]))


def make_bag(spec: BagSpec, path: Path) -> Path:
    """A real bag after the spec (a side 'missing' has its samples on another topic)."""
    def side(kind: str, base: float):
        return {"ok": lambda k: base, "nan": lambda k: math.nan if k % 3 else base,
                "inf": lambda k: math.inf, "huge": lambda k: 1e308,
                "garbage": lambda k: base, "missing": lambda k: base}[kind]

    truth_x = {"nan": lambda k, s: math.nan if k == 3 else s, "still": lambda k, s: 0.0,
               "huge": lambda k, s: 1e300}.get(spec.truth, lambda k, s: s)
    truth_x = {"jump": lambda k, s: 1e6 if k == 4 else s}.get(spec.truth, truth_x)

    def quaternion(scale: float, zero_at: int = -1):
        return lambda k, s: (0.0, 0.0, 0.0, 0.0) if k == zero_at else (
            0.0, 0.0, scale * math.sin(0.01 * s), scale * math.cos(0.01 * s))

    extra = {"scaled_q": {"orientation": quaternion(7.0)},
             "zero_q": {"orientation": quaternion(1.0, zero_at=3)},
             "wild_rate": {"yaw_rate": lambda k, s: 1e300 if k == 2 else 0.02},
             "one": {"truth_count": 1},
             "epoch": {"truth_stamp": lambda k, t: t + 1_700_000_000 * 10 ** 9}
             }.get(spec.truth, {})
    write_bag(path, seconds=spec.seconds, left=side(spec.left, 1.0),
              right=side(spec.right, 1.3), truth=spec.truth != "none", truth_x=truth_x,
              gap_s=spec.gap_s, garbage_every=3 if "garbage" in (spec.left, spec.right) else 0,
              truth_dup=spec.truth == "dup", **extra)
    for kind, topic in ((spec.left, "/left_sprocket_speed"), (spec.right, "/right_sprocket_speed")):
        if kind == "missing":               # the bag's index names another topic
            meta = path / "metadata.yaml"
            meta.write_text(meta.read_text().replace(topic, "/elsewhere"))
    storage = next(path.glob("*.mcap"))
    if spec.corrupt == "truncate":
        storage.write_bytes(storage.read_bytes()[: storage.stat().st_size // 2])
    elif spec.corrupt == "metadata_junk":
        (path / "metadata.yaml").write_bytes(b"\xff\xfe junk: [")
    elif spec.corrupt == "metadata_bomb":
        bomb = ["a0: &a0 [x, x, x, x, x, x, x, x, x]"] + [
            f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]" for i in range(1, 10)]
        meta = path / "metadata.yaml"
        meta.write_text("\n".join(bomb) + "\n" + meta.read_text())
    elif spec.corrupt == "no_metadata":
        (path / "metadata.yaml").unlink()
    return path


def _fresh(tmp_path: Path, name: str) -> Path:
    d = tmp_path / name
    shutil.rmtree(d, ignore_errors=True)
    d.mkdir(parents=True)
    return d


def _previous(path: Path, content: str = "previous output\n") -> dict[Path, object]:
    path.write_text(content)
    return {path: digest(path)}


# -- the subcommands ---------------------------------------------------------------------------

RATES = ["100", "50", "1", "0", "-1", "nan", "inf", "1e9", "2000", "abc"]
SETS = ["terrain.lateral_shear_ratio=0.4", "vehicle.mass_kg=-1", "vehicle.mass_kg=1e308",
        "terrain.friction_angle_deg=89.9", "vehicle.road_wheels=1000000", "bogus=1",
        "vehicle.road_wheel_x_m=[1, 0.5]", "vehicle.contact_length_m=0.5", "=", "x",
        "model.max_substeps=1e12", "vehicle.cog_height_m=5"]


NORMAL = BagSpec(6.0, "ok", "ok", "ok", 0.0, "none")       # the success path, every run
GAPPY = BagSpec(6.0, "ok", "nan", "ok", 3.6e6, "none")


@fuzz_settings(8)
@example(csv=b"t,u_l,u_r\n0,0,0\n0.5,2,2.6\n3,1,1\n", rate="100", sets=[])
@given(csv=csv_files(), rate=st.sampled_from(RATES), sets=st.lists(st.sampled_from(SETS),
                                                                    max_size=2))
def test_fuzz_simulate(cli_cmd, tmp_path, csv, rate, sets):
    d = _fresh(tmp_path, "simulate")
    src, out = d / "in.csv", d / "out.csv"
    src.write_bytes(csv)
    before = _previous(out)
    res, elapsed = run_cli(cli_cmd, "simulate", "--input", src, "--output", out, "--rate", rate,
                           *[a for s in sets for a in ("--set", s)], timeout_s=120)
    ok = check(res, elapsed, 60.0, before)
    if ok:
        assert out.read_text().startswith("t,dyn_x,dyn_y")
    assert ok or rate != "100" or not csv.startswith(b"t,u_l,u_r\n0,0,0\n0.5,2,")


@fuzz_settings(10)
@given(body=yaml_files())
def test_fuzz_parameter_files(cli_cmd, tmp_path, body):
    d = _fresh(tmp_path, "yaml")
    path, out = d / "p.yaml", d / "out.csv"
    path.write_bytes(body)
    before = _previous(out)
    res, elapsed = run_cli(cli_cmd, "simulate", "--params", path, "--output", out,
                           timeout_s=120, address_space=4_000_000_000)
    check(res, elapsed, 30.0, before)


@fuzz_settings(200)
@given(body=yaml_files())
def test_fuzz_parameter_files_in_process(tmp_path_factory, body):
    """Many more documents through the loader itself: a ParameterError or a result, fast."""
    import time

    from trackdyn_odom.model.parameters import NODE_KEYS, ParameterError
    from trackdyn_odom.tools.io.paramfile import load

    path = tmp_path_factory.mktemp("y") / "p.yaml"
    path.write_bytes(body)
    t0 = time.monotonic()
    try:
        load(path, None, NODE_KEYS)
    except ParameterError as exc:
        assert "\n" not in str(exc) and len(str(exc)) < 2000
    assert time.monotonic() - t0 < 5.0


OUTPUTS = ["file", "file", "link", "in_bag", "device"]


@fuzz_settings(8)
@example(spec=NORMAL, with_plots=True, delay="auto", output="file")
@example(spec=GAPPY, with_plots=False, delay="auto", output="file")
@example(spec=NORMAL, with_plots=False, delay="0", output="in_bag")
@example(spec=BagSpec(6.0, "ok", "ok", "jump", 0.0, "none"), with_plots=False, delay="0",
         output="device")
@example(spec=BagSpec(6.0, "ok", "ok", "epoch", 0.0, "none"), with_plots=False, delay="0",
         output="link")
@given(spec=bag_specs, with_plots=st.booleans(), delay=st.sampled_from(["0", "auto", "-1",
                                                                        "1e9", "nan"]),
       output=st.sampled_from(OUTPUTS))
def test_fuzz_replay(cli_cmd, tmp_path, spec, with_plots, delay, output):
    import stat

    d = _fresh(tmp_path, "replay")
    bag = make_bag(spec, d / "bag")
    out = d / "report.json"
    before = _previous(out)
    target = out
    if output == "link":                    # the link stays, the file it names is written
        target = d / "link.json"
        target.symlink_to(out)
    elif output == "in_bag":                # an output that would overwrite an input
        target = next(bag.glob("*.mcap"), bag / "metadata.yaml")
        before[bag] = digest(bag)
    elif output == "device":                # never renamed over (a copy of /dev/null)
        target = d / "null"
        try:
            os.mknod(target, 0o666 | stat.S_IFCHR, os.makedev(1, 3))
        except OSError:
            target = out
    args = ["--plots", d / "plots"] if with_plots else []
    res, elapsed = run_cli(cli_cmd, "replay", bag, "--output", target, "--truth-delay", delay,
                           *args, timeout_s=120)
    ok = check(res, elapsed, 60.0, before)
    if output == "in_bag":
        assert not ok and "refusing to write" in text(res), text(res)[-2000:]
        return
    if target.name == "null":
        assert stat.S_ISCHR(os.lstat(target).st_mode)
    if output == "link":
        assert target.is_symlink()
    if ok and target.name != "null":
        rep = strict_json(out.read_text())
        assert rep["model_steps"] > 0
    assert ok or spec != NORMAL, text(res)


@fuzz_settings(5)
@example(spec=NORMAL, fit=None, settle="0")
@example(spec=GAPPY, fit="kinematic.tread_multiplier", settle="1")
@example(spec=BagSpec(6.0, "ok", "ok", "wild_rate", 0.0, "none"), fit=None, settle="0")
@given(spec=bag_specs, fit=st.sampled_from([None, "kinematic.tread_multiplier", ",", "x",
                                            "terrain.lateral_shear_ratio",
                                            "vehicle.mass_kg", "kinematic.nope,,"]),
       settle=st.sampled_from(["0", "5", "-1", "nan", "1e9"]))
def test_fuzz_calibrate(cli_cmd, tmp_path, spec, fit, settle):
    d = _fresh(tmp_path, "calibrate")
    bag = make_bag(spec, d / "bag")
    out = d / "fitted.yaml"
    before = _previous(out)
    args = ["--fit", fit] if fit is not None else ["--fit", "kinematic.tread_multiplier"]
    res, elapsed = run_cli(cli_cmd, "calibrate", bag, "--output", out, "--settle-s", settle,
                           *args, timeout_s=180)
    ok = check(res, elapsed, 120.0, before)
    assert ok or spec not in (NORMAL, GAPPY) or settle != "0", text(res)
    if ok:
        from trackdyn_odom.model.parameters import NODE_KEYS
        from trackdyn_odom.tools.io.paramfile import load

        load(out, None, NODE_KEYS)                     # a file the tools (and node) load


@fuzz_settings(2)
@example(train=NORMAL, test=GAPPY, jobs="2")
@given(train=bag_specs, test=bag_specs, jobs=st.sampled_from(["1", "2", "0", "100000"]))
def test_fuzz_evaluate(cli_cmd, tmp_path, train, test, jobs):
    d = _fresh(tmp_path, "evaluate")
    a, b = make_bag(train, d / "train"), make_bag(test, d / "test")
    out = d / "eval.json"
    before = _previous(out)
    res, elapsed = run_cli(cli_cmd, "evaluate", "--train", a, "--test", b, "--output", out,
                           "--jobs", jobs, "--fit", "terrain.lateral_shear_ratio",
                           timeout_s=300)
    ok = check(res, elapsed, 240.0, before)
    assert ok or (train, test) != (NORMAL, GAPPY), text(res)
    if ok:
        strict_json(out.read_text())


NOISE = ["", "sigma=0.02,dropout=0.01,seed=3", "sigma=nan", "dropout=1", "seed=-1",
         "quantum=1e308", "sigma=", "x=1", ",,,", "sigma=1e308"]


@fuzz_settings(3)
@example(name="pivot", noise="sigma=0.02,dropout=0.01,seed=3", truth=[], where="nested/deeper")
@given(name=st.sampled_from(["circle", "pivot", "nope"]), noise=st.sampled_from(NOISE),
       truth=st.sampled_from([[], ["--truth-set", "terrain.lateral_shear_ratio=0.5"],
                              ["--truth-set", "terrain.friction_angle_deg=89"],
                              ["--truth-set", "bogus"]]),
       where=st.sampled_from(["new", "exists", "nested/deeper"]))
def test_fuzz_scenario(cli_cmd, tmp_path, name, noise, truth, where):
    d = _fresh(tmp_path, "scenario")
    bag = d / where / "bag" if where != "exists" else d / "bag"
    before: dict[Path, object] = {}
    if where == "exists":
        bag.mkdir()
        (bag / "keep").write_text("mine\n")
        before = {bag: digest(bag)}
    res, elapsed = run_cli(cli_cmd, "scenario", name, "--output", bag, "--noise", noise,
                           *truth, timeout_s=120)
    if check(res, elapsed, 60.0, before):
        from trackdyn_odom.tools.io.bagio import read_bag

        assert read_bag(bag).truth is not None
    elif where != "exists":
        assert not bag.exists()


@fuzz_settings(3)
@example(spec=GAPPY, rate="20", clock="40", topics=[], gap=[])
@given(spec=bag_specs, rate=st.sampled_from(["20", "5", "0", "-1", "1e9", "nan"]),
       clock=st.sampled_from(["40", "0", "1e12", "-5", "1000"]),
       topics=st.sampled_from([[], ["--topics", "/left_sprocket_speed"],
                               ["--topics", "/nothing"], ["--topics"]]),
       gap=st.sampled_from([[], ["--max-gap", "0.5"], ["--max-gap", "-1"]]))
def test_fuzz_play(cli_cmd, tmp_path, spec, rate, clock, topics, gap):
    d = _fresh(tmp_path, "play")
    bag = make_bag(spec, d / "bag")
    if spec.gap_s > 100 and not gap:
        gap = ["--max-gap", "0.5"]       # else played in real time, as ros2 bag play does
    res, elapsed = run_cli(cli_cmd, "play", bag, "--rate", rate, "--clock-hz", clock, *topics,
                           *gap, timeout_s=120)
    check(res, elapsed, 60.0, {})


@fuzz_settings(2)
@example(topics=["odom"], storage="sqlite3", duration="0.5")
@given(topics=st.lists(st.sampled_from(["odom", "odom:nav_msgs/msg/Odometry", "x:foo/msg/Bar",
                                        ":", "/a/b:std_msgs/msg/Float64", "tf:bogus"]),
                       min_size=1, max_size=3),
       storage=st.sampled_from(["mcap", "sqlite3"]),
       duration=st.sampled_from(["0.5", "0", "-1", "inf"]))
def test_fuzz_record(cli_cmd, tmp_path, topics, storage, duration):
    d = _fresh(tmp_path, "record")
    bag = d / "rec"
    res, elapsed = run_cli(cli_cmd, "record", bag, "--topics", *topics, "--storage", storage,
                           "--duration", duration, timeout_s=120)
    if check(res, elapsed, 60.0, {}):
        assert (bag / "metadata.yaml").is_file()
    else:
        assert not bag.exists()


@pytest.mark.parametrize("args", [
    ["demo", "--rate", "0"], ["demo", "--rate", "inf"],
    ["demo", "--params", "/nonexistent.yaml", "--output", "{d}/demo"],
    ["demo", "--test", "{d}/nothing", "--output", "{d}/demo"],
    ["demo", "--train", "{d}", "--output", "{d}/demo"],
    ["bench", "--hours", "0"], ["bench", "--hours", "1e9"], ["bench", "--node-seconds", "-3"],
    ["bench", "--output", "{d}/missing/out.json"],
])
def test_fuzz_demo_and_bench_options(cli_cmd, tmp_path, args):
    """Their full runs are minutes (test_bags runs the demo); every refusal comes first."""
    demo_out = tmp_path / "demo"
    demo_out.mkdir()
    before = _previous(demo_out / "report.json", '{"previous": true}\n')
    args = [a.replace("{d}", str(tmp_path)) for a in args]
    res, elapsed = run_cli(cli_cmd, *args, timeout_s=120)
    assert res.returncode == 2, text(res)[-2000:]
    check(res, elapsed, 60.0, before)


@pytest.mark.slow
def test_bench_tiny_run_writes_valid_json(cli_cmd, tmp_path):
    out = tmp_path / "bench.json"
    res, elapsed = run_cli(cli_cmd, "bench", "--hours", "0.001", "--no-accuracy",
                           "--node-seconds", "0", "--output", out, timeout_s=900)
    assert check(res, elapsed, 900.0, {})
    strict_json(out.read_text())
