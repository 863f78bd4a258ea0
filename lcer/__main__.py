"""``python -m lcer`` is the ``lcer`` command (see :mod:`lcer.cli`)."""

import sys

from lcer.cli import main

sys.exit(main())
