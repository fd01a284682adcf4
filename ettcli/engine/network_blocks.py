"""The jets' right-hand side with each network's layers as matrix products.

In the series formulation (:mod:`ettcli.engine.series_jets`) a dense layer ``W z + b`` acts on
every Taylor coefficient of ``z`` alike: ``[W z + b]_j = W z_j + [j = 0] b``. Compiled through
its expressions, each of the layer's ``out x in`` products is an operation of the compiled
right-hand side, and the networks are most of it: on siren_lander3d (a 7-32-32-32-4 SIREN) the
jets' right-hand side is ~3,000 entries of heyoka's decomposition of which the dynamics are a few
dozen, and LLVM's optimisation of it is most of a cold expansion (1-2.5 s). Here each network
is evaluated layer by layer instead:

* the inputs' series are rows of the jets' state (the network's inputs must be state
  variables), scaled and shifted as the case's ``input_bounds`` say;
* each layer is one matrix product over all coefficients and columns (``numpy.matmul``:
  BLAS), the bias added to coefficient 0;
* each hidden activation is the series recurrence of :mod:`~ettcli.engine.series_jets`
  (``sin``, ``tanh``, ``sigmoid``) as a small compiled function of the ``k + 1`` coefficients,
  evaluated on every (neuron, column) pair at once;
* the outputs' series go, with the jets, into a compiled function of the rest of the
  right-hand side: the dynamics with one variable per network output (the *post* stage).

The compiled code is then the activations' recurrences and the dynamics: tens of
milliseconds to compile, whatever the network's size, and the weights are read from the
runtime parameters at each call (a new network of the same shapes reuses the build). The
operations are the compiled right-hand side's, in another order of summation: the two agree
to rounding (``tests/test_network_blocks.py``).

Which systems: :func:`blocked_system` says. Every network the right-hand side uses must enter it
through its outputs only (a neural Hamiltonian's gradient does not: its weights appear
outside the outputs), take state variables as inputs, and have an activation with a recurrence
here; otherwise the compiled right-hand side is used. The choice is a function of the structure
alone (it is part of the integrator cache's key).

Bits: ``numpy.matmul``'s result for a column can depend on how many columns the call has (the
BLAS kernels block the columns), not on the thread count; every evaluation of a column set has
the same columns, so a run's coefficients are reproducible and independent of
``settings.engine.threads`` (``tests/test_network_blocks.py``).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

__all__ = ["ACTIVATIONS", "BlockedSystem", "BlockedJetOde", "BlockedJetRhs", "blocked_system", "blocked_jet_ode",
           "compile_blocked", "may_block"]

#: Hidden-layer activations with a series recurrence here (``linear`` needs none).
ACTIVATIONS = ("sin", "tanh", "sigmoid", "linear")
#: The post stage is compiled in heyoka's compact mode above this many entries of the plain
#: decomposition (the dynamics without the networks), else as straight-line code: a few dozen
#: entries (siren_lander3d's dynamics: 53 with the outputs' variables) compile 3x faster that
#: way (order 8: 0.13 s against 0.39 s) and evaluate as fast (16 columns: 6.5 against 7.0 us),
#: while straight-line code grows with the expressions (a mascon field's thousands of terms).
POST_COMPACT_FROM = 300
#: The placeholder variables of the networks' outputs in the post stage: ``ett_net{b}_{i}``.
PLACEHOLDER = "ett_net"


@dataclass
class BlockedSystem:
    """A system's right-hand side with its networks' outputs as variables.

    ``rhs``: the right-hand sides with ``placeholders[l]`` in place of the ``l``-th network
    output (the blocks' outputs in order); ``blocks``: the :class:`~ettcli.model.system.NetworkBlock`
    of each network, ``input_rows``: the state index of each of its inputs.
    """

    rhs: list
    placeholders: list
    blocks: list
    input_rows: list[list[int]]


def _par_indices(expr) -> set[int]:
    import heyoka as hy

    out = set()
    for p in hy.get_params(expr):
        s = str(p)
        if not (s.startswith("p") and s[1:].isdigit()):
            raise ValueError(f"unexpected parameter {s!r}")
        out.add(int(s[1:]))
    return out


def blocked_system(system) -> BlockedSystem | None:
    """The right-hand side of ``system`` with its networks as blocks, or None when a network in
    it cannot be one (see the module docstring) or there is none."""
    import heyoka as hy

    blocks = [b for b in getattr(system, "networks", []) or []]
    if not blocks:
        return None
    used = set().union(*(_par_indices(f) for f in system.rhs))
    blocks = [b for b in blocks if used & set(range(b.par_offset, b.par_offset + b.n_parameters))]
    if not blocks:
        return None
    names = [str(v) for v in system.state_vars]
    rows = [_input_rows(b, names) for b in blocks]
    if None in rows or any(n.startswith(PLACEHOLDER) for n in names):
        return None
    subs, placeholders = {}, []
    for bi, b in enumerate(blocks):
        for i, e in enumerate(b.outputs):
            v = hy.expression(f"{PLACEHOLDER}{bi}_{i}")
            subs[e] = v
            placeholders.append(v)
    rhs = [hy.subs(f, subs) for f in system.rhs]
    # the weights must enter through the outputs alone
    left = set().union(*(_par_indices(f) for f in rhs))
    for b in blocks:
        if left & set(range(b.par_offset, b.par_offset + b.n_parameters)):
            return None
    return BlockedSystem(rhs=rhs, placeholders=placeholders, blocks=blocks, input_rows=rows)


def _input_rows(block, names: list[str]) -> list[int] | None:
    """The state index of each of ``block``'s inputs, or None where it cannot be a block (an
    input that is not a state, an activation without a recurrence here, inconsistent shapes)."""
    if block.activation not in ACTIVATIONS or len(block.shapes) < 1:
        return None
    rows = [names.index(str(e)) if str(e) in names else -1 for e in block.inputs]
    if -1 in rows or len(rows) != block.shapes[0][1] or len(block.outputs) != block.shapes[-1][0]:
        return None
    return rows


def may_block(system) -> bool:
    """Whether :func:`blocked_system` may find blocks in ``system``, from its networks' shapes,
    activations and inputs alone (cheap: for the integrator cache's key; the build decides)."""
    names = [str(v) for v in system.state_vars]
    blocks = getattr(system, "networks", None) or []
    return bool(blocks) and all(_input_rows(b, names) is not None for b in blocks)


class _Pseudo:
    """What :func:`~ettcli.engine.series_jets._lift` reads of a system: the states and the
    outputs' variables as states (their right-hand sides zero)."""

    def __init__(self, state_vars):
        self.state_vars = list(state_vars)
        self.n_states = len(self.state_vars)


def _activation_kernel(name: str, k: int, batch_size: int):
    """The compiled series recurrence of ``name``: ``k + 1`` inputs (the coefficients of ``z``),
    ``k + 1`` outputs (those of ``act(z)``); None for ``linear``."""
    import heyoka as hy

    from .series_jets import _Lifter, _Series

    if name == "linear":
        return None
    z = hy.make_vars(*[f"z{j}" for j in range(k + 1)])
    z = z if isinstance(z, list) else [z]
    L = _Lifter(k)
    a = _Series(list(z))
    out = {"sin": lambda: L.sincos(0, a)[0], "tanh": lambda: L.tanh(a), "sigmoid": lambda: L.sigmoid(a)}[name]()
    fns = [hy.expression(0.0) if c is None else c for c in out.c]
    return hy.cfunc(fns, z, batch_size=batch_size)


@dataclass
class _Net:
    rows: np.ndarray  # state index of each input
    scale: np.ndarray | None
    shift: np.ndarray | None
    shapes: list
    activation: str
    par_offset: int
    out_start: int  # its first output's index among the placeholders

    @property
    def n_parameters(self) -> int:
        return sum(o * i + o for o, i in self.shapes)


class BlockedJetRhs:
    """The jets' right-hand side with its networks as matrix products: called like a heyoka
    ``cfunc`` (``rhs(inputs, pars=, outputs=, batch_parallel=)``, attributes ``nvars``, ``nouts``,
    ``nparams``, ``is_time_dependent``), and pickled with its compiled functions.

    ``post``: the compiled rest of the right-hand side, a function of the jets (``n (k + 1)``
    rows, order-major as in :func:`~ettcli.engine.series_jets.taylor_jet_ode`) followed by the
    networks' output series (``n_u (k + 1)`` rows, order-major); ``kernels``: activation name ->
    compiled recurrence.
    """

    def __init__(self, post, kernels: dict, nets: list[_Net], n: int, k: int, n_u: int, nparams: int):
        self.post, self.kernels, self.nets = post, dict(kernels), list(nets)
        self.n, self.k, self.n_u = int(n), int(k), int(n_u)
        self.nvars = self.nouts = self.n * (self.k + 1)
        if int(post.nvars) != self.nvars + self.n_u * (self.k + 1) or int(post.nouts) != self.nouts:
            raise ValueError(f"the post stage must map {self.nvars} + {self.n_u * (self.k + 1)} inputs to "
                             f"{self.nouts} outputs (got {int(post.nvars)} -> {int(post.nouts)})")
        self.nparams = max(int(nparams), int(post.nparams))
        self.is_time_dependent = bool(post.is_time_dependent)
        if self.is_time_dependent:
            raise ValueError("a time-dependent right-hand side is not evaluated in blocks")
        self._np_post = int(post.nparams)
        self._local = threading.local()
        self._weights: tuple | None = None  # (the weights' bytes, layers) of the last call
        self._lo = min(net.par_offset for net in self.nets)
        self._hi = max(net.par_offset + net.n_parameters for net in self.nets)

    def __getstate__(self):
        return {"post": self.post, "kernels": self.kernels, "nets": self.nets, "n": self.n, "k": self.k,
                "n_u": self.n_u, "nparams": self.nparams}

    def __setstate__(self, state):
        self.__init__(state["post"], state["kernels"], state["nets"], state["n"], state["k"], state["n_u"],
                      state["nparams"])

    def _buffers(self, columns: int) -> tuple:
        """This thread's arrays for ``columns`` columns: the post stage's inputs (the jets, then the
        networks' output series) and two work arrays of the widest hidden layer. Reused by every
        call: fresh arrays of megabytes per layer and call cost page faults that doubled an
        evaluation at 1,716 columns (m = 8, k = 6 on siren_lander3d: 11 ms, ~5 ms of it
        first touches of new memory)."""
        local = self._local
        if getattr(local, "columns", None) != columns:
            k = self.k
            width = max([o for net in self.nets for o, _ in net.shapes[:-1]] or [1])
            local.buf = np.empty((self.nvars + self.n_u * (k + 1), columns))
            local.work = (np.empty((k + 1) * width * columns), np.empty((k + 1) * width * columns))
            local.columns = columns
        return local.buf, local.work

    def _layers(self, pars: np.ndarray) -> list:
        """Each network's ``[(W, b), ...]`` from the parameters' first column (the weights are the
        same in every column: no expansion variable is a weight), kept while they are unchanged.
        The first layer is folded with the inputs' scaling and their rows: it acts on all ``n``
        states' series (``W_1 (s x_rows + c) = W_1' x + W_1 c``; ``W_1 c`` enters coefficient 0)."""
        col = pars[self._lo: self._hi, 0].tobytes()
        cached = self._weights
        if cached is not None and cached[0] == col:
            return cached[1]
        out = []
        for net in self.nets:
            p = np.array(pars[net.par_offset: net.par_offset + net.n_parameters, 0])
            pos, ws = 0, []
            for o, i in net.shapes:
                ws.append(p[pos: pos + o * i].reshape(o, i))
                pos += o * i
            bs = []
            for o, _ in net.shapes:
                bs.append(p[pos: pos + o].reshape(o, 1))
                pos += o
            W1, b1 = ws[0], bs[0]
            if net.scale is not None:
                b1 = b1 + (W1 @ net.shift).reshape(-1, 1)
                W1 = W1 * net.scale[None, :]
            Wf = np.zeros((W1.shape[0], self.n))
            for i, r in enumerate(net.rows):
                Wf[:, r] += W1[:, i]
            ws[0], bs[0] = Wf, b1
            out.append(list(zip(ws, bs)))
        self._weights = (col, out)
        return out

    def __call__(self, inputs, pars=None, outputs=None, time=None, batch_parallel=None):
        n, k, N = self.n, self.k, self.nvars
        shape = getattr(inputs, "shape", None)
        if shape is None or len(shape) != 2 or shape[0] != N:
            raise ValueError(f"inputs must have shape ({N}, columns) (got {np.shape(inputs)})")
        columns = shape[1]
        if pars is None or pars.shape != (self.nparams, columns):
            raise ValueError(f"pars must have shape ({self.nparams}, {columns}) (got "
                             f"{None if pars is None else pars.shape})")
        buf, work = self._buffers(columns)
        buf[:N] = inputs
        X = buf[:N].reshape(k + 1, n, columns)
        U = buf[N:].reshape(k + 1, self.n_u, columns)
        kw = {} if batch_parallel is None else {"batch_parallel": bool(batch_parallel)}
        for net, layers in zip(self.nets, self._layers(pars)):
            Z = X
            last = len(layers) - 1
            for li, (W, b) in enumerate(layers):
                o = W.shape[0]
                if li == last:
                    H = U[:, net.out_start: net.out_start + o, :]
                    np.matmul(W, Z, out=H)
                    H[0] += b
                    break
                # the hidden layers ping-pong between two work arrays (no allocation per call)
                H = work[0][: (k + 1) * o * columns].reshape(k + 1, o, columns)
                np.matmul(W, Z, out=H)
                H[0] += b
                if net.activation == "linear":
                    Z = work[1][: H.size].reshape(H.shape)
                    Z[...] = H
                else:
                    Z = work[1][: H.size].reshape(H.shape)
                    self.kernels[net.activation](H.reshape(k + 1, -1), outputs=Z.reshape(k + 1, -1), **kw)
        if outputs is None:
            outputs = np.empty((self.nouts, columns))
        self.post(buf, pars=pars[: self._np_post], outputs=outputs, **kw)
        return outputs


@dataclass
class BlockedJetOde:
    """The post stage's equations: ``equations[r] = (jet variable, right-hand side)`` in the jets'
    order, functions of ``variables`` (the jets', then the networks' output series)."""

    equations: list
    variables: list
    #: entries of heyoka's decomposition of the plain right-hand side without the networks
    plain_entries: int = 0


def blocked_jet_ode(system, blocked: BlockedSystem, order: int, par_series: dict[int, int],
                    kwargs: dict) -> BlockedJetOde:
    """The series formulation of ``blocked``'s right-hand side (``par_series`` as in
    :func:`~ettcli.engine.series_jets.taylor_jet_ode`), the networks' outputs as variables.
    Raises :class:`~ettcli.engine.series_jets.Unsupported` where it uses an operation the
    series formulation does not implement."""
    import heyoka as hy

    from .series_jets import _lift, decomposition

    n, k = system.n_states, order
    states = list(system.state_vars) + list(blocked.placeholders)
    zero = hy.expression(0.0)
    dec = decomposition(system, kwargs, ode=list(zip(states, list(blocked.rhs) + [zero] * len(blocked.placeholders))))
    ode, _, _ = _lift(_Pseudo(states), dec, k, par_series)
    n_all = len(states)
    # ode is order-major over all n_all variables: the jets' rows are i < n of each order
    jets = [ode[j * n_all + i] for j in range(k + 1) for i in range(n)]
    u_vars = [ode[j * n_all + n + u][0] for j in range(k + 1) for u in range(len(blocked.placeholders))]
    return BlockedJetOde(equations=jets, variables=[x for x, _ in jets] + u_vars, plain_entries=len(dec))


def compile_blocked(system, blocked: BlockedSystem, ode: BlockedJetOde, order: int, batch_size: int,
                    nparams: int) -> BlockedJetRhs:
    """Compile :class:`BlockedJetRhs` from :func:`blocked_jet_ode`'s ``ode`` (``nparams``: the
    jets' parameter count)."""
    import heyoka as hy

    n, k = system.n_states, order
    compact = ode.plain_entries > POST_COMPACT_FROM
    post = hy.cfunc([f for _, f in ode.equations], ode.variables, compact_mode=compact, batch_size=batch_size)
    kernels = {}
    for b in blocked.blocks:
        if b.activation != "linear" and b.activation not in kernels:
            kernels[b.activation] = _activation_kernel(b.activation, k, batch_size)
    nets, start = [], 0
    for b, rows in zip(blocked.blocks, blocked.input_rows):
        nets.append(_Net(rows=np.asarray(rows, dtype=np.intp),
                         scale=None if b.scale is None else np.asarray(b.scale, dtype=np.float64),
                         shift=None if b.shift is None else np.asarray(b.shift, dtype=np.float64),
                         shapes=[tuple(map(int, s)) for s in b.shapes], activation=b.activation,
                         par_offset=int(b.par_offset), out_start=start))
        start += len(b.outputs)
    return BlockedJetRhs(post, kernels, nets, n, k, len(blocked.placeholders), nparams)
