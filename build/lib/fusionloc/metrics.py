"""Former location of `fusionloc.evaluation.metrics`, kept so that code written against it still imports."""

import sys

from fusionloc.evaluation import metrics as _module

sys.modules[__name__] = _module
