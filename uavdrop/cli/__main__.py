"""``python -m uavdrop.cli``: the ``uavdrop`` command."""

import sys

from uavdrop.cli import main

sys.exit(main())
