"""Map evaluation: the compiled path equals the numpy path and a direct sum."""

import numpy as np

from ettcli.engine.ettmap import COMPILE_FROM, EttMap
from ettcli.algebra.polynomial import basis


def test_compiled_and_numpy_evaluation_agree():
    b = basis(3, 4)
    rng = np.random.default_rng(0)
    C = rng.normal(size=(2, b.n_terms))
    m = EttMap("event", 4, ["a", "b", "c"], ["p", "q"], np.zeros(3), C[:, 0], C)
    d = rng.normal(scale=0.1, size=(COMPILE_FROM + 123, 3))
    fast = m.evaluate(d)  # compiled
    slow = b.evaluate(C, d)  # numpy recurrence
    np.testing.assert_allclose(fast, slow, rtol=1e-13, atol=1e-14)
    direct = (C[None, :, :] * np.prod(d[:50, None, :] ** b.exponents[None], axis=2)[:, None, :]).sum(-1)
    np.testing.assert_allclose(slow[:50], direct, rtol=1e-13, atol=1e-14)
