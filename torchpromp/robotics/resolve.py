"""Where the robot models come from: the bundled URDF arms by name (and aliases), URDF
paths, and the lazy import of the optional ``pytorch_kinematics``."""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["ROBOT_NAMES", "import_pytorch_kinematics", "leaf_links", "parse_urdf",
           "resolve_urdf", "robot_data_dirs"]

# name -> (URDF file name, default end link)
_ROBOTS = {
    "kuka_lwr4": ("kuka_lwr4.urdf", "kuka_lwr4_flange"),
    "kuka_iiwa14": ("kuka_iiwa14.urdf", "kuka_iiwa14_flange"),
}
_ALIASES = {
    "lwr4": "kuka_lwr4",
    "lwr": "kuka_lwr4",
    "kuka_lwr": "kuka_lwr4",
    "kuka_lwr4+": "kuka_lwr4",
    "iiwa14": "kuka_iiwa14",
    "iiwa": "kuka_iiwa14",
    "kuka_iiwa": "kuka_iiwa14",
}
#: Names accepted by :func:`load_robot` (besides a path to a URDF file).
ROBOT_NAMES: tuple[str, ...] = tuple(_ROBOTS)


def import_pytorch_kinematics():
    """The ``pytorch_kinematics`` module, or an ImportError that says how to install it."""
    try:
        import pytorch_kinematics as pk
    except ImportError as err:  # pragma: no cover - depends on the environment
        raise ImportError(
            "torchpromp.kinematics needs the optional dependency 'pytorch-kinematics' "
            "(pip install 'torchpromp[kinematics]' or pip install pytorch-kinematics)"
        ) from err
    return pk


def robot_data_dirs() -> list[Path]:
    """Folders searched for the bundled URDFs, in order.

    Returns:
        list of folders: today only the package's own ``torchpromp/robotics/urdf``.
    """
    here = Path(__file__).resolve().parent
    return [here / "urdf"]


def _known_names_text() -> str:
    return ", ".join(repr(n) for n in ROBOT_NAMES)


def resolve_urdf(name_or_path) -> tuple[Path, str | None, str]:
    """Find the URDF of a bundled robot name (or alias) or of a path.

    Args:
        name_or_path: a name of :data:`ROBOT_NAMES`, an alias, or a path to a ``.urdf``.

    Returns:
        ``(URDF path, default end link or None, robot name)``.
    """
    if isinstance(name_or_path, (str, os.PathLike)):
        key = os.fspath(name_or_path)
    else:
        raise TypeError(
            f"load_robot: expected a robot name ({_known_names_text()}) or a URDF path, "
            f"got {type(name_or_path).__name__}"
        )
    canon = _ALIASES.get(key.lower(), key.lower())
    if canon in _ROBOTS:
        fname, end_link = _ROBOTS[canon]
        tried = [d / fname for d in robot_data_dirs()]
        for p in tried:
            if p.is_file():
                return p, end_link, canon
        raise FileNotFoundError(
            f"URDF for robot {canon!r} not found; looked at: "
            + ", ".join(f"'{p}'" for p in tried)
            + f". Known robot names: {_known_names_text()}"
        )
    p = Path(key).expanduser()
    if p.is_dir():
        raise FileNotFoundError(
            f"'{p}' is a directory, not a URDF file (and {key!r} is not a known robot name). "
            f"Known robot names: {_known_names_text()}; or pass the path to a .urdf file")
    if not p.is_file():
        raise FileNotFoundError(
            f"URDF file not found: '{p}' (and {key!r} is not a known robot name). "
            f"Known robot names: {_known_names_text()}; or pass the path to an existing "
            f".urdf file"
        )
    return p, None, p.stem


def parse_urdf(pk, urdf, path=None):
    """The full ``pytorch_kinematics`` chain of URDF text, or a ``ValueError`` naming the
    file when the text is not a URDF (not XML, no robot, a broken joint).

    Args:
        pk: the ``pytorch_kinematics`` module.
        urdf: URDF text (``str`` or ``bytes``).
        path: the file it came from, for the message (None: text given directly).

    Returns:
        the ``pytorch_kinematics`` chain of every link.
    """
    try:
        return pk.build_chain_from_urdf(urdf)
    except Exception as err:  # the XML and URDF parsers raise many types
        what = f"'{path}'" if path is not None else "the URDF text"
        first = (str(err).splitlines() or [""])[0][:200]
        raise ValueError(f"{what} is not a valid URDF robot description "
                         f"({type(err).__name__}: {first})") from err


def leaf_links(chain) -> list[str]:
    """Names of the links without a child, in the chain's frame order (public API only:
    ``Chain.get_frame_names`` and ``Chain.find_frame(name).children``)."""
    out = []
    for name in chain.get_frame_names(exclude_fixed=False):
        frame = chain.find_frame(name)
        if frame is not None and not frame.children:
            out.append(str(name).strip("\n"))
    return out


