"""``python -m bench`` is the ``bench`` command."""

import sys

try:
    from bench.cli import main
except KeyboardInterrupt:  # Ctrl-C while the command starts: one line, no traceback
    print("bench: error: interrupted (SIGINT) while starting", file=sys.stderr)
    sys.exit(3)

sys.exit(main())
