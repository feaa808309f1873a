"""One responsibility per file: no package module grows past the project's 450 lines."""

from pathlib import Path

import pytest

import torchpromp

LIMIT = 450
MODULES = sorted(Path(torchpromp.__file__).parent.rglob("*.py"))


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(p.parents[1])))
def test_module_is_at_most_450_lines(path):
    n = len(path.read_text().splitlines())
    assert n <= LIMIT, f"{path.name}: {n} lines; split it by responsibility"
