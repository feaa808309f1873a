"""Demonstrations, every file format, the one atomic writer and the bundled data sets.

Modules: :mod:`.demonstrations` (the container and its CSV-folder loader), :mod:`.loaders`
(the CSV writer and LASA), :mod:`.npz` / :mod:`.csv`
/ :mod:`.lasa` (file formats as plain arrays), :mod:`.atomic` (:func:`atomic_write`),
:mod:`.bundled` (data sets shipped with the package, by name), :mod:`.rest` (the rest
before and after a movement, :func:`trim_rest`), :mod:`.streams` (two recording streams
merged onto one time base, :func:`merge_streams`), :mod:`.orientation` (quaternion DoFs
made continuous, :func:`continuous_quaternions`), :mod:`.validation`.
"""

from .atomic import atomic_write, atomic_write_text
from .bundled import available_datasets, load_dataset
from .demonstrations import Demonstrations, demonstrations_from_csv_dir, resolve_dofs
from .loaders import load_lasa, save_csv_dir
from .orientation import continuous_quaternions
from .rest import trim_rest
from .streams import merge_streams, streams_from_csv_dir

__all__ = ["Demonstrations", "atomic_write", "atomic_write_text", "available_datasets",
           "continuous_quaternions", "demonstrations_from_csv_dir", "load_dataset",
           "load_lasa", "merge_streams", "resolve_dofs", "save_csv_dir",
           "streams_from_csv_dir", "trim_rest"]
