"""Command-line tools: the `robot3` console script and its subcommands."""

import os

# One BLAS thread, set before anything imports numpy (the `robot3` script imports this package
# first): a BLAS worker thread spins on the other core after each call, where the LLC's link
# thread and the log writers need to run, and our matrices are far too small to share out.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
