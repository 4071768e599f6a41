"""Former location of `fusionloc.data.testing`, kept so that code written against it still imports."""

import sys

from fusionloc.data import testing as _module

sys.modules[__name__] = _module
