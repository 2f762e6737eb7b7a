"""``python -m fusionservo.cli``: the same as the ``fusionservo`` command."""

import sys

from . import main

sys.exit(main())
