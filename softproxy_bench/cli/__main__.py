"""``python -m softproxy_bench.cli``: the ``softproxy`` command."""

import sys

from softproxy_bench.cli import main

sys.exit(main())
