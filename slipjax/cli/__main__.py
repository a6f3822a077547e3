"""``python -m slipjax.cli``: the ``slipjax`` command line."""

import sys

from . import main

sys.exit(main())
