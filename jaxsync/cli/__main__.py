"""``python -m jaxsync.cli``: the ``jaxsync`` command (a sweep's parent starts its workers this way)."""
import sys

from jaxsync.cli import main

sys.exit(main())
