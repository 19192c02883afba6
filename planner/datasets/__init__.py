"""Recorded robot data: the ``crp-dataset/1`` format (:mod:`planner.datasets.format`), readers that
convert public recordings to it (:mod:`planner.datasets.opencr`, :mod:`planner.datasets.armlab`) and
a cache of converted datasets (:func:`converted`)."""

from planner.datasets.format import (
    FORMAT,
    Dataset,
    DatasetError,
    Marker,
    Meta,
    Mount,
    Trial,
    read_dataset,
    write_dataset,
)
from planner.datasets.sources import SOURCES, convert_source, converted

__all__ = ["FORMAT", "Dataset", "DatasetError", "Marker", "Meta", "Mount", "Trial", "read_dataset", "write_dataset",
           "SOURCES", "convert_source", "converted"]
