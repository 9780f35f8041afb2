"""``python -m hubotd.cli``: the ``hubotd`` command."""

import sys

from hubotd.cli.hubotd import main

sys.exit(main())
