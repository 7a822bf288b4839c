"""``python -m usdfacekey.cli``: the same as the ``usdfacekey`` console script."""

import sys

from .main import main

sys.exit(main())
