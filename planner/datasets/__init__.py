"""Recorded robot data: the ``crp-dataset/1`` format (:mod:`planner.datasets.format`), readers that
convert public recordings to it (:mod:`planner.datasets.opencr`, :mod:`planner.datasets.armlab`) and
a cache of converted datasets (:func:`converted`)."""

from planner.datasets.format import (FORMAT, Dataset, DatasetError, Marker, Meta, Mount, Trial,  # noqa: F401
                                     read_dataset, write_dataset)
from planner.datasets.sources import SOURCES, convert_source, converted  # noqa: F401
