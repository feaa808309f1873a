"""Every Python example of the README runs as printed.

The blocks are read from README.md itself, so an edited example is tested as edited. The
first block ("Ten lines") runs on its own. The blocks of each later section run in order
in one namespace, a copy of the first block's (a later example may use its ``demos``,
``model``, ``z`` and ``y``; the blocks of a section continue each other), with nothing
added: an example that uses a name the README defines nowhere fails here.
Blocks that need the user's own files are run by ``test_own_data.py`` instead, which builds
those files; they are listed in ``ELSEWHERE`` and the test checks that they still exist.
A new block with none of these runs as it is.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

pytestmark = pytest.mark.usefixtures("one_thread")

README = Path(__file__).resolve().parents[2] / "README.md"

#: first code line -> the test that covers that block with the files it needs
ELSEWHERE = {
    "import torchpromp as tp": "test_own_data.py (a folder of CSV recordings)",
    'model = tp.InteractionProMP.load("outputs/train/<run>/model.pt")':
        "test_own_data.py (a trained model file)",
}


def readme_sections() -> list[tuple[str, list[str]]]:
    """``[(heading, [python blocks])]`` in README order, sections without examples left out."""
    out: list[tuple[str, list[str]]] = []
    heading, fence = "", False
    for part in re.split(r"(```python\n.*?```)", README.read_text(), flags=re.DOTALL):
        if part.startswith("```python\n"):
            block = part[len("```python\n"):-3]
            if out and out[-1][0] == heading:
                out[-1][1].append(block)
            else:
                out.append((heading, [block]))
            continue
        for line in part.splitlines():
            fence = not fence if line.startswith("```") else fence
            if not fence and line.startswith("#"):
                heading = line.lstrip("#").strip()
    return out


def readme_blocks() -> list[str]:
    return [b for _, blocks in readme_sections() for b in blocks]


def run_code(code: str, name: str, ns: dict) -> None:
    """Run a README example in ``ns``; tracebacks name the block."""
    exec(compile(code, name, "exec"), ns)  # noqa: S102 - the README's own examples


def first_line(block: str) -> str:
    return block.splitlines()[0].strip()


def needs_own_files(block: str) -> bool:
    """The "Use your own data" blocks: CSV folders and model files of the user's."""
    return first_line(block) in ELSEWHERE and ("from_csv_dir(\"my_recordings\"" in block
                                               or "outputs/train/" in block)


def test_the_readme_has_the_examples_this_test_knows():
    firsts = [first_line(b) for b in readme_blocks()]
    assert firsts[0] == "import torch, torchpromp as tp"                  # "Ten lines"
    for line in ELSEWHERE:
        assert line in firsts, f"README block starting {line!r} is gone: update this test"


@pytest.fixture(scope="module")
def ten_lines_namespace(one_thread):
    ns: dict = {}
    run_code(readme_blocks()[0], "README block 0", ns)
    return ns


SECTIONS = readme_sections()


@pytest.mark.parametrize("index", range(1, len(SECTIONS)),
                         ids=[h[:40] for h, _ in SECTIONS[1:]])
def test_readme_section_examples_run(index, ten_lines_namespace, tmp_path, monkeypatch):
    heading, blocks = SECTIONS[index]
    runnable = [b for b in blocks if not needs_own_files(b)]
    if not runnable:
        pytest.skip(f"README section {heading!r} is covered by "
                    f"{ELSEWHERE[first_line(blocks[0])]}")
    monkeypatch.chdir(tmp_path)                       # examples that write files write here
    ns = dict(ten_lines_namespace)
    for i, block in enumerate(runnable):
        run_code(block, f"README {heading!r} block {i}", ns)
