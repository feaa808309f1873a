"""Compatibility module (``torchpromp.io`` points here): the file-format functions that
build :class:`~torchpromp.data.Demonstrations`. New code imports from
:mod:`torchpromp.data`."""

from .demonstrations import demonstrations_from_csv_dir
from .loaders import load_lasa, save_csv_dir

__all__ = ["demonstrations_from_csv_dir", "load_lasa", "save_csv_dir"]
