"""Former location of `fusionloc.data.pointcloud`, kept so that code written against it still imports."""

import sys

from fusionloc.data import pointcloud as _module

sys.modules[__name__] = _module
