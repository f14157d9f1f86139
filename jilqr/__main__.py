"""`python -m jilqr ARGS`: the `jilqr` command line."""

import sys

from .cli import main

sys.exit(main())
