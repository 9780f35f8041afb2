"""``python -m hubotd.cli.hubot``: the ``hubot`` command."""

import sys

from hubotd.cli.hubot import main

sys.exit(main())
