"""vtc-drake: transparent virtual coupling for haptic rendering on Drake."""

import os as _os

# One BLAS thread unless the user chose otherwise: this project's matrices are small (at most
# a few hundred states), where a second OpenBLAS thread costs far more than it gives. On this
# 2-core machine under load, an 8x8 matrix exponential took 34 µs with one thread and 1.6 ms
# with two (python benchmarks/blas_threads.py). Set before numpy is first imported; a variable the
# user has set is left alone.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")
