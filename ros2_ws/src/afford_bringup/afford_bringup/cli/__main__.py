"""`python -m afford_bringup.cli`: the `afford` command without its console script."""

import sys

from afford_bringup.cli import main

sys.exit(main())
