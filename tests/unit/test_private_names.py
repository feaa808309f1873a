"""No private name is used outside its module (the project's standard).

Checked statically over the package, the tests, the benchmarks and the scripts:

* an import of a private name (``from torchpromp.x import _f``) or of a private module
  (``torchpromp.sim._human``) from outside that module's own package;
* an attribute ``_name`` read from a torchpromp module bound by an import
  (``one_shot._kernels()``);
* outside the package, an attribute ``_name`` that some torchpromp class sets on ``self``
  (``post._cond``), read from anything but ``self``.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import torchpromp

PACKAGE = Path(torchpromp.__file__).parent
ROOT = PACKAGE.parent
SOURCES = sorted(p for d in (PACKAGE, ROOT / "tests", ROOT / "bench", ROOT / "scripts")
                 for p in d.rglob("*.py"))


def private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def absolute(node: ast.ImportFrom, path: Path) -> str:
    """The absolute module of ``from ... import`` in the file at ``path``."""
    if not node.level:
        return node.module or ""
    package = module_name(path).split(".")
    if path.name != "__init__.py":
        package = package[:-1]
    base = package[:len(package) - node.level + 1]
    return ".".join(base + ([node.module] if node.module else []))


def self_attributes() -> set[str]:
    """Private attribute names the package's classes set on ``self``."""
    names = set()
    for path in PACKAGE.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if (isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store)
                    and isinstance(node.value, ast.Name) and node.value.id == "self"
                    and private(node.attr)):
                names.add(node.attr)
    return names


SELF_ATTRIBUTES = self_attributes()


def violations(path: Path) -> list[str]:
    """Each use of a private torchpromp name in the file at ``path``."""
    tree = ast.parse(path.read_text())
    here = module_name(path)
    inside = path.is_relative_to(PACKAGE)
    found, modules = [], set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.startswith("torchpromp"):
                    modules.add(alias.asname or alias.name.split(".")[0])
        elif isinstance(node, ast.ImportFrom):
            source = absolute(node, path)
            if not source.startswith("torchpromp"):
                continue
            parts = source.split(".")
            for i, part in enumerate(parts):
                # a private module may be imported by its own package only
                if private(part) and not here.startswith(".".join(parts[:i])):
                    found.append(f"line {node.lineno}: imports private module {source}")
            for alias in node.names:
                if private(alias.name):
                    found.append(f"line {node.lineno}: imports {alias.name} from {source}")
                else:
                    modules.add(alias.asname or alias.name)
    for node in ast.walk(tree):
        if not isinstance(node, ast.Attribute) or not private(node.attr):
            continue
        base = node.value
        while isinstance(base, ast.Attribute):
            base = base.value
        if isinstance(node.value, (ast.Name, ast.Attribute)) and isinstance(base, ast.Name) \
                and base.id in modules and not (isinstance(node.value, ast.Name)
                                                and node.value.id == "self"):
            found.append(f"line {node.lineno}: reads {base.id}...{node.attr}")
        elif not inside and node.attr in SELF_ATTRIBUTES and not (
                isinstance(node.value, ast.Name) and node.value.id in ("self", "cls")):
            found.append(f"line {node.lineno}: reads the private attribute .{node.attr}")
    return sorted(found, key=lambda f: int(f.split()[1].rstrip(":")))


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(ROOT)))
def test_no_private_name_outside_its_module(path):
    assert violations(path) == []


def test_the_check_finds_private_uses(tmp_path):
    """The check itself: each kind of use it looks for is reported."""
    bad = ROOT / "tests" / "unit" / "_probe_private_names.py"
    bad.write_text("import torchpromp as tp\n"
                   "from torchpromp.model import one_shot\n"
                   "from torchpromp.model.one_shot import _phase\n"
                   "from torchpromp.sim._probe import x\n"
                   "one_shot._kernels()\n"
                   "tp.model._x\n"
                   "post = None\n"
                   "post._cond\n")
    try:
        found = violations(bad)
    finally:
        bad.unlink()
    assert [f.split(":")[0] for f in found] == ["line 3", "line 4", "line 5", "line 6",
                                                "line 8"], found
