"""The data sets shipped with the package, loaded by name.

>>> from torchpromp.data import available_datasets, load_dataset
>>> sorted(available_datasets())
['toolbox']
>>> demos = load_dataset("toolbox")  # same as Demonstrations.load("toolbox")
"""

from __future__ import annotations

from .demonstrations import Demonstrations
from .registry import available_datasets, dataset_path

__all__ = ["available_datasets", "dataset_path", "load_dataset"]


def load_dataset(name: str) -> Demonstrations:
    """Load a bundled data set by name.

    Args:
        name: one of :func:`available_datasets` (``"toolbox"``: the 48 demos of Sect. 4.3,
            D = 10 DoFs ``human_x/y/z`` (m, observed) + ``robot_q1..7`` (rad), labels 0-2).

    Returns:
        :class:`~torchpromp.data.Demonstrations` with M demos ``(T_i, D)``.

    Raises:
        ValueError: unknown name (the message lists the available ones).
    """
    return Demonstrations.load(dataset_path(name))
