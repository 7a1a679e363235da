"""`python -m phri` runs the `phri` command."""

import sys

from phri.cli import main

sys.exit(main())
