"""``python -m tcpf_gcs.cli``: the same as ``tcpf-gcs``."""

import sys

from tcpf_gcs.cli import main

sys.exit(main())
