"""Files that cannot be raced or planted (docs/limits.md, "Guarantees").

``reference.file`` is opened once and its bytes serve the parsing, the workers and the copy
in the run folder: a file swapped for a symbolic link after it was checked never reaches
the results. The swaps here are made deterministic by hooks (a wrapped ``os.open``, a
wrapped simulation or planner), never by timing. Every file rmpc writes goes through a
temporary created with ``O_CREAT | O_EXCL`` in the target folder: a symbolic link planted at
any name a command could use (the old ``.<name>.tmp<pid>``, ``.<name>.partial<pid>`` and
``.<name>.old<pid>`` names, a figure's name) changes no unrelated file.
"""

from __future__ import annotations

import os
import stat
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from rmpc_cli.cli import app
from tests.helpers import runner

POINTS = "x,y\n0,0\n10,0\n20,1\n30,3\n40,6\n"
#: a valid waypoints file outside every allowed folder (its points differ from POINTS)
OUTSIDE = "x,y\n0,0\n5,5\n10,20\n15,45\n"
WAYPOINTS = """\
name: w
controller: {model: velocity}
reference: {shape: waypoints, file: wp.csv}
simulation: {duration: 1.0}
"""


@pytest.fixture
def work(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A spec folder (the current folder) with wp.csv, and a secret file outside it."""
    (tmp_path / "private").mkdir()
    (tmp_path / "private" / "secret.csv").write_text(OUTSIDE, encoding="utf-8")
    work = tmp_path / "work"
    work.mkdir()
    (work / "wp.csv").write_text(POINTS, encoding="utf-8")
    (work / "spec.yaml").write_text(WAYPOINTS, encoding="utf-8")
    monkeypatch.chdir(work)
    return work


def _swap(work: Path) -> None:
    """Replace wp.csv by a symbolic link to the secret file outside the allowed folders."""
    (work / "wp.csv").unlink()
    (work / "wp.csv").symlink_to(work.parent / "private" / "secret.csv")


def _copies(root: Path) -> list[str]:
    return [p.read_text(encoding="utf-8") for p in sorted(root.rglob("waypoints.csv"))]


def test_a_swap_between_the_check_and_the_open_is_refused(work: Path,
                                                           monkeypatch: pytest.MonkeyPatch
                                                           ) -> None:
    """The file is swapped at the moment it is opened (after every check by name): the open
    does not follow the new link, so nothing of the secret is read."""
    real_open = os.open
    swapped = []

    def racing_open(path: Any, flags: int, *args: Any, **kwargs: Any) -> int:
        if not swapped and os.fspath(path).endswith("wp.csv"):
            swapped.append(path)
            _swap(work)
        return real_open(path, flags, *args, **kwargs)

    monkeypatch.setattr(os, "open", racing_open)
    res = runner.invoke(app, ["run", "spec.yaml", "--no-plots", "--out", str(work / "out")])
    monkeypatch.setattr(os, "open", real_open)
    assert swapped, "the hook ran"
    assert res.exit_code == 2, res.output
    assert "reference.file" in res.stderr
    assert "5,5" not in res.output
    assert _copies(work / "out") == []


def test_a_swap_during_the_run_never_reaches_the_run_folder(work: Path,
                                                            monkeypatch: pytest.MonkeyPatch
                                                            ) -> None:
    """The file is swapped while the run simulates (after validation read it): the copy in
    the run folder is the file as it was checked, never re-read by name."""
    import rmpc_cli.execution.experiment as experiment

    real = experiment.simulate

    def swapping(*args: Any, **kwargs: Any) -> Any:
        _swap(work)
        return real(*args, **kwargs)

    monkeypatch.setattr(experiment, "simulate", swapping)
    res = runner.invoke(app, ["run", "spec.yaml", "--no-plots", "--out", str(work / "out")])
    assert res.exit_code == 0, res.output
    assert _copies(work / "out") == [POINTS]


@pytest.mark.parametrize("workers", ["1", pytest.param("2", marks=pytest.mark.integration)])
def test_a_swap_after_planning_a_sweep_never_reaches_its_runs(work: Path, workers: str,
                                                              monkeypatch: pytest.MonkeyPatch
                                                              ) -> None:
    """Workers build the path from the bytes validation read, not from the file by name."""
    import rmpc_cli.execution.planning as planning_module

    args = ["sweep", "alpha", "--spec", "spec.yaml", "--values", "1,2", "--no-plots",
            "--workers", workers]
    res = runner.invoke(app, [*args, "--out", str(work / "clean")])
    assert res.exit_code == 0, res.output
    real = planning_module.plan

    def planning(*a: Any, **k: Any) -> Any:
        grid = real(*a, **k)
        _swap(work)
        return grid

    monkeypatch.setattr(planning_module, "plan", planning)
    res = runner.invoke(app, [*args, "--out", str(work / "out")])
    assert res.exit_code == 0, res.output
    assert _copies(work / "out") == [POINTS, POINTS]
    for clean in (work / "clean").rglob("trajectory.csv"):
        raced = work / "out" / clean.relative_to(work / "clean")
        assert _columns(raced, "x") == _columns(clean, "x")


def _columns(path: Path, name: str) -> list[str]:
    lines = path.read_text(encoding="utf-8").splitlines()
    i = lines[0].split(",").index(name)
    return [line.split(",")[i] for line in lines[1:]]


def test_the_copy_is_no_wider_than_its_source(work: Path) -> None:
    (work / "wp.csv").chmod(0o600)
    res = runner.invoke(app, ["run", "spec.yaml", "--no-plots", "--out", str(work / "out")])
    assert res.exit_code == 0, res.output
    [copy] = (work / "out").rglob("waypoints.csv")
    assert stat.S_IMODE(copy.stat().st_mode) & ~0o600 == 0


def test_a_symlink_inside_the_allowed_folder_is_still_read(work: Path) -> None:
    """No-follow applies to the resolved file: a link to a file inside the folder is fine."""
    (work / "real.csv").write_text(POINTS, encoding="utf-8")
    (work / "wp.csv").unlink()
    (work / "wp.csv").symlink_to("real.csv")
    res = runner.invoke(app, ["run", "spec.yaml", "--no-plots", "--out", str(work / "out")])
    assert res.exit_code == 0, res.output
    assert _copies(work / "out") == [POINTS]


# --------------------------------------------------------------------- planted temporaries

VICTIM = "not rmpc's: must stay as it is\n"
STUDY = """\
study:
  name: tiny
  seeds: 2
  controllers:
    baseline: {model: baseline}
    velocity: {model: velocity}
  references:
    step: {shape: step}
  factors:
    noise: [0.0]
spec:
  controller: {ts: 0.1, horizon: 5, control_horizon: 3}
  simulation: {duration: 0.3}
"""
STEP = """\
name: s
controller: {model: weight_tuning, ts: 0.1, horizon: 5, control_horizon: 3}
reference: {shape: step}
simulation: {duration: 0.3}
"""


@pytest.fixture
def victims(tmp_path: Path) -> Iterator[tuple[Path, Path]]:
    """An unrelated file and folder every planted link points at; checked unchanged after."""
    victim = tmp_path / "victim.txt"
    victim.write_text(VICTIM, encoding="utf-8")
    victim.chmod(0o640)
    folder = tmp_path / "victim_dir"
    folder.mkdir()
    (folder / "keep.txt").write_text(VICTIM, encoding="utf-8")
    yield victim, folder
    assert victim.read_text(encoding="utf-8") == VICTIM
    assert stat.S_IMODE(victim.stat().st_mode) == 0o640
    assert sorted(p.name for p in folder.iterdir()) == ["keep.txt"]
    assert (folder / "keep.txt").read_text(encoding="utf-8") == VICTIM


OLD_KINDS = ("tmp", "partial", "old")


def _plant(folder: Path, names: list[str], victim: Path, victim_dir: Path) -> None:
    """Links at every old temporary name of ``names`` (this process writes: CliRunner), and
    at each name itself when it does not exist yet."""
    pid = os.getpid()
    folder.mkdir(parents=True, exist_ok=True)
    for name in names:
        for kind in OLD_KINDS:
            link = folder / f".{name}.{kind}{pid}"
            if not link.is_symlink():
                link.symlink_to(victim_dir if kind != "tmp" else victim)
        link = folder / f".{name}.rows.tmp{pid}"
        if not link.is_symlink():
            link.symlink_to(victim)


def test_report_table_output_never_follows_a_planted_link(tmp_path: Path,
                                                          victims: tuple[Path, Path]) -> None:
    victim, victim_dir = victims
    spec = tmp_path / "s.yaml"
    spec.write_text(STEP, encoding="utf-8")
    res = runner.invoke(app, ["run", str(spec), "--no-plots", "--out", str(tmp_path / "res")])
    assert res.exit_code == 0, res.output
    _plant(tmp_path / "rep", ["table.md"], victim, victim_dir)
    res = runner.invoke(app, ["report", "table", str(tmp_path / "res"), "--format", "md",
                              "--output", str(tmp_path / "rep" / "table.md")])
    assert res.exit_code == 0, res.output
    assert "SSD" in (tmp_path / "rep" / "table.md").read_text(encoding="utf-8")


def test_run_and_sweep_never_follow_planted_links(tmp_path: Path,
                                                  victims: tuple[Path, Path]) -> None:
    victim, victim_dir = victims
    spec = tmp_path / "s.yaml"
    spec.write_text(STEP, encoding="utf-8")
    out = tmp_path / "res"
    sweep = ["sweep", "alpha", "--spec", str(spec), "--values", "1,2", "--workers", "1",
             "--out", str(out)]
    res = runner.invoke(app, sweep)  # learn the names, then plant at every one of them
    assert res.exit_code == 0, res.output
    names = [p.name for p in (out / "s").iterdir()]
    _plant(out / "s", [*names, "summary.csv", "aggregate.csv", "figures", "manifest.json"],
           victim, victim_dir)
    for run in (p for p in (out / "s").iterdir() if p.is_dir() and not p.name.startswith(".")):
        _plant(run, ["spec.yaml", "trajectory.csv", "metrics.json", "figures",
                     "manifest.json"], victim, victim_dir)
        for png in (run / "figures").glob("*.png") if (run / "figures").is_dir() else []:
            png.unlink()
            png.symlink_to(victim)
    res = runner.invoke(app, sweep)
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["run", str(spec), "--out", str(out)])
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, [*sweep, "--resume"])
    assert res.exit_code == 0, res.output
    # rmpc plot redraws into an existing figures/ folder: links at the figures' names
    run = next(p for p in (out / "s").iterdir() if p.is_dir() and p.name.startswith("alpha"))
    for png in (run / "figures").glob("*.png"):
        png.unlink()
        png.symlink_to(victim)
    _plant(run / "figures", [p.name for p in (run / "figures").iterdir()], victim, victim_dir)
    res = runner.invoke(app, ["plot", str(run)])
    assert res.exit_code == 0, res.output


def test_report_robustness_never_follows_planted_links(tmp_path: Path,
                                                       victims: tuple[Path, Path]) -> None:
    victim, victim_dir = victims
    study = tmp_path / "tiny.yaml"
    study.write_text(STUDY, encoding="utf-8")
    res = runner.invoke(app, ["study", str(study), "--no-report", "--workers", "1",
                              "--out", str(tmp_path / "res")])
    assert res.exit_code == 0, res.output
    readme = tmp_path / "README.md"
    readme.write_text("# x\n<!-- robustness-findings:start (generated by rmpc report "
                      "robustness) -->\n<!-- robustness-findings:end -->\n", encoding="utf-8")
    rep = tmp_path / "rep"
    _plant(rep, ["robustness.md", "robustness.csv", "findings.md", "figures",
                 "manifest.json"], victim, victim_dir)
    _plant(tmp_path, ["README.md"], victim, victim_dir)
    res = runner.invoke(app, ["report", "robustness", str(tmp_path / "res"), "--out", str(rep),
                              "--readme", str(readme)])
    assert res.exit_code == 0, res.output
    # the figures folder now exists: plant at its figures' names and write again
    for png in (rep / "figures").glob("*.png"):
        png.unlink()
        png.symlink_to(victim)
    _plant(rep / "figures", [p.name for p in (rep / "figures").iterdir()], victim, victim_dir)
    res = runner.invoke(app, ["report", "robustness", str(tmp_path / "res"), "--out", str(rep),
                              "--force"])
    assert res.exit_code == 0, res.output
    assert "robustness-findings" in readme.read_text(encoding="utf-8")


def test_the_temporary_of_a_write_is_never_a_planted_link(tmp_path: Path,
                                                          monkeypatch: pytest.MonkeyPatch,
                                                          victims: tuple[Path, Path]) -> None:
    """Even when the random temporary name collides with a planted link, the write goes to
    a fresh file (``O_EXCL``): the next name is tried."""
    from rmpc_cli.results.store import atomic_write_text

    victim, _ = victims
    names = iter(["planted", "fresh", "other"])
    monkeypatch.setattr(tempfile, "_get_candidate_names", lambda: names)
    for entry in ("planted",):
        for prefix in (".out.txt.", ".out.txt"):
            for suffix in ("", f".tmp{os.getpid()}"):
                link = tmp_path / f"{prefix}{entry}{suffix}"
                if not link.is_symlink():
                    link.symlink_to(victim)
    atomic_write_text(tmp_path / "out.txt", "hello\n")
    assert (tmp_path / "out.txt").read_text(encoding="utf-8") == "hello\n"


def test_a_write_keeps_the_mode_of_the_file_it_replaces(tmp_path: Path) -> None:
    from rmpc_cli.results.store import atomic_write_text

    target = tmp_path / "t.md"
    target.write_text("old\n", encoding="utf-8")
    target.chmod(0o640)
    atomic_write_text(target, "new\n")
    assert stat.S_IMODE(target.stat().st_mode) == 0o640
    fresh = tmp_path / "fresh.md"
    atomic_write_text(fresh, "new\n")
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(fresh.stat().st_mode) == 0o666 & ~umask


README = ("# x\n<!-- robustness-findings:start (generated by rmpc report robustness) -->\n"
          "<!-- robustness-findings:end -->\n")


@pytest.fixture(scope="module")
def study_results(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("study")
    (root / "tiny.yaml").write_text(STUDY, encoding="utf-8")
    res = runner.invoke(app, ["study", str(root / "tiny.yaml"), "--no-report", "--workers",
                              "1", "--out", str(root / "res")])
    assert res.exit_code == 0, res.output
    return root / "res"


def test_readme_keeps_its_mode(study_results: Path, tmp_path: Path) -> None:
    readme = tmp_path / "README.md"
    readme.write_text(README, encoding="utf-8")
    readme.chmod(0o640)
    res = runner.invoke(app, ["report", "robustness", str(study_results), "--out",
                              str(tmp_path / "rep"), "--readme", str(readme), "--no-plots"])
    assert res.exit_code == 0, res.output
    assert stat.S_IMODE(readme.stat().st_mode) == 0o640
    assert "best" in readme.read_text(encoding="utf-8")


@pytest.mark.parametrize("kind", ["symlink", "hardlink"])
def test_a_linked_readme_is_refused_before_anything_is_written(study_results: Path,
                                                               tmp_path: Path,
                                                               kind: str) -> None:
    """``--readme`` is replaced by a new file: a symbolic link would be replaced by a file
    (its target untouched) and a hard link broken, so both are refused (docs/limits.md)."""
    target = tmp_path / "real.md"
    target.write_text(README, encoding="utf-8")
    readme = tmp_path / "README.md"
    if kind == "symlink":
        readme.symlink_to(target)
    else:
        os.link(target, readme)
    res = runner.invoke(app, ["report", "robustness", str(study_results), "--out",
                              str(tmp_path / "rep"), "--readme", str(readme), "--no-plots"])
    assert res.exit_code == 2, res.output
    [line] = res.stderr.splitlines()
    assert line.startswith(f"error: {readme}: ")
    assert ("symbolic link" if kind == "symlink" else "hard links") in line
    assert target.read_text(encoding="utf-8") == README
    assert not (tmp_path / "rep").exists()


def test_clean_stale_recognises_the_temporaries_of_dead_writers(tmp_path: Path) -> None:
    """A writer killed with SIGKILL leaves its mkstemp/mkdtemp entries
    (``.<name>.<random>.<kind><pid>``): they are removed once that pid is dead; a live
    writer's are kept."""
    from rmpc_cli.results.store import clean_stale

    dead = 2**22 + 12345  # above the default pid_max: no such process
    live = os.getpid()
    for pid in (dead, live):
        (tmp_path / f".summary.csv.k3j_2x.tmp{pid}").write_text("x")
        (tmp_path / f".run_1.ab_cd.partial{pid}").mkdir()
        (tmp_path / f".run_1.zz9.old{pid}").mkdir()
    removed = clean_stale(tmp_path)
    assert len(removed) == 3
    assert all(str(dead) in p.name for p in removed)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        [f".summary.csv.k3j_2x.tmp{live}", f".run_1.ab_cd.partial{live}",
         f".run_1.zz9.old{live}"])
