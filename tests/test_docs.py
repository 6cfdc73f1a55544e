"""The repository's own documentation (docs/ and the README): links from code and docs resolve,
every page is indexed, the README's Quickstart is what CI runs and its examples run."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

REPO = Path(__file__).parent.parent
DOCS = REPO / "docs"
CODE_DIRS = ("rmpc_cli", "tests", "benchmarks", "experiments")
#: a docs page as code cites it: ``docs/model.md`` (optionally followed by ", section 5")
DOC_LINK = re.compile(r"docs/([A-Za-z0-9_\-]+\.md)")
#: a relative link inside a docs page: ``[text](model.md)``
MD_LINK = re.compile(r"\]\(([A-Za-z0-9_\-]+\.md)(?:#[^)]*)?\)")


def _code_files() -> list[Path]:
    files: list[Path] = []
    for name in CODE_DIRS:
        files += [p for p in (REPO / name).rglob("*")
                  if p.suffix in (".py", ".yaml", ".yml") and p.is_file()]
    return files


def test_every_docs_page_cited_in_code_exists() -> None:
    cited: dict[str, list[str]] = {}
    for path in _code_files():
        for lineno, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            for page in DOC_LINK.findall(line):
                cited.setdefault(page, []).append(f"{path.relative_to(REPO)}:{lineno}")
    assert cited, "no code cites docs/ (the pointers are the point)"
    missing = {page: where for page, where in cited.items() if not (DOCS / page).is_file()}
    assert not missing, f"cited but absent from docs/: {missing}"


def test_links_between_docs_pages_resolve_and_every_page_is_indexed() -> None:
    index = (DOCS / "README.md").read_text(encoding="utf-8")
    indexed = set(MD_LINK.findall(index))
    for page in sorted(DOCS.glob("*.md")):
        if page.name == "README.md":
            continue
        assert page.name in indexed, f"docs/{page.name} is not listed in docs/README.md"
        for target in MD_LINK.findall(page.read_text(encoding="utf-8")):
            assert (DOCS / target).is_file(), f"docs/{page.name} links to missing {target}"
    for page in ("model.md", "controllers.md", "results.md", "references.md", "limits.md",
                 "estimation.md", "nmpc.md", "robustness.md"):
        assert page in indexed, page


#: the two design files that live outside the repository (built so this file never matches)
OUTSIDE = ("SPEC" + ".md", "ARCHITECTURE" + ".md", "SPEC" + " section")


def test_no_code_cites_files_outside_the_repository() -> None:
    found = [f"{path.relative_to(REPO)}:{lineno}: {line.strip()}"
             for path in _code_files()
             for lineno, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1)
             if any(name in line for name in OUTSIDE)]
    assert not found, "cite docs/<page>.md instead:\n" + "\n".join(found)


#: a cited section: ``docs/model.md, section 5``
SECTION_LINK = re.compile(r"docs/([A-Za-z0-9_\-]+\.md),? section (\d+)")


def test_cited_sections_exist() -> None:
    """``docs/<page>.md, section N`` names a numbered heading ``## N.`` of that page."""
    missing = []
    for path in _code_files():
        for lineno, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            for page, number in SECTION_LINK.findall(line):
                target = DOCS / page
                headings = target.read_text(encoding="utf-8") if target.is_file() else ""
                if not re.search(rf"^#+ {number}\.", headings, flags=re.MULTILINE):
                    missing.append(f"{path.relative_to(REPO)}:{lineno}: {page} section {number}")
    assert not missing, missing


def _columns_documented() -> set[str]:
    """The column names of docs/results.md's ``trajectory.csv`` table (section 2)."""
    text = (DOCS / "results.md").read_text(encoding="utf-8")
    section = text.split("## 2. `trajectory.csv`", 1)[1].split("\n## ", 1)[0]
    names: set[str] = set()
    for line in section.splitlines():
        if line.startswith("| `"):
            names.update(re.findall(r"`([a-z_]+)`", line.split("|")[1]))
    return names


def test_every_trajectory_column_is_documented_with_its_unit() -> None:
    """Every column the code can write (each ``*COLUMNS`` tuple of results/run.py) has a row
    in docs/results.md, section 2, and every row has a unit cell (empty for counts)."""
    from rmpc_cli.results import run

    tuples = {name: value for name, value in vars(run).items()
              if name.endswith("COLUMNS") and isinstance(value, tuple)}
    assert {"TRAJECTORY_COLUMNS", "EXTRA_COLUMNS"} <= set(tuples)
    written = {col for cols in tuples.values() for col in cols}
    missing = written - _columns_documented()
    assert not missing, f"docs/results.md, section 2: add a row for {sorted(missing)}"
    text = (DOCS / "results.md").read_text(encoding="utf-8")
    section = text.split("## 2. `trajectory.csv`", 1)[1].split("\n## ", 1)[0]
    rows = [line for line in section.splitlines() if line.startswith("| `")]
    assert all(len(row.split("|")) >= 5 for row in rows), "every row: column | unit | meaning"


def test_the_column_check_can_fail() -> None:
    assert "slack_max" in _columns_documented()
    assert "not_a_column" not in _columns_documented()


def _quickstart_commands() -> list[str]:
    """The shell lines of the README's Quickstart code blocks."""
    text = (REPO / "README.md").read_text(encoding="utf-8")
    section = text.split("## Quickstart", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```bash\n(.*?)```", section, flags=re.DOTALL)
    return [line.strip() for block in blocks for line in block.splitlines() if line.strip()]


def test_ci_runs_the_readme_quickstart_as_written() -> None:
    commands = _quickstart_commands()
    assert len(commands) == 2, commands
    install, tests = commands
    assert install.endswith("pip install -e . && rmpc reproduce"), "runs need no extra"
    assert tests == 'pip install -e ".[test]" && python -m pytest -n 2 --dist loadgroup'
    ci = (REPO / ".ci" / "run").read_text(encoding="utf-8").splitlines()
    for command in commands:
        assert command in ci, f".ci/run must run the README's {command!r} as written"
    assert any(line.startswith("python -m sphinx -W") for line in ci), "the docs build, -W"


def test_the_readme_is_a_landing_page() -> None:
    text = (REPO / "README.md").read_text(encoding="utf-8")
    assert len(text.splitlines()) <= 200
    first = next(line for line in text.splitlines()[1:] if line.strip())
    picture = re.fullmatch(r"!\[[^]]+\]\(([^)]+\.png)\)", first)
    assert picture, "the README opens with its picture"
    assert (REPO / picture[1]).is_file()
    for link in re.findall(r"\]\(((?:docs/|LICENSE)[^)#]*)", text):
        assert (REPO / link).exists(), link


@pytest.mark.integration  # the pandas example runs in its own interpreter
def test_the_readme_spec_and_pandas_example_run(tmp_path: Path,
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    """The README's minimal spec validates and runs, and its sweep-and-pandas lines work
    on it (seeds cut to two, the spec shortened to keep the test small)."""
    import subprocess
    import sys

    text = (REPO / "README.md").read_text(encoding="utf-8")
    [spec] = re.findall(r"## A minimal spec\n\n```yaml\n(.*?)```", text, flags=re.DOTALL)
    section = text.split("## Sweeps and pandas", 1)[1].split("\n## ", 1)[0]
    [command] = re.findall(r"```bash\n(.*?)\n```", section, flags=re.DOTALL)
    [python] = re.findall(r"```python\n(.*?)```", section, flags=re.DOTALL)
    monkeypatch.chdir(tmp_path)
    (tmp_path / "my.yaml").write_text(spec + "simulation: {duration: 3.0}\n", encoding="utf-8")
    from rmpc_cli.cli import app
    from tests.helpers import runner

    assert runner.invoke(app, ["validate", "my.yaml"]).exit_code == 0
    args = command.split()[1:]
    assert args[args.index("--values") + 3] == "0:9"
    args[args.index("--values") + 3] = "0:1"
    res = runner.invoke(app, [*args, "--no-plots", "--workers", "1"])
    assert res.exit_code == 0, res.output
    script = python + "\nprint(len(s), run.metrics['steps'])\n"
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          check=False)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split()[-2:] == ["6", "60"]  # 3 alphas x 2 seeds; 3 s at Ts 0.05
