import os as _os

# One BLAS thread: the loops use tiny matrices; idle BLAS threads spin on 2 cores.
_os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
