import sys

from simloc.cli import main

sys.exit(main())
