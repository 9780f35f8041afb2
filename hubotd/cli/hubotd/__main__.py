"""``python -m hubotd.cli.hubotd``: the ``hubotd`` command (``python -m hubotd.cli`` too)."""

import sys

from hubotd.cli.hubotd import main

sys.exit(main())
