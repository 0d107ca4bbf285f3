"""``python -m vampc.cli``: the ``vampc`` command line."""

import sys

from vampc.cli.main import main

sys.exit(main())
