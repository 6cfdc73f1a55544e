"""Hostile input (docs/limits.md): file policy, bounds, one validation, message form.

Every case is bad input: exit code 2, one ``error: place: key: message`` line per problem, no
traceback, nothing written, and no file content echoed. Nothing here can hang: non-regular
files are refused before they are opened, and every limit is checked before work starts.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest
import yaml

from rmpc_cli.cli import app
from rmpc_cli.config import limits, registry
from tests import helpers
from tests.helpers import runner, write_spec

ROOT = Path(__file__).resolve().parents[2]
STEP = """\
name: t
controller:
  model: weight_tuning
  ts: 0.2
reference:
  shape: step
simulation:
  duration: 1.0
"""
WAYPOINTS = """\
name: w
controller:
  model: velocity
reference:
  shape: waypoints
  file: {file}
simulation:
  duration: 1.0
"""
POINTS = "x,y\n0,0\n10,0\n20,1\n30,3\n"
SECRET = "root:$6$s3cr3tHash:19000:0:99999:7:::"



@pytest.fixture(autouse=True)
def _in_tmp(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)


#: ``write(folder, text, name="spec.yaml") -> path`` (:func:`tests.helpers.write_spec`)
write = write_spec


def refused(*args: str, count: int = 1) -> list[str]:
    """Invoke ``rmpc ARGS``; check exit 2, ``count`` error lines, no traceback, nothing written
    (:func:`tests.helpers.refused`); return the lines without their ``error: `` prefix."""
    return helpers.refused(*args, count=count, absent="out")


def run_refused(spec: Path, *args: str, count: int = 1) -> list[str]:
    """Both ``validate`` and ``run`` refuse ``spec`` with the same lines."""
    lines = refused("validate", str(spec), *args, count=count)
    assert refused("run", str(spec), "--out", "out", "--no-plots", *args, count=count) == lines
    return lines


def located(line: str, path: Path, key: str) -> int:
    """The line number of ``path:N: key: ...`` (:func:`tests.helpers.located`)."""
    number = helpers.located(line, path, key)
    assert number is not None, line
    return number


# ----------------------------------------------------------------------- files a spec names

def test_a_data_file_outside_the_spec_folder_and_cwd_is_refused(tmp_path: Path) -> None:
    outside = tmp_path / "elsewhere"
    write(outside, POINTS, "wp.csv")
    spec = write(tmp_path / "specs", WAYPOINTS.format(file="../elsewhere/wp.csv"))
    os.chdir(tmp_path / "specs")  # the current folder no longer contains the file
    [line] = run_refused(spec)
    assert located(line, spec, "reference.file") == 6
    assert "outside the spec's folder" in line
    assert "--allow-dir" in line
    # explicitly allowed on the command line: accepted, and the run copies it
    res = runner.invoke(app, ["validate", str(spec), "--allow-dir", str(outside)])
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["run", str(spec), "--allow-dir", str(outside), "--no-plots",
                              "--out", str(tmp_path / "res")])
    assert res.exit_code == 0, res.output
    [copy] = (tmp_path / "res").rglob("waypoints.csv")
    assert copy.read_text() == POINTS


def test_an_absolute_path_and_a_symlink_out_are_refused(tmp_path: Path) -> None:
    secret = tmp_path / "private" / "shadow.csv"
    write(secret.parent, f"{SECRET}\n", secret.name)
    work = tmp_path / "work"
    spec = write(work, WAYPOINTS.format(file=secret))
    link = work / "link.csv"
    link.symlink_to(secret)
    os.chdir(work)
    for given in (spec, write(work, WAYPOINTS.format(file="link.csv"), "linked.yaml")):
        [line] = run_refused(given)
        assert "reference.file" in line
        assert "outside" in line
        assert "s3cr3t" not in line


@pytest.mark.parametrize("target", ["/proc/self/environ", "/etc/shadow", "/etc/passwd"])
def test_system_files_are_refused_without_echo(tmp_path: Path, target: str) -> None:
    spec = write(tmp_path, WAYPOINTS.format(file=target))
    [line] = run_refused(spec)
    assert "reference.file" in line
    assert "PATH=" not in line
    assert "root:" not in line


def test_proc_stays_refused_even_when_allowed(tmp_path: Path) -> None:
    spec = write(tmp_path, WAYPOINTS.format(file="/proc/self/environ"))
    [line] = run_refused(spec, "--allow-dir", "/proc")
    assert "files under /proc" in line
    assert "PATH=" not in line


def test_a_bad_csv_never_echoes_its_content(tmp_path: Path) -> None:
    write(tmp_path, f"{SECRET}\n1,2\n3,4\n", "wp.csv")
    spec = write(tmp_path, WAYPOINTS.format(file="wp.csv"))
    [line] = run_refused(spec)
    assert "no 'x' column" in line
    assert "s3cr3t" not in line
    assert "$6$" not in line
    write(tmp_path, f"x,y\n0,0\n1,{SECRET}\n", "wp.csv")
    [line] = run_refused(spec)
    assert "line 3: y value is not a finite number" in line
    assert "s3cr3t" not in line


def test_a_fifo_as_data_file_or_spec_is_refused_without_opening(tmp_path: Path) -> None:
    # opening a FIFO for reading would block until a writer comes: the test would hang
    os.mkfifo(tmp_path / "wp.csv")
    spec = write(tmp_path, WAYPOINTS.format(file="wp.csv"))
    [line] = run_refused(spec)
    assert "not a regular file" in line
    os.mkfifo(tmp_path / "fifo.yaml")
    [line] = run_refused(tmp_path / "fifo.yaml")
    assert line == f"{tmp_path / 'fifo.yaml'}: not a regular file (FIFOs, devices and sockets" \
                   " are refused)"
    [line] = refused("sweep", "alpha", "--spec", str(tmp_path / "fifo.yaml"), "--values", "1")
    assert "not a regular file" in line


def test_dev_zero_as_spec_is_refused(tmp_path: Path) -> None:
    [line] = run_refused(Path("/dev/zero"))
    assert line.startswith("/dev/zero: not a regular file")


def test_a_spec_over_the_size_limit_is_refused_before_reading(tmp_path: Path) -> None:
    spec = write(tmp_path, STEP + "description: '" + "x" * limits.MAX_SPEC_BYTES + "'\n")
    [line] = run_refused(spec)
    assert f"over the limit of {limits.MAX_SPEC_BYTES} bytes" in line


def test_a_data_file_over_its_limit_is_refused(tmp_path: Path,
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    from rmpc_cli.execution import experiment
    from rmpc_cli.references import waypoints

    # the file is read once, by the experiment's reader (waypoints parses what it is given)
    monkeypatch.setattr(experiment, "MAX_DATA_FILE_BYTES", 40)
    monkeypatch.setattr(waypoints, "MAX_DATA_FILE_BYTES", 40)
    write(tmp_path, POINTS * 3, "wp.csv")
    [line] = run_refused(write(tmp_path, WAYPOINTS.format(file="wp.csv")))
    assert "over the limit of 40 bytes" in line


@pytest.mark.parametrize("size", [limits.MAX_CSV_FIELD_CHARS + 1, 131_073])
def test_an_overlong_csv_field_is_exit_2(tmp_path: Path, size: int) -> None:
    write(tmp_path, 'x,y\n0,0\n1,"' + "9" * size + '"\n', "wp.csv")
    [line] = run_refused(write(tmp_path, WAYPOINTS.format(file="wp.csv")))
    assert "line 3" in line
    assert "999" not in line


# ------------------------------------------------------------------------------- bounds

def test_a_billion_laughs_alias_bomb_is_refused(tmp_path: Path) -> None:
    lines = ['a: &a ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    for prev, name in zip("abcdefgh", "bcdefghi", strict=True):
        lines.append(f"{name}: &{name} [" + ", ".join([f"*{prev}"] * 9) + "]")
    spec = write(tmp_path, STEP + "sweep:\n" + "".join(f"  {x}\n" for x in lines))
    [line] = run_refused(spec)
    assert f"more than {limits.MAX_YAML_NODES} YAML nodes with aliases expanded" in line
    assert re.match(rf"{re.escape(str(spec))}:\d+: sweep\.\w: ", line), line


def test_deep_nesting_is_refused(tmp_path: Path) -> None:
    deep = "[" * 5000 + "]" * 5000
    [line] = run_refused(write(tmp_path, STEP + f"description: {deep}\n"))
    assert f"nested deeper than {limits.MAX_YAML_DEPTH} levels" in line
    # depth reached through aliases counts too
    chain = "".join(f"  k{i}: &k{i} [*k{i - 1}]\n" for i in range(1, 60))
    [line] = run_refused(write(tmp_path, STEP + "sweep:\n  k0: &k0 [1]\n" + chain, "a.yaml"))
    assert "nested deeper than" in line
    assert "aliases expanded" in line


@pytest.mark.parametrize("settings", [
    ["simulation.duration=1e6"],
    ["simulation.duration=3", "controller.ts=1e-6"],
])
def test_steps_per_run_are_bounded(tmp_path: Path, settings: list[str]) -> None:
    spec = write(tmp_path, STEP)
    [line] = run_refused(spec, *(f"--set={item}" for item in settings))
    assert f"the limit is {limits.MAX_STEPS} steps" in line
    assert line.startswith(f"--set {settings[0]}: simulation.duration: ")
    # at the limit exactly: fine
    res = runner.invoke(app, ["validate", str(spec), "--set", "controller.ts=1e-6"])
    assert res.exit_code == 0, res.output


@pytest.mark.parametrize("setting", ["simulation.duration=1e308", "controller.ts=1e308",
                                     "vehicle.speed=1e300", "reference.amplitude=-1e300"])
def test_huge_numbers_are_refused_before_they_overflow(tmp_path: Path, setting: str) -> None:
    [line] = run_refused(write(tmp_path, STEP), "--set", setting)
    key = setting.partition("=")[0]
    assert line.startswith(f"--set {setting}: {key}: ")
    assert "beyond the limit" in line


@pytest.mark.parametrize("setting", ["vehicle.lr=1e-300", "vehicle.lr=5e-324",
                                     "plant.speed_scale=1e-12"])
def test_tiny_positive_numbers_are_refused_not_overflowed(tmp_path: Path, setting: str) -> None:
    # these used to leak numpy overflow warnings and exit 1 in the middle of a run
    [line] = run_refused(write(tmp_path, STEP), "--set", setting)
    assert "below the smallest allowed value" in line


def test_a_tiny_speed_on_a_path_is_refused(tmp_path: Path) -> None:
    spec = write(tmp_path, "name: p\ncontroller: {model: velocity}\nreference: {shape: circle}\n"
                           "vehicle: {speed: 1e-6}\n")
    [line] = run_refused(spec)
    assert located(line, spec, "vehicle.speed") == 4
    assert "the path driven once at 1e-06 m/s" in line
    assert f"the limit is {limits.MAX_STEPS} steps" in line


def test_a_huge_sweep_grid_is_refused_before_it_is_built(tmp_path: Path) -> None:
    spec = write(tmp_path, STEP)
    [line] = refused("sweep", "alpha", "horizon", "seed", "--spec", str(spec), "--values",
                     "1:2:100", "--values", "1:100", "--values", "0:99", "--out", "out")
    assert f"the grid has 1000000 points, over the limit of {limits.MAX_SWEEP_RUNS}" in line
    [line] = refused("sweep", "seed", "--spec", str(spec), "--values", "0:999999999",
                     "--out", "out")
    assert "more than" in line
    # the block of the spec is bounded too, in validate
    block = STEP + "sweep:\n  seed: [" + ", ".join(map(str, range(101))) + "]\n" \
        "  disturbance.output_offset: [" + ", ".join(map(str, range(100))) + "]\n"
    [line] = refused("validate", str(write(tmp_path, block, "b.yaml")))
    assert "10100 points" in line


def test_max_runs_raises_and_lowers_the_grid_limit(tmp_path: Path) -> None:
    spec = write(tmp_path, STEP)
    grid = ["sweep", "seed", "alpha", "--spec", str(spec), "--values", "0:1", "--values", "1,2"]
    [line] = refused(*grid, "--max-runs", "3", "--out", "out")
    assert line == f"{spec}: sweep: the grid has 4 points, over the limit of 3 (raise it with " \
                   "--max-runs N)"
    res = runner.invoke(app, [*grid, "--max-runs", "4", "--workers", "1", "--no-plots",
                              "--out", str(tmp_path / "res")])
    assert res.exit_code == 0, res.output


def test_validate_and_run_take_max_runs_as_sweep_does(tmp_path: Path) -> None:
    """One validation: the spec's own sweep: block over the default limit is refused by
    validate, run and sweep alike, and --max-runs N lets all three accept it."""
    block = STEP + "sweep:\n  seed: [" + ", ".join(map(str, range(101))) + "]\n" \
        "  alpha: [" + ", ".join(str(1 + a / 100) for a in range(100)) + "]\n"
    spec = write(tmp_path, block, "b.yaml")
    sweep = ["sweep", "seed", "alpha", "--spec", str(spec), "--out", "out"]
    lines = {tuple(refused(*cmd)) for cmd in (["validate", str(spec)], sweep,
                                             ["run", str(spec), "--out", "out"])}
    assert lines == {(f"{spec}: sweep: the grid has 10100 points, over the limit of "
                      f"{limits.MAX_SWEEP_RUNS} (raise it with --max-runs N)",)}
    small = write(tmp_path, STEP + "sweep:\n  seed: [0, 1]\n  alpha: [1, 2]\n", "s.yaml")
    for cmd in (["validate", str(small)], ["run", str(small), "--out", "out", "--no-plots"]):
        [line] = refused(*cmd, "--max-runs", "3")
        assert line.endswith("the grid has 4 points, over the limit of 3 (raise it with "
                             "--max-runs N)")
    res = runner.invoke(app, ["validate", str(small), "--max-runs", "4"])
    assert res.exit_code == 0, res.output


# ------------------------------------------------------------- loader errors and overflow

@pytest.mark.parametrize(("extra", "key", "fragment"), [
    ("description: !!int 'abc'\n", "description", "not a valid !!int value"),
    ("description: !!timestamp 'soon'\n", "description", "not a valid !!timestamp value"),
    ("description: !!timestamp 2001-13-45\n", "description", "not a valid !!timestamp"),
    ("description: !!float 'x'\n", "description", "not a valid !!float value"),
    ("description: {? [a, b] : 1}\n", "description.?", "a key must be a plain value"),
    ("sweep: &s {alpha: *s}\n", "sweep.alpha", "recursive alias"),
    ("sweep: {alpha: &l [1, *l]}\n", "sweep.alpha.1", "recursive alias"),
])
def test_yaml_loader_errors_name_file_line_and_key(tmp_path: Path, extra: str, key: str,
                                                   fragment: str) -> None:
    spec = write(tmp_path, STEP + extra)
    [line] = run_refused(spec)
    assert located(line, spec, key) == 9
    assert fragment in line


def test_radius_overflow_names_file_line_and_key(tmp_path: Path) -> None:
    spec = write(tmp_path, "name: c\ncontroller: {model: velocity}\nreference:\n  shape: circle"
                           "\n  radius: 1e308\n")
    [line] = run_refused(spec)
    assert located(line, spec, "reference.radius") == 5


def test_the_internal_error_message_invents_no_url(tmp_path: Path,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    import rmpc_cli.execution.experiment

    def broken(*args: object, **kwargs: object) -> None:
        raise RuntimeError("boom\nsecond line")

    monkeypatch.setattr(rmpc_cli.execution.experiment, "simulate", broken)
    res = runner.invoke(app, ["run", str(write(tmp_path, STEP)), "--no-plots"])
    assert res.exit_code == 1
    assert "http" not in res.stderr
    assert "issue tracker" in res.stderr
    assert "--debug" in res.stderr
    assert "RuntimeError: boom\\nsecond line" in res.stderr


# ------------------------------------------------------ validate refuses what run refuses

@pytest.mark.parametrize(("setting", "key", "fragment"), [
    ("controller.solver=nosuch", "controller.solver", "'nosuch' is not installed"),
    ("plant.initial.delta=0.7", "plant.initial.delta", "beyond vehicle.max_steer (0.61 rad)"),
    ("name=" + "n" * 300, "name", f"300 characters long; the limit is {limits.MAX_NAME_CHARS}"),
])
def test_validate_refuses_what_run_would(tmp_path: Path, setting: str, key: str,
                                         fragment: str) -> None:
    [line] = run_refused(write(tmp_path, STEP), "--set", setting)
    assert line.startswith(f"--set {setting[:limits.MAX_ECHO_CHARS - 1]}")
    assert f": {key}: " in line
    assert fragment in line


def test_a_name_at_the_limit_is_fine(tmp_path: Path) -> None:
    spec = write(tmp_path, STEP)
    name = "n" * limits.MAX_NAME_CHARS
    res = runner.invoke(app, ["run", str(spec), "--set", f"name={name}", "--no-plots",
                              "--out", str(tmp_path / "res")])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "res" / name).is_dir()


def test_nmpc_goes_through_the_controller_registry(tmp_path: Path) -> None:
    spec = write(tmp_path, STEP.replace("weight_tuning", "nmpc"))
    assert "nmpc" in registry.CONTROLLERS  # registered, so validate simply accepts it
    assert runner.invoke(app, ["validate", str(spec)]).exit_code == 0
    unknown = write(tmp_path, STEP.replace("weight_tuning", "nosuch"), "unknown.yaml")
    [line] = run_refused(unknown)
    assert located(line, unknown, "controller.model") == 3
    assert "'nosuch' is not allowed" in line
    assert "'nmpc'" in line


def test_validate_builds_the_controller(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from rmpc_cli.errors import SpecError
    from rmpc_cli.execution import validation

    def refuse(spec: object) -> None:
        raise SpecError("controller.horizon: refused by the factory")

    monkeypatch.setattr(validation, "build_controller", refuse)
    spec = write(tmp_path, STEP)
    [line] = run_refused(spec)
    assert line == f"{spec}:2: controller.horizon: refused by the factory"


def test_bad_sweep_block_values_are_refused_by_validate_and_sweep(tmp_path: Path) -> None:
    spec = write(tmp_path, STEP + "sweep:\n  alpha: [1, -2]\n  controller.solver: [nosuch]\n")
    lines = run_refused(spec, count=2)
    assert lines[0] == (f"{spec}:11 [alpha=1, controller.solver=nosuch]: controller.solver: "
                        "'nosuch' is not installed; choose default, daqp or one of "
                        + lines[0].split("one of ")[1])
    assert lines[1].startswith(f"{spec}:10 [alpha=-2, controller.solver=nosuch]: "
                               "controller.alpha: Input should be greater than 0")
    # rmpc sweep: exit 2 before anything runs, nothing written
    assert refused("sweep", "alpha", "controller.solver", "--spec", str(spec), "--out", "out",
                   count=2) == lines


# ----------------------------------------------------------------------------- messages

def test_set_keeps_the_line_numbers_of_the_file(tmp_path: Path) -> None:
    spec = write(tmp_path, STEP.replace("ts: 0.2", "ts: -1"))
    lines = run_refused(spec, "--set", "controller.alpha=-3", count=2)
    assert located(lines[0], spec, "controller.ts") == 4
    assert lines[1].startswith("--set controller.alpha=-3: controller.alpha: ")


def test_a_duplicate_set_key_is_refused(tmp_path: Path) -> None:
    [line] = run_refused(write(tmp_path, STEP), "--set", "controller.alpha=2", "--set",
                         "controller.alpha=3")
    assert line == ("--set controller.alpha=3: controller.alpha: given twice (also --set "
                    "controller.alpha=2)")


def test_echoed_values_are_cut_and_kept_on_one_line(tmp_path: Path) -> None:
    spec = write(tmp_path, STEP.replace("name: t", "name: '" + "x" * 200_000 + "'"))
    [line] = run_refused(spec)
    assert len(line) < 400
    assert "…" in line
    spec = write(tmp_path, STEP.replace("model: weight_tuning", 'model: "a\\nb\\nc"'), "n.yaml")
    [line] = run_refused(spec)
    assert "a\\nb\\nc" in line


def test_every_limit_is_documented_and_listed() -> None:
    readme = (ROOT / "docs" / "guide" / "running.md").read_text(encoding="utf-8")
    doc = (ROOT / "docs" / "limits.md").read_text(encoding="utf-8")
    assert "## Limits and file policy" in readme
    listing = runner.invoke(app, ["list"], terminal_width=200)
    assert listing.exit_code == 0
    for name in limits.TABLE:
        assert name in readme, name
        assert name in doc, name
        assert name in listing.stdout, name


@pytest.mark.parametrize(("value", "key", "fragment"), [
    ("&a [*a]", "description.0", "recursive alias"),
    ("[" * 100 + "]" * 100, "description", f"nested deeper than {limits.MAX_YAML_DEPTH}"),
    ("!!int abc", "description", "'abc' is not a valid !!int value"),
    ("{a: 1, a: 2}", "description", "duplicate key 'a'"),
    ("&a [x, x, x, x, x, x, x, x, x, x]", "description", "valid string"),
])
def test_set_values_are_loaded_within_the_limits(tmp_path: Path, value: str, key: str,
                                                 fragment: str) -> None:
    [line] = run_refused(write(tmp_path, STEP), "--set", f"description={value}")
    assert line.startswith(f"--set description={value[:20]}")
    assert f": {key}: " in line
    assert fragment in line


def test_control_characters_give_one_line(tmp_path: Path) -> None:
    spec = tmp_path / "nul.yaml"
    spec.write_bytes(b"name: t\x00\ncontroller: {model: weight_tuning}\n")
    [line] = run_refused(spec)
    # the wording is the parser's: libyaml's where PyYAML has it (rmpc_cli/config/yamlsafe.py)
    kind = "control" if yaml.__with_libyaml__ else "special"
    assert line == f"{spec}: YAML error: unacceptable character #x0000: {kind} characters " \
                   "are not allowed"


def test_a_default_duration_over_the_step_limit_names_ts(tmp_path: Path) -> None:
    spec = write(tmp_path, STEP.replace("simulation:\n  duration: 1.0\n", "")
                 .replace("ts: 0.2", "ts: 1e-5"))
    [line] = run_refused(spec)
    assert located(line, spec, "controller.ts") == 4
    assert "the default simulation.duration 20 s at controller.ts 1e-05 s is 2e+06 steps" in line


def _human(value: object) -> str:
    if isinstance(value, int) and value >= 1 << 20 and value % (1 << 20) == 0:
        return f"{value >> 20} MiB"
    if isinstance(value, int):
        return f"{value:,}"
    if 0.01 <= value < 1000:  # a period in seconds
        return f"{value:g}"
    return f"{value:.0e}".replace("e+0", "e").replace("e-0", "e-")


def test_the_documented_values_are_the_constants() -> None:
    readme = (ROOT / "docs" / "guide" / "running.md").read_text(encoding="utf-8").splitlines()
    doc = (ROOT / "docs" / "limits.md").read_text(encoding="utf-8").splitlines()
    for name, (value, _) in limits.TABLE.items():
        for text in (readme, doc):
            [row] = [line for line in text if line.startswith(f"| `{name}` |")]
            assert f"| {_human(value)} |" in row, row


def test_reproduce_refuses_before_running(tmp_path: Path) -> None:
    paper = tmp_path / "experiments" / "paper"
    write(paper, STEP, "a_ok.yaml")
    bad = write(paper, STEP.replace("name: t", "name: u").replace("ts: 0.2", "ts: 0.2\n  "
                                                                 "solver: nosuch"), "b_bad.yaml")
    [line] = refused("reproduce", "--quick", "--workers", "1", "--out", "out")
    assert located(line, bad, "controller.solver") == 5
    assert not (tmp_path / "results").exists()


@pytest.mark.parametrize("key", ["estimator.measurement_std.y", "estimator.measurement_std.psi",
                                 "estimator.process_std.disturbance"])
def test_optional_positive_keys_have_the_smallest_value_too(tmp_path: Path, key: str) -> None:
    """``measurement_std`` entries are ``Positive | None``: MIN_POSITIVE applies inside the
    optional as well (1e-300 squared underflows the filter's noise covariance to 0)."""
    [line] = run_refused(write(tmp_path, STEP), "--set", f"{key}=1e-300")
    assert line == f"--set {key}=1e-300: {key}: 1e-300 is below the smallest allowed value " \
                   f"{limits.MIN_POSITIVE:g}"


# ------------------------------------------------------------------- lane bounds

DLC = """\
name: d
controller:
  model: position
  ts: 0.05
  horizon: 20
  lane:
    enabled: true
{extra}reference:
  shape: {shape}
simulation:
  duration: 1.0
"""


@pytest.mark.parametrize(("extra", "shape", "key", "fragment"), [
    ("    margin: -0.1\n", "double_lane_change", "controller.lane.margin",
     "greater than or equal to 0"),
    ("    weight_l1: -1.0\n", "double_lane_change", "controller.lane.weight_l1",
     "greater than or equal to 0"),
    ("    weight_l2: -5\n", "track", "controller.lane.weight_l2", "greater than or equal to 0"),
    ("    weight_l1: .nan\n", "track", "controller.lane.weight_l1", "got nan"),
    ("    weight_l2: .inf\n", "track", "controller.lane.weight_l2", "got inf"),
    ("    margin: .nan\n", "track", "controller.lane.margin", "got nan"),
    ("    margin: 1e400\n", "track", "controller.lane.margin", "finite number"),
    ("    weight_l1: true\n", "track", "controller.lane.weight_l1", "boolean"),
    ("    weight_l1: 0\n    weight_l2: 0\n", "track", "controller.lane.weight_l1",
     "both 0"),
    ("    margin: 0.3\n", "double_lane_change", "controller.lane.margin",
     "at least the narrowest allowed half-width of this path, 0.215 m"),
    ("    margin: 0.85\n", "track", "controller.lane.margin",
     "at least the narrowest allowed half-width of this path, 0.85 m"),
    ("", "step", "controller.lane.enabled", "a step reference is a signal and has no lane"),
    ("", "sine", "controller.lane.enabled", "a sine reference is a signal and has no lane"),
    ("    margin: 0.1\n    colour: red\n", "track", "controller.lane.colour", "unknown key"),
])
def test_bad_lane_bounds_exit_2_naming_the_key(tmp_path: Path, extra: str, shape: str,
                                               key: str, fragment: str) -> None:
    """Negative or non-finite weights and margins, a margin leaving no room in the
    narrowest section, lane bounds on a signal: exit 2, one line naming the key (at its
    line in the file), nothing written."""
    [line] = run_refused(write(tmp_path, DLC.format(extra=extra, shape=shape)))
    assert f": {key}: " in line, line
    assert fragment in line, line
    assert "spec.yaml:" in line


@pytest.mark.parametrize(("setting", "key"), [
    ("controller.lane.margin=-1", "controller.lane.margin"),
    ("controller.lane.weight_l2=.nan", "controller.lane.weight_l2"),
    ("controller.lane.enabled=true", "controller.lane.enabled"),   # on the step of STEP
    ("controller.lane.enabled=maybe", "controller.lane.enabled"),
])
def test_bad_lane_overrides_exit_2(tmp_path: Path, setting: str, key: str) -> None:
    [line] = run_refused(write(tmp_path, STEP), "--set", setting)
    assert line.startswith(f"--set {setting}: {key}: "), line


def test_lane_bounds_need_a_weighted_lateral_error(tmp_path: Path) -> None:
    spec = DLC.format(extra="", shape="track").replace(
        "  lane:\n", "  weights: {output: 0.0, heading: 1.0}\n  lane:\n")
    [line] = run_refused(write(tmp_path, spec))
    assert ": controller.lane.enabled: lane bounds need weights.output > 0" in line


def test_a_disabled_lane_block_is_not_checked_against_the_path(tmp_path: Path) -> None:
    """The margin check needs the bounds on: a disabled block with a large margin runs."""
    spec = DLC.format(extra="    margin: 0.5\n", shape="double_lane_change").replace(
        "    enabled: true\n", "    enabled: false\n")
    res = runner.invoke(app, ["validate", str(write(tmp_path, spec))])
    assert res.exit_code == 0, res.output


# ----------------------- the speed keys (docs/estimation.md, "Speed: measured, not assumed")

@pytest.mark.parametrize(("setting", "key", "fragment"), [
    ("disturbance.speed_noise_std=-0.1", "disturbance.speed_noise_std",
     "greater than or equal to 0"),
    ("disturbance.speed_meas_scale=0", "disturbance.speed_meas_scale", "greater than 0"),
    ("disturbance.speed_meas_scale=-1.0", "disturbance.speed_meas_scale", "greater than 0"),
    ("estimator.process_std.speed=0", "estimator.process_std.speed", "greater than 0"),
    ("controller.speed_source=wheels", "controller.speed_source", "'wheels' is not allowed"),
    ("estimator.disturbance_model=[input, speed, speed]", "estimator.disturbance_model",
     "'speed' is listed twice"),
    ("estimator.disturbance_model=[none, speed]", "estimator.disturbance_model",
     "'none' cannot be listed"),
    ("estimator.disturbance_model=[input, output]", "estimator.disturbance_model",
     "input and output cannot both be listed"),
    ("estimator.disturbance_model=[]", "estimator.disturbance_model", "the list is empty"),
    ("estimator.disturbance_model=[input, speed]", "estimator.disturbance_model",
     "disturbance_model [input, speed] needs type: kalman (got type: none)"),
])
def test_bad_speed_settings_are_refused(tmp_path: Path, setting: str, key: str,
                                        fragment: str) -> None:
    [line] = run_refused(write(tmp_path, STEP), "--set", setting)
    assert f": {key}: " in line
    assert fragment in line


def test_a_bad_speed_setting_in_the_file_names_its_line(tmp_path: Path) -> None:
    spec = write(tmp_path, STEP + "disturbance: {speed_noise_std: -0.5}\n"
                                  "estimator: {disturbance_model: [speed]}\n")
    lines = run_refused(spec, count=2)
    assert located(lines[0], spec, "disturbance.speed_noise_std") == 9
    assert located(lines[1], spec, "estimator.disturbance_model") == 10


def test_an_undetectable_speed_state_is_refused_at_validation(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A filter whose speed error nobody sees (its column of the model zeroed) is refused by
    validate and run before anything runs, with the reason."""
    import numpy as np

    from rmpc_cli.loop import ekf

    original = ekf.EulerBicycle.step

    def blind(self: ekf.EulerBicycle, z: np.ndarray, u: float) -> tuple[np.ndarray, ...]:
        nxt, jac = original(self, z, u)
        if self.speed_state:
            jac[:3, -1] = 0.0
        return nxt, jac

    monkeypatch.setattr(ekf.EulerBicycle, "step", blind)
    spec = write(tmp_path, STEP.replace("weight_tuning", "position")
                 + "estimator: {type: kalman, disturbance_model: [input, speed]}\n")
    [line] = run_refused(spec)
    assert located(line, spec, "estimator.disturbance_model") == 9
    assert "[input, speed] cannot be estimated from the measured x, y and psi" in line
    assert "unobservable mode of magnitude 1" in line


@pytest.mark.parametrize("solver", ["osqp", "clarabel"])
def test_a_measured_speed_takes_every_cvxpy_solver(tmp_path: Path, solver: str) -> None:
    """No CVXPY solver refuses speed_source: measured: the speed is problem data (the
    parameters of the declared QP), not structure."""
    spec = write(tmp_path, STEP + "disturbance: {speed_noise_std: 0.1}\n")
    res = runner.invoke(app, ["run", str(spec), "--set", f"controller.solver={solver}",
                              "--set", "controller.speed_source=measured", "--no-plots",
                              "--out", str(tmp_path / "res")])
    assert res.exit_code == 0, res.output
# ------------------------------------------------------- problem size, --out, the terminal

NMPC = """\
name: n
controller: {{model: nmpc, horizon: {p}, control_horizon: {p}{extra}}}
reference: {{shape: track}}
"""


@pytest.mark.parametrize("p", [200, 999])
@pytest.mark.parametrize("extra", ["", ", solver: ipopt", ", weights: {heading: 1.0}"])
def test_an_nmpc_problem_too_large_to_build_is_refused_before_building(
        tmp_path: Path, p: int, extra: str) -> None:
    """The memory the controller would need is estimated from the horizons and refused
    before anything is allocated (it was a 22 GiB allocation, exit 1; with ipopt, 25 s)."""
    import tracemalloc

    if p == 200 and "ipopt" in extra:
        p = 400  # ipopt's graph is smaller: 400 x 400 is over the limit
    spec = write(tmp_path, NMPC.format(p=p, extra=extra))
    tracemalloc.start()
    try:
        lines = refused("validate", str(spec))
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    [line] = lines
    assert located(line, spec, "controller.horizon") == 2
    assert f"with horizon {p} and control_horizon {p} needs about" in line
    assert f"the limit is {limits.MAX_PROBLEM_BYTES >> 20}.0 MiB (MAX_PROBLEM_BYTES" in line
    assert peak < 64 << 20, "refused on the estimate, not by trying"


def test_the_problem_size_estimate_bounds_what_building_takes() -> None:
    """The estimate is an upper bound of the memory the build takes (measured here with
    tracemalloc on a size that fits), so the limit refuses only what would not fit."""
    import tracemalloc

    from rmpc_cli.config.loading import validate_data
    from rmpc_cli.loop.factories import build_controller, problem_bytes

    for heading in (0.0, 1.0):
        spec = validate_data({"name": "n", "reference": {"shape": "track"}, "controller": {
            "model": "nmpc", "horizon": 60, "control_horizon": 40,
            "weights": {"heading": heading}}})
        tracemalloc.start()
        try:
            build_controller(spec)
            peak = tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()
        assert peak <= problem_bytes(spec) <= 1.5 * peak + (2 << 20)


@pytest.mark.parametrize("command", ["sweep", "study"])
@pytest.mark.parametrize("where", ["a file", "/proc"])
def test_a_bad_out_is_exit_2_before_running(tmp_path: Path, command: str, where: str) -> None:
    spec = write(tmp_path, STEP)
    study = write(tmp_path, "study:\n  name: s\n  seeds: 1\n  controllers:\n    b: {model: "
                            "baseline}\n  references:\n    step: {shape: step}\n  factors:\n"
                            "    noise: [0.0]\nspec:\n  simulation: {duration: 0.2}\n",
                  "study.yaml")
    target = write(tmp_path, "not a folder\n", "file.txt") if where == "a file" else \
        Path("/proc/rmpc_results")
    args = (["sweep", "alpha", "--spec", str(spec), "--values", "1,2"] if command == "sweep"
            else ["study", str(study), "--no-report"])
    res = runner.invoke(app, [*args, "--workers", "1", "--out", str(target)])
    assert res.exit_code == 2, res.output
    [line] = [x for x in res.stderr.splitlines() if x.strip()]
    assert line.startswith(f"error: --out {target}: "), line
    assert ("not a folder" if where == "a file" else "not written under /proc") in line
    if where == "a file":
        assert target.read_text(encoding="utf-8") == "not a folder\n"


@pytest.mark.parametrize("raw", ["\x1b[31mred", "bell\x07", "back\x08space", "csi\x9b2J",
                                 "rtl\u202eevil", "del\x7f"])
def test_control_characters_never_reach_the_terminal(tmp_path: Path, raw: str) -> None:
    """A key name, a value and a file name with ESC (or any control) are shown escaped."""
    spec = write(tmp_path, f'name: t\n"{raw}": 1\ncontroller: {{model: weight_tuning, '
                           f'solver: "{raw}"}}\nreference: {{shape: step}}\n'.encode(
                               "unicode_escape").decode("ascii").replace("\\n", "\n"))
    res = runner.invoke(app, ["validate", str(spec)])
    assert res.exit_code == 2, res.output
    controls = [ch for ch in res.output if (ord(ch) < 32 and ch != "\n") or
                0x7f <= ord(ch) < 0xa0 or ch == "\u202e"]
    assert controls == [], res.output
    # a --values label, a path and a --set item are escaped the same way
    for args in (["sweep", "controller.solver", "--spec", str(spec), "--values", raw],
                 ["validate", str(tmp_path / f"{raw}.yaml")],
                 ["validate", str(write(tmp_path, STEP, "ok.yaml")), "--set", f"name={raw}"]):
        res = runner.invoke(app, args)
        assert res.exit_code == 2, res.output
        assert not [ch for ch in res.output if (ord(ch) < 32 and ch != "\n") or
                    0x7f <= ord(ch) < 0xa0 or ch == "\u202e"], res.output


def test_every_printed_line_is_capped(tmp_path: Path) -> None:
    """A sweep-point label echoing long values (it reached 2,011 characters) and every
    other error line stay within MAX_LINE_CHARS, ``error: `` included."""
    spec = write(tmp_path, STEP)
    values = ",".join(c * 3000 for c in "xyz")
    for key in ("controller.solver", "description"):
        res = runner.invoke(app, ["sweep", key, "--spec", str(spec), "--values", values,
                                  "--workers", "1", "--no-plots", "--out", "out"])
        assert res.exit_code in (0, 2), res.output
        for line in res.output.splitlines():
            assert len(line) <= limits.MAX_LINE_CHARS, len(line)


def test_a_merge_key_of_a_scalar_has_its_own_message(tmp_path: Path) -> None:
    spec = write(tmp_path, "name: t\n<<: 5\ncontroller: {model: weight_tuning}\n")
    [line] = run_refused(spec)
    assert line.startswith(f"{spec}:2:")
    assert "merge key '<<'" in line
    assert "tags that build objects" not in line
