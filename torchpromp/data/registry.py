"""Names of the data sets bundled with the package and the files they live in.

Plain paths only (no :class:`~torchpromp.data.Demonstrations`): both
:meth:`Demonstrations.load <torchpromp.data.Demonstrations.load>` and
:func:`torchpromp.data.load_dataset` resolve names here.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["available_datasets", "bundled_dir", "dataset_path", "resolve_data_file"]

# name -> (file in the package's data folder, one-line description)
_DATASETS = {
    "toolbox": ("toolbox.npz", ("Sect. 4.3: 48 human-robot demos of 3 tasks (human_x/y/z "
                                "observed, robot_q1..7; labels for evaluation only)")),
}


def bundled_dir() -> Path:
    """The package folder holding the bundled data files.

    Returns:
        ``torchpromp/data`` (inside the installed package).
    """
    return Path(__file__).resolve().parent


def available_datasets() -> dict[str, str]:
    """The bundled data sets.

    Returns:
        mapping name -> one-line description, e.g. ``{"toolbox": "Sect. 4.3: ..."}``.
    """
    return {name: desc for name, (_, desc) in _DATASETS.items()}


def dataset_path(name: str) -> Path:
    """The file of a bundled data set.

    Args:
        name: a bundled data set's name (``"toolbox"``), or its file name
            (``"toolbox.npz"``).

    Returns:
        the absolute path of the packaged file.

    Raises:
        ValueError: unknown name (the message lists the available ones).
        FileNotFoundError: the package was installed without its data files.
    """
    key = str(name)
    for ds, (fname, _) in _DATASETS.items():
        if key in (ds, fname):
            p = bundled_dir() / fname
            if not p.is_file():
                raise FileNotFoundError(f"bundled data set {ds!r}: {str(p)!r} is missing "
                                        "(the package was installed without its data files)")
            return p
    raise ValueError(f"unknown bundled data set {key!r}; available: {sorted(_DATASETS)}")


def resolve_data_file(path) -> Path:
    """Where to read ``path`` from: the file itself, else a bundled data set of that name.

    An existing file always wins. Otherwise a bare bundled name (``"toolbox"``) or a path
    whose file name is that of a bundled file (``"data/toolbox.npz"``, the documented
    location relative to the repository root) resolves to the packaged copy, from any
    working directory.

    Args:
        path: a file path (``str`` or ``os.PathLike``) or a bundled data set's name.

    Returns:
        the path to read.

    Raises:
        TypeError: ``path`` is not a ``str`` or ``os.PathLike``.
        FileNotFoundError: neither a file nor a bundled data set (the message lists them).
    """
    if not isinstance(path, (str, os.PathLike)):
        raise TypeError(f"Demonstrations.load: expected a file path or a bundled data set name, "
                        f"got {type(path).__name__}")
    p = Path(path).expanduser()
    if p.exists():
        return p
    key = os.fspath(path)
    for ds, (fname, _) in _DATASETS.items():
        if key == ds or p.name == fname:
            return dataset_path(ds)
    raise FileNotFoundError(f"Demonstrations.load: no such file {str(p)!r} (bundled data sets, "
                            f"loadable by name: {sorted(_DATASETS)})")
