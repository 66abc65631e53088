"""``python -m filterkit``: the ``filterkit`` command."""

import sys

from filterkit.cli import main

sys.exit(main())
