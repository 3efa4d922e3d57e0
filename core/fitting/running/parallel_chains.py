"""Several independent chains of one fit, in parallel processes (the posterior samples of
``--chains C``): chain c is the whole fit with seed ``seed + c``, so ``--chains 2`` equals two
single runs with seeds S and S + 1, and chain 0 is the fit itself.

The chains run in forked processes (as the experiments' ``--jobs``): the children inherit the
loaded model and photo; each returns its samples (plain parameter objects).
"""
from __future__ import annotations

from .run import run_fit

_FACTORY = None


def chain_seeds(seed: int, chains: int) -> list:
    """The seeds of ``chains`` chains of a fit seeded ``seed``."""
    return [int(seed) + c for c in range(int(chains))]


def _run(seed):
    return list(run_fit(_FACTORY(seed)).samples)


class ChainPool:
    """Start the chains with ``seeds`` at once (``make_setup(seed)`` → FitSetup); ``results()``
    waits for them: one list of Samples per seed, in order."""

    def __init__(self, make_setup, seeds, jobs: int):
        global _FACTORY
        self.seeds = list(seeds)
        self._pool = self._futures = None
        if not self.seeds:
            return
        # imported only when needed: in Debian's Blender 3.4 merely importing concurrent.futures'
        # process pool makes Blender crash at exit (addon_utils.disable_all)
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor
        _FACTORY = make_setup        # the forked children inherit it
        self._pool = ProcessPoolExecutor(max(1, min(jobs, len(self.seeds))), mp_context=mp.get_context("fork"))
        self._futures = [self._pool.submit(_run, s) for s in self.seeds]

    def results(self) -> list:
        if not self.seeds:
            return []
        try:
            return [f.result() for f in self._futures]
        finally:
            self._pool.shutdown()

    def cancel(self) -> None:
        if self._pool is not None:
            for f in self._futures:
                f.cancel()
            self._pool.shutdown(wait=False, cancel_futures=True)
            for p in list(getattr(self._pool, "_processes", {}).values()):
                p.terminate()
