"""Former location of `fusionloc.data.transforms`, kept so that code written against it still imports."""

import sys

from fusionloc.data import transforms as _module

sys.modules[__name__] = _module
