"""Argument checks of the scenario generators (:mod:`.scenarios`, :mod:`.obstacles`,
:mod:`.planar_arm`, :mod:`.realistic`).

Every check names the argument (and the scenario) in its message: a count that is not an
integer (``2.5``, ``True``, ``"3"``) is a ``TypeError``, a count, duration, rate or noise out
of range, NaN or infinite a ``ValueError``, before any random number is drawn, so a valid
call generates exactly the data it generated before these checks.
"""

from __future__ import annotations

import numbers
from collections.abc import Sequence

import numpy as np

from ..data.validation import check_integer, check_number

__all__ = ["check_count", "check_counts", "check_dropout", "check_nonnegative",
           "check_positive", "check_recording", "check_rng_seed"]


def check_count(where: str, name: str, value, lower: int = 1) -> int:
    """An integer count >= ``lower`` (never a bool, a string or a fractional float).

    Args:
        where: the scenario, e.g. ``"reaching"``, used in the message.
        name: the argument's name.
        value: the count.
        lower: the smallest allowed value.

    Returns:
        ``int(value)``.
    """
    return check_integer(f"{where}: {name}", value, lower)


def check_counts(where: str, name: str, value, max_length: int | None = None) -> list[int]:
    """A sequence of integer counts >= 0 with a positive sum (at least one demo).

    Args:
        where: the scenario, used in the message.
        name: the argument's name.
        value: the counts, e.g. ``(15, 20, 13)``.
        max_length: the largest number of entries (None: any).

    Returns:
        the counts as a list of ints.
    """
    if isinstance(value, (str, bytes)) or not isinstance(value, (Sequence, np.ndarray)) \
            or np.ndim(value) != 1:
        raise TypeError(f"{where}: {name} must be a sequence of integer counts, got {value!r}")
    if max_length is not None and len(value) > max_length:
        raise ValueError(f"{where}: {name} has {len(value)} entries, at most {max_length} "
                         f"allowed, got {list(value)!r}")
    counts = [check_integer(f"{where}: {name}[{i}]", v, 0) for i, v in enumerate(value)]
    if sum(counts) < 1:
        raise ValueError(f"{where}: {name} must ask for at least one demo, got {list(value)!r}")
    return counts


def check_positive(where: str, name: str, value) -> float:
    """A finite number > 0 (a duration, a rate, a time step)."""
    return check_number(f"{where}: {name}", value, 0.0, lower_open=True)


def check_nonnegative(where: str, name: str, value) -> float:
    """A finite number >= 0 (a noise std, a variability)."""
    return check_number(f"{where}: {name}", value, 0.0)


def check_dropout(where: str, name: str, value) -> float:
    """A probability or fraction of removed samples in ``[0, 1)``."""
    return check_number(f"{where}: {name}", value, 0.0, 1.0, upper_open=True)


#: more samples per demo than this (``duration * rate``) is refused: the scenarios are
#: seconds long, and 10^6 samples of 24 DoFs are ~190 MB per demo
MAX_SAMPLES_PER_DEMO = 1_000_000


def check_samples(where: str, duration: float, rate: float) -> None:
    """Refuse a ``duration * rate`` above :data:`MAX_SAMPLES_PER_DEMO` (a rate in Hz given
    in another unit, say), before anything is allocated.

    Args:
        where: the scenario, used in the message.
        duration: the longest demo duration [s].
        rate: sampling rate [Hz].
    """
    n = float(duration) * float(rate)
    if n > MAX_SAMPLES_PER_DEMO:
        raise ValueError(f"{where}: duration * rate = {n:.3g} samples per demo (duration "
                         f"{duration} s, rate {rate} Hz), more than {MAX_SAMPLES_PER_DEMO:,}; "
                         "give the rate in Hz and the duration in seconds")


def check_recording(where: str, duration, rate, noise, dropout,
                    dropout_name: str = "dropout") -> None:
    """The sampling and sensor arguments every scenario shares.

    Args:
        where: the scenario, used in the message.
        duration: nominal demo duration [s], finite > 0.
        rate: sampling rate [Hz], finite > 0.
        noise: sensor noise std, finite >= 0.
        dropout: fraction of lost samples, in [0, 1).
        dropout_name: that argument's name (``"dropout"`` or ``"drop"``).
    """
    check_positive(where, "duration", duration)
    check_positive(where, "rate", rate)
    check_samples(where, duration, rate)
    check_nonnegative(where, "noise", noise)
    check_dropout(where, dropout_name, dropout)


def check_rng_seed(where: str, seed) -> None:
    """A seed for ``numpy.random.default_rng``: a bool, a string or a float is a
    ``TypeError`` naming ``seed`` (it is never rounded), a negative integer a
    ``ValueError``; None, integers >= 0, sequences of them and numpy generators pass."""
    if isinstance(seed, (bool, np.bool_, str, bytes)) or (
            isinstance(seed, numbers.Real) and not isinstance(seed, numbers.Integral)):
        raise TypeError(f"{where}: seed must be an integer >= 0 (or a numpy Generator), "
                        f"got {seed!r}")
    if isinstance(seed, numbers.Integral) and int(seed) < 0:
        raise ValueError(f"{where}: seed must be an integer >= 0, got {int(seed)}")
