"""Former location of `fusionloc.models.losses`, kept so that code written against it still imports."""

import sys

from fusionloc.models import losses as _module

sys.modules[__name__] = _module
