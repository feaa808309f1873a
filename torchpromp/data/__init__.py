"""Demonstrations, every file format, the one atomic writer and the bundled data sets."""

from .demonstrations import Demonstrations, resolve_dofs
from .formats import demonstrations_from_csv_dir, load_lasa, save_csv_dir

__all__ = ["Demonstrations", "demonstrations_from_csv_dir", "load_lasa", "resolve_dofs",
           "save_csv_dir"]
