"""What the processes must agree on: message types, MAVLink helpers, zenoh keys,
codecs, frame conversions and the typed-parameter schema.

This package imports nothing else of the project.
"""

import os as _os

# One BLAS thread: the loops use tiny matrices; idle BLAS threads spin on 2 cores.
_os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
