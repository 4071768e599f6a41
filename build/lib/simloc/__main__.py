import sys

from simloc.commands.cli import main

sys.exit(main())
