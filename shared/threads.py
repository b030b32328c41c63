"""Thread budgets that fit the host: how many BLAS/OpenMP and torch intra-op threads a process uses.

A service process gets the cores it may run on (``os.sched_getaffinity``) divided by the replicas
that share them (``AFT_REPLICAS``, default 1), at least one; ``AFT_THREADS`` sets the number
outright. :func:`limit_threads` writes the budget into the variables the native thread pools read
when they load (OpenBLAS, MKL, OpenMP, numexpr), so it must run before numpy, scipy or torch are
imported: a service's ``__main__`` calls it first. Idle pool threads also wait passively, so that a
spinning idle thread does not steal the core another thread or process needs: OpenMP's
(``OMP_WAIT_POLICY=PASSIVE``) and numpy's OpenBLAS, whose workers otherwise spin for about 2^28
cycles after every call (``OPENBLAS_THREAD_TIMEOUT=4``: 2^4). The transfer service then hands the
same budget to ``torch.set_num_threads``.

Measured on the 2-core development machine under load 18-30, the transfer network's forward on
1,500 points, separate processes alternated, medians of 3: 2 threads spinning (OpenMP's default)
9,051 ms [7,508-13,125], 2 threads waiting passively 115 ms [69-2,085], 1 thread 1,273 ms
[1,014-1,859].

OpenBLAS's spin, same machine, load 1.1-1.5, separate processes alternated (6 each, medians of 6
calls): the transfer stage on the bundled mug query 324 -> 298 ms wall, 483 -> 387 ms CPU (the
descriptor lookup's torch ``cdist`` 35 -> 23 ms: it no longer shares a core with a spinning BLAS
worker); the grasp planner's warm plan about the same wall (101-164 against 118-175 ms), half the CPU
(202-325 against 122-175 ms).

No numpy or torch here: this module is imported before them, on the robot too.
"""

from __future__ import annotations

import os

#: The variables native thread pools read at load time.
THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "BLIS_NUM_THREADS",
                    "VECLIB_MAXIMUM_THREADS", "NUMEXPR_NUM_THREADS")


#: log2 of the cycles an idle OpenBLAS worker spins before it sleeps (OpenBLAS's least, its default 28).
OPENBLAS_THREAD_TIMEOUT = 4


def usable_cores() -> int:
    """The cores this process may run on (its CPU affinity; ``os.cpu_count()`` where that is unknown)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def thread_budget(replicas: int | None = None, threads: int | None = None) -> int:
    """Threads for one process: ``threads`` (or ``AFT_THREADS``) when given, else the usable cores
    divided by ``replicas`` (or ``AFT_REPLICAS``, default 1), at least 1."""
    if threads is None and os.environ.get("AFT_THREADS"):
        threads = int(os.environ["AFT_THREADS"])
    if threads is not None:
        if threads < 1:
            raise ValueError(f"threads must be at least 1, got {threads}")
        return threads
    if replicas is None:
        replicas = int(os.environ.get("AFT_REPLICAS") or 1)
    return max(1, usable_cores() // max(1, replicas))


def limit_threads(replicas: int | None = None, threads: int | None = None) -> int:
    """Set the native thread pools' variables to :func:`thread_budget` (before numpy/torch load) and
    return it; variables the user set already are left alone."""
    n = thread_budget(replicas, threads)
    for name in THREAD_VARIABLES:
        os.environ.setdefault(name, str(n))
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    os.environ.setdefault("OPENBLAS_THREAD_TIMEOUT", str(OPENBLAS_THREAD_TIMEOUT))
    return n
