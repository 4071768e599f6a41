"""`python -m fusionloc` = the `fusionloc` command."""

import sys

from fusionloc.cli import main

sys.exit(main())
