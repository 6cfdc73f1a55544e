"""The suite's marks: the inner loop (``-m "not integration"``) starts no process
(tests/conftest.py)."""

from __future__ import annotations

import subprocess
import sys

import pytest


def test_a_test_without_the_integration_mark_cannot_start_a_process() -> None:
    with pytest.raises(AssertionError, match=r"test_markers\.py::test_a_test_without_the_"
                       r"integration_mark_cannot_start_a_process starts a process: mark it "
                       r"@pytest\.mark\.integration"):
        subprocess.run([sys.executable, "-c", "pass"], check=True)


@pytest.mark.integration
def test_an_integration_test_can() -> None:
    assert subprocess.run([sys.executable, "-c", "pass"], check=True).returncode == 0


class _Item:
    """What the collection hook reads and writes of a test item."""

    def __init__(self, *marks: str) -> None:
        self.marks = set(marks)
        self.fixturenames: tuple[str, ...] = ()

    def get_closest_marker(self, name: str) -> str | None:
        return name if name in self.marks else None

    def add_marker(self, mark: pytest.MarkDecorator) -> None:
        self.marks.add(mark.name)


def test_a_slow_test_is_an_integration_test() -> None:
    from tests.conftest import pytest_collection_modifyitems

    slow, quick = _Item("slow"), _Item()
    pytest_collection_modifyitems([slow, quick])  # type: ignore[list-item]
    assert slow.marks == {"slow", "integration"}
    assert quick.marks == set()
