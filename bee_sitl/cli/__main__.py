"""``python -m bee_sitl.cli``: the ``bee-sitl`` command (how the launcher starts children)."""

import sys

from bee_sitl.cli import main

sys.exit(main())
