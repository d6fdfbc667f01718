"""``python -m sb3_grcpo.experiments``: the ``sb3-grcpo`` command."""

import sys

from sb3_grcpo.experiments.cli import main

sys.exit(main())
