"""The exported API keeps complete docstrings: every callable has one, and every
parameter of its signature has its own ``name:`` (or ``name (type):``) entry in an
``Args:`` / ``Parameters:`` section (``Attributes:`` for dataclass fields), as the rest of
the package documents them (Google style, one parameter per line)."""

from __future__ import annotations

import dataclasses
import inspect
import re

import pytest

import torchpromp as tp
from torchpromp import sim

#: classes whose public methods and properties (those defined in torchpromp, not the ones
#: inherited from ``nn.Module``) are checked besides their constructor
CLASSES_WITH_METHODS = (tp.InteractionProMP, tp.Posterior, tp.TrajectoryDistribution,
                        tp.OnlineConditioner, tp.PhaseEstimatingOnlineConditioner,
                        tp.RBFBasis, sim.PlanarArm)

#: (object qualname, parameter) pairs that need no entry, each with its reason
EXEMPT: dict[tuple[str, str], str] = {}

_PARAM_SECTIONS = ("Args", "Arguments", "Parameters")
_SECTION = re.compile(r"^(\s*)([A-Z][A-Za-z ]*):\s*$")
_ENTRY = re.compile(r"^\s*\**(\w+)\s*(\([^)]*\))?:")


def _documented(doc: str | None, sections: tuple[str, ...]) -> set[str]:
    """Names with an entry ``name:`` / ``name (type):`` at the start of a line directly
    inside one of ``sections`` (Google style: entries indented below the header)."""
    names: set[str] = set()
    if not doc:
        return names
    lines = inspect.cleandoc(doc).splitlines()
    i = 0
    while i < len(lines):
        m = _SECTION.match(lines[i])
        if not m or m.group(2) not in sections:
            i += 1
            continue
        base = len(m.group(1))
        entry_indent = None
        i += 1
        while i < len(lines):
            line = lines[i]
            if not line.strip():
                i += 1
                continue
            indent = len(line) - len(line.lstrip())
            if indent <= base:
                break                                      # the next section (or prose)
            if entry_indent is None:
                entry_indent = indent
            if indent == entry_indent:
                e = _ENTRY.match(line)
                if e:
                    names.add(e.group(1))
            i += 1
    return names


def _public_members(cls) -> list[tuple[str, object]]:
    """``(qualname, function or property)`` of the public methods and properties that
    ``cls`` defines or inherits from a torchpromp class."""
    out, seen = [], set()
    for klass in cls.__mro__:
        if not klass.__module__.startswith("torchpromp"):
            continue
        for name, member in vars(klass).items():
            if name.startswith("_") or name in seen:
                continue
            seen.add(name)
            if isinstance(member, (staticmethod, classmethod)):
                member = member.__func__
            if isinstance(member, property) or inspect.isfunction(member):
                out.append((f"{cls.__name__}.{name}", member))
    return out


def _api() -> list[tuple[str, object]]:
    items = []
    for module in (tp, sim):
        for name in module.__all__:
            obj = getattr(module, name)
            if inspect.isclass(obj) or inspect.isfunction(obj):
                items.append((f"{module.__name__}.{name}", obj))
    for cls in CLASSES_WITH_METHODS:
        items.extend(_public_members(cls))
    return items


API = _api()


def _signature_params(obj) -> list[str]:
    """The parameters to document: of the function, or of the class's own ``__init__``
    (none for a class that inherits its constructor from outside torchpromp)."""
    if isinstance(obj, property):
        return []
    if inspect.isclass(obj):
        owner = next(k for k in obj.__mro__ if "__init__" in k.__dict__)
        if not owner.__module__.startswith("torchpromp"):
            return []
    try:
        sig = inspect.signature(obj)
    except (TypeError, ValueError):
        return []
    skip = (inspect.Parameter.VAR_POSITIONAL, inspect.Parameter.VAR_KEYWORD)
    return [p.name for p in sig.parameters.values()
            if p.name not in ("self", "cls") and p.kind not in skip]


def _docs(obj) -> list[str]:
    if isinstance(obj, property):
        return [obj.fget.__doc__ or ""]
    docs = [obj.__doc__ or ""]
    if inspect.isclass(obj):
        owner = next(k for k in obj.__mro__ if "__init__" in k.__dict__)
        if owner.__module__.startswith("torchpromp"):
            docs.append(owner.__dict__["__init__"].__doc__ or "")
    return docs


def _sections(obj) -> tuple[str, ...]:
    if inspect.isclass(obj) and dataclasses.is_dataclass(obj):
        return _PARAM_SECTIONS + ("Attributes",)
    return _PARAM_SECTIONS


PARAMS = [(qual, obj, p) for qual, obj in API for p in _signature_params(obj)
          if (qual, p) not in EXEMPT]


@pytest.mark.parametrize("qual, obj", API, ids=[q for q, _ in API])
def test_has_docstring(qual, obj):
    assert any(d.strip() for d in _docs(obj)), f"{qual} has no docstring"


@pytest.mark.parametrize("qual, obj, param", PARAMS, ids=[f"{q}:{p}" for q, _, p in PARAMS])
def test_parameter_has_own_entry(qual, obj, param):
    documented = set().union(*(_documented(d, _sections(obj)) for d in _docs(obj)))
    assert param in documented, (
        f"{qual}: parameter {param!r} has no '{param}:' entry of its own in an Args: "
        f"section (documented: {sorted(documented)})")


def test_the_parser_reads_google_style():
    doc = """Summary.

    Args:
        a: first.
            continued, b: not an entry.
        c (int): typed.
        d, e: two on one line count as neither.
        **kw: keywords.

    Returns:
        x: not an argument.
    """
    assert _documented(doc, _PARAM_SECTIONS) == {"a", "c", "kw"}


def _all_param_names(obj) -> set[str]:
    """Every parameter name of the signature, ``*args`` / ``**kwargs`` included."""
    if isinstance(obj, property):
        return set()
    target = obj
    if inspect.isclass(obj):
        target = next(k for k in obj.__mro__ if "__init__" in k.__dict__).__dict__["__init__"]
    try:
        return set(inspect.signature(target).parameters) - {"self", "cls"}
    except (TypeError, ValueError):
        return set()


DOCUMENTED = [(qual, obj) for qual, obj in API
              if not isinstance(obj, property) and _all_param_names(obj)]


@pytest.mark.parametrize("qual, obj", DOCUMENTED, ids=[q for q, _ in DOCUMENTED])
def test_every_entry_is_a_parameter(qual, obj):
    """The other direction: an ``Args:`` entry names a parameter that exists (a renamed or
    removed parameter leaves no stale entry behind)."""
    documented = set().union(*(_documented(d, _PARAM_SECTIONS) for d in _docs(obj)))
    stale = documented - _all_param_names(obj)
    assert not stale, f"{qual}: Args entries {sorted(stale)} name no parameter of its signature"


def test_a_stale_entry_is_found():
    def f(a, **kw):
        """Summary.

        Args:
            a: kept.
            b: removed from the signature.
            kw: keywords.
        """

    documented = _documented(f.__doc__, _PARAM_SECTIONS)
    assert documented - _all_param_names(f) == {"b"}
