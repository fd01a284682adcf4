"""What the training benchmarks share: ett's two gradient engines and a reference beside a torch
twin of the same network, behind one ``value_and_grad``/``predict`` per method.

A subclass sets ``system``, ``idx`` (the network block in heyoka's parameter vector),
``engines`` (from :func:`build_engines`), ``ref`` (a tol-1e-15 :class:`ForwardSensitivity`) and
``field`` (the torch module), and provides the torch side:

* ``set_torch(theta)``: load heyoka's block ``theta`` into ``field``;
* ``solve(method, batch, rtol=None, atol=None)``: torch's ``Phi(t_{i+1}; x_i)`` of a mini-batch;
* ``torch_loss(method, batch, **tols)``: the mean loss of a mini-batch, as a torch scalar;
* ``torch_gradient()``: the gradient after ``backward``, in heyoka's layout.

Weights travel as heyoka's parameter block ``theta``; batches are ``(t0, x0, t1, x1)``.
"""

from __future__ import annotations

import time

import numpy as np

from ettcli.training.sensitivities import AdjointSensitivity, ForwardSensitivity

ENGINES = (("ett-forward", ForwardSensitivity), ("ett-adjoint", AdjointSensitivity))


def build_engines(system, idx, scale, tol, cache) -> tuple[dict, dict]:
    """ett's forward and adjoint engines, and the seconds each took to build (JIT)."""
    engines, build_s = {}, {}
    for name, cls in ENGINES:
        t = time.perf_counter()
        engines[name] = cls(system, idx, scale, tol, cache)
        build_s[name] = time.perf_counter() - t
    return engines, build_s


def rel(a: np.ndarray, b: np.ndarray) -> float:
    """``max |a - b| / max |b|``."""
    return float(np.abs(a - b).max() / np.abs(b).max())


class GradientProblem:
    def full_pars(self, theta: np.ndarray) -> np.ndarray:
        p = self.system.par_values.copy()
        p[self.idx] = theta
        return p

    def value_and_grad(self, method: str, theta: np.ndarray, batch, **tols) -> tuple[float, np.ndarray]:
        """Mean loss of a mini-batch and its gradient (heyoka's layout)."""
        t0, x0, t1, x1 = batch
        if method in self.engines:
            loss, grad = self.engines[method].value_and_grad(self.full_pars(theta), t0, x0, t1, x1)
            return loss / len(t0), grad / len(t0)
        self.set_torch(theta)
        self.field.zero_grad(set_to_none=True)
        loss = self.torch_loss(method, batch, **tols)
        loss.backward()
        return loss.item(), self.torch_gradient()

    def predict(self, method: str, theta: np.ndarray, batch, **tols) -> np.ndarray:
        t0, x0, t1, _ = batch
        if method == "reference":
            return self.ref.predict(self.full_pars(theta), t0, x0, t1)
        if method in self.engines:
            return self.engines[method].predict(self.full_pars(theta), t0, x0, t1)
        import torch

        self.set_torch(theta)
        with torch.no_grad():
            return self.solve(method, batch, **tols).numpy()

    def ref_loss(self, theta: np.ndarray, batch) -> float:
        t0, x0, t1, x1 = batch
        return self.ref.loss(self.full_pars(theta), t0, x0, t1, x1) / len(t0)

    def ref_grad(self, theta: np.ndarray, batch) -> np.ndarray:
        t0, x0, t1, x1 = batch
        return self.ref.value_and_grad(self.full_pars(theta), t0, x0, t1, x1)[1] / len(t0)
