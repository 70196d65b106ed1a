"""Rendered datasets: the format (:mod:`.format`), :func:`open` to read one, :class:`DatasetWriter` to write one.

Every stage that reads a dataset (the render check, calibration, intrinsics pre-calibration, the
score, stereo truth, dense-depth quality, the localisation and distance experiments, the reports)
goes through :func:`open`; :meth:`Dataset.as_built_rig` is the ground truth exactly as rendered.
"""

from .dataset import Dataset, open
from .format import (DATASET_SCHEMA, GT_SCHEMA, READABLE_SCHEMAS, Board, Exposure, Frame, Layer, Manifest, Settings, View,
                     ViewTruth, read_manifest, write_detections)
from .writer import DatasetWriter

__all__ = ["Dataset", "open", "DatasetWriter", "DATASET_SCHEMA", "GT_SCHEMA", "READABLE_SCHEMAS", "Board", "Exposure",
           "Frame", "Layer", "Manifest", "Settings", "View", "ViewTruth", "read_manifest", "write_detections"]
