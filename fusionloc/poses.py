"""Former location of `fusionloc.data.poses`, kept so that code written against it still imports."""

import sys

from fusionloc.data import poses as _module

sys.modules[__name__] = _module
