"""`python -m fusionloc` = the `fusionloc` command."""

import sys

from fusionloc.commands.cli import main

sys.exit(main())
