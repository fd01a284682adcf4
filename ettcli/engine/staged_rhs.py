"""The jets' right-hand side as two compiled functions, built on two threads at once.

LLVM's optimisation of the jets' compiled right-hand side is most of a cold expansion on a
large network (siren_lander3d at order 4: 2.3 s of a 2.7 s compilation), it runs on one core,
and heyoka's ``parjit`` does not spread one compiled function's optimisation over cores (the
same 2.7 s with it on or off, measured). Two compiled functions do compile at once on two
threads (heyoka releases the GIL while LLVM runs). So the right-hand side is cut in two where
its plain decomposition is narrowest (:func:`ettcli.engine.series_jets.staged_jet_ode`: on the
SIREN, between two hidden layers): the first stage computes the series the second needs (the
*interface*), the second the right-hand sides from the jets and the interface. Same
operations, same operands: the stages' outputs agree with the single function's to rounding
(the two compilations may order a sum's terms differently).

:class:`StagedRhs` is called like a heyoka ``cfunc`` (``rhs(inputs, pars=, outputs=, time=)``,
attributes ``nvars``, ``nparams``, ``is_time_dependent``) and pickles with its two functions
(the integrator cache stores it).
"""

from __future__ import annotations

import threading

import numpy as np

from ..workers import Workers

__all__ = ["StagedRhs", "compile_staged", "concurrently"]


class StagedRhs:
    """``rhs(y) = second(y, first(y))``: a heyoka ``cfunc`` in two stages.

    ``first`` maps the ``nvars`` inputs to the interface; ``second`` maps the inputs followed by
    the interface to the outputs. Parameters are the leading rows of ``pars`` for each stage
    (both stages use the jets' parameter indices).
    """

    def __init__(self, first, second, nvars: int):
        self.first, self.second = first, second
        self.nvars = int(nvars)
        self.n_interface = int(second.nvars) - self.nvars
        if int(first.nvars) != self.nvars or int(first.nouts) != self.n_interface:
            raise ValueError(f"the second stage's inputs must be the first stage's {self.nvars} inputs, then its "
                             f"{int(first.nouts)} outputs (got {int(second.nvars)} inputs)")
        self.nouts = int(second.nouts)
        self.nparams = max(int(first.nparams), int(second.nparams))
        self.is_time_dependent = bool(first.is_time_dependent or second.is_time_dependent)
        # read once: each evaluation is tens of microseconds, and these are attribute calls into heyoka
        self._np = (int(first.nparams), int(second.nparams))
        self._timed = (bool(first.is_time_dependent), bool(second.is_time_dependent))
        self._local = threading.local()

    def __getstate__(self):
        return {"first": self.first, "second": self.second, "nvars": self.nvars}

    def __setstate__(self, state):
        self.__init__(state["first"], state["second"], state["nvars"])

    def __call__(self, inputs, pars=None, outputs=None, time=None, batch_parallel=None):
        """Both stages on ``inputs``' columns; ``batch_parallel`` is passed to each stage's call
        (heyoka's: threaded over the columns or not, None for heyoka's choice)."""
        n = self.nvars
        shape = getattr(inputs, "shape", None)
        if shape is None or len(shape) != 2 or shape[0] != n:
            raise ValueError(f"inputs must have shape ({n}, columns) (got {np.shape(inputs)})")
        columns = shape[1]
        if pars is None:
            pars = np.zeros((0, columns))
        if pars.shape != (self.nparams, columns):
            raise ValueError(f"pars must have shape ({self.nparams}, {columns}) (got {pars.shape})")
        if time is None and self.is_time_dependent:
            raise ValueError("time values are needed: the right-hand side depends on time")
        # this thread's input array of the second stage: the inputs, then the interface
        buf = getattr(self._local, "buf", None)
        if buf is None or buf.shape[1] != columns:
            buf = self._local.buf = np.empty((n + self.n_interface, columns))
        buf[:n] = inputs
        (na, nb), (ta, tb) = self._np, self._timed
        kw = {} if batch_parallel is None else {"batch_parallel": bool(batch_parallel)}
        if ta:
            self.first(buf[:n], pars=pars[:na], outputs=buf[n:], time=time, **kw)
        else:
            self.first(buf[:n], pars=pars[:na], outputs=buf[n:], **kw)
        if outputs is None:
            outputs = np.empty((self.nouts, columns))
        if tb:
            self.second(buf, pars=pars[:nb], outputs=outputs, time=time, **kw)
        else:
            self.second(buf, pars=pars[:nb], outputs=outputs, **kw)
        return outputs


def concurrently(*jobs, parallel: bool = True) -> list:
    """Run the zero-argument callables ``jobs`` at once, the first on this thread and each other on
    its own (heyoka's builds release the GIL for most of their work, LLVM's); their results, in
    order. An exception in any is re-raised here after every thread has returned, a Ctrl-C first:
    the threads are :class:`~ettcli.workers.Workers`, waited for through Ctrl-C (a process that
    exits while a thread is inside heyoka aborts). ``parallel=False``: one after the other, here."""
    if not parallel:
        return [job() for job in jobs]
    results: list = [None] * len(jobs)
    errors: list = []

    def run(i: int) -> None:
        try:
            results[i] = jobs[i]()
        except BaseException as exc:  # re-raised below, in the calling thread
            errors.append(exc)

    pool = Workers(run, range(1, len(jobs)), threading.Event())
    pool.start()
    run(0)  # a Ctrl-C here is kept in errors, and the others are waited for
    pool.wait()
    if errors:
        raise next((e for e in errors if isinstance(e, KeyboardInterrupt)), errors[0])
    return results


def compile_staged(staged, compile_one, extra=(), parallel: bool = True) -> tuple[StagedRhs, list]:
    """Compile the two stages of ``staged`` (a :class:`~ettcli.engine.series_jets.StagedJetOde`)
    at once, each on its own thread, with ``compile_one(outputs, variables)`` (a heyoka ``cfunc``
    constructor); ``extra``: more builds (zero-argument callables) run alongside
    (:func:`concurrently`; ``parallel=False``: in turn). Returns the :class:`StagedRhs` and the
    extra builds' results. The stages, so the coefficients, do not depend on ``parallel``."""
    first, second, *rest = concurrently(lambda: compile_one(staged.first, staged.variables),
                                        lambda: compile_one(staged.second, staged.variables + staged.interface),
                                        *extra, parallel=parallel)
    return StagedRhs(first, second, len(staged.variables)), rest
