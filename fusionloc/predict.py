"""Former location of `fusionloc.evaluation.predict`, kept so that code written against it still imports."""

import sys

from fusionloc.evaluation import predict as _module

sys.modules[__name__] = _module
