"""``python -m meshsmooth``: the ``meshsmooth`` command line."""

import sys

from meshsmooth.cli import main

sys.exit(main())
