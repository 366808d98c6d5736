"""Run the ``qpretarget`` command as ``python -m qpretarget``."""

import sys

# An entry point, like the ``qpretarget`` script: it may import the applications, which
# the library core never does.
from .apps.cli import main

sys.exit(main())
