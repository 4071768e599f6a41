"""Former location of `fusionloc.models.pointnet2`, kept so that code written against it still imports."""

import sys

from fusionloc.models import pointnet2 as _module

sys.modules[__name__] = _module
