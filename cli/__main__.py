"""``python -m cli``: the same as the ``gpp`` script."""

import sys

from cli.main import main

sys.exit(main())
