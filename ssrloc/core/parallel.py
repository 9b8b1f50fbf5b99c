"""numba's threading layer for every compiled kernel of ssrloc: its own work-queue threads.

Always available (no TBB / OpenMP version to match), a prange loop whose iterations are independent gives the
same result on any thread count, and it never touches OpenMP. numba's OpenMP layer, once launched, sets the
process's OpenMP thread count to numba's (the machine's cores): torch shares that runtime, so LLMZip's forwards
after the first interval kernel ran at that count instead of the codec's, and the first coding call of a
process with `threads` ≠ cores computed other numbers than the later ones (measured: threads 1 on 2 cores,
10 of 20 streams differed). The layer is fixed at the first parallel launch, so every module with a kernel
imports this one before compiling any.
"""

from __future__ import annotations

import numba

numba.config.THREADING_LAYER = "workqueue"
