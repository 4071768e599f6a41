"""Exports of a 7-Scenes-layout dataset into the formats other tools read (`simloc export`): ACE
and DSAC* (with exact scene coordinates), TUM RGB-D, COLMAP and kapture (with depth maps).
One module per format; `base.FORMATS` lists them."""

from simloc.dataset.export import ace, colmap, kapture, tum  # noqa: F401  (each registers its format)
from simloc.dataset.export.base import FORMATS, exporter
from simloc.dataset.export.run import ExportConfig, export

__all__ = ["FORMATS", "ExportConfig", "export", "exporter"]
