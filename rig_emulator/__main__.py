"""``python -m rig_emulator``: see :mod:`rig_emulator.cli`."""

import sys

from rig_emulator.cli import main

sys.exit(main())
