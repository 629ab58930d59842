"""Worker pools: ending one whose work is done."""

from __future__ import annotations

from multiprocessing.pool import Pool


def close_pool(pool: Pool) -> None:
    """Let the workers of a pool whose work is done exit by themselves, and wait for them.

    A ``with Pool(...)`` block ends in ``terminate()``, which kills the idle workers while one of
    them may hold a lock of the pool's task queue.  With the ``spawn`` context that now and then
    left the lock's named semaphore to the resource tracker, which warned at exit about "leaked
    semaphore objects" (how often: docs/performance.md).  Called as the last statement of the
    block on success; after an error the block still terminates the pool.
    """
    pool.close()
    pool.join()
