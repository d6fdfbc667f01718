"""``python -m sb3_grcpo.experiments``: the ``sb3-grcpo`` command."""

import sys

from sb3_grcpo.experiments import main

sys.exit(main())
