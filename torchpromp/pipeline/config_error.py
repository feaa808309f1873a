"""The one error of config validation (:mod:`.config_schema`, :mod:`.config_paths`)."""

from __future__ import annotations

import math

__all__ = ["ConfigError", "check_number", "fail"]


class ConfigError(ValueError):
    """A config value of the wrong type or range, or one this machine cannot run.

    The message is one line: the field, what is wrong, and the fix.
    """


def fail(key: str, why: str, fix: str) -> None:
    """Raise the :class:`ConfigError` ``"<key>: <why>; fix: <fix>"``.

    Args:
        key: the config field.
        why: what is wrong.
        fix: the override (or step) that fixes it.
    """
    raise ConfigError(f"{key}: {why}; fix: {fix}")


def check_number(key, value, lo=None, hi=None, lo_open=False, hi_open=False, auto=False,
                 integer=False, strings=()) -> None:
    """Fail unless ``value`` is a finite number (an integer with ``integer``) in the range
    given by ``lo`` / ``hi`` (open ends with ``lo_open`` / ``hi_open``), or ``"auto"``
    (with ``auto``), or one of ``strings``; the fix names the range."""
    if (auto and value == "auto") or (isinstance(value, str) and value in strings):
        return
    ok = isinstance(value, (int, float)) and not isinstance(value, bool)
    if ok and integer:
        ok = isinstance(value, int)
    if ok:
        ok = math.isfinite(value)
        if lo is not None:
            ok = ok and (value > lo if lo_open else value >= lo)
        if hi is not None:
            ok = ok and (value < hi if hi_open else value <= hi)
    if not ok:
        rng = []
        if lo is not None:
            rng.append(f"{'>' if lo_open else '>='} {lo}")
        if hi is not None:
            rng.append(f"{'<' if hi_open else '<='} {hi}")
        kind = "an integer" if integer else "a number"
        names = (["'auto'"] if auto else []) + [repr(x) for x in strings]
        want = f"{kind} {' and '.join(rng)}".strip() + "".join(f" or {x}" for x in names)
        fail(key, f"got {value!r}, expected {want}", f"set {key} to {want}")
