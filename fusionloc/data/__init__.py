"""Data: the 7-Scenes reader (`reader`), the torch dataset (`dataset`), image transforms,
pseudo-LiDAR point clouds, pose targets and their normalisation, and small synthetic
datasets for tests (`testing`)."""

from fusionloc.data.reader import Frame, SevenScenesReader

__all__ = ["Frame", "SevenScenesReader"]
