"""``python -m dkmp.cli``: the ``dkmp`` command."""

import sys

from dkmp.cli import main

sys.exit(main())
