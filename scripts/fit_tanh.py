"""Fit the coefficients of ``common/nets.py``'s rational tanh and print them with its errors.

Usage: python scripts/fit_tanh.py

``tanh(x) ~ x P(x^2) / Q(x^2)`` on ``[0, CLAMP]`` (odd, so the same on ``[-CLAMP, 0]``), with P of
degree 5 and Q of degree 3 in ``x^2`` and ``Q(0) = 1``: least squares of the linearised error
``x P - tanh(x) Q``, each point weighted by the last iteration's ``1 / Q`` (Sanathanan and
Koerner) and by its relative error so far (Lawson's iteration towards the least largest error),
on a dense grid in float64 of the variable ``(x / CLAMP)^2``; the iteration with the least
largest error is kept. Prints the coefficients in ``x^2`` (as ``nets.py`` holds them) and the
largest absolute error of the float64 fit and of the float32 evaluation.
"""

from __future__ import annotations

import numpy as np
import torch

from spreadlab.common.nets import TANH_CLAMP, rational_tanh

NUMERATOR, DENOMINATOR = 5, 3
ITERATIONS = 400


def fit(clamp: float) -> tuple[list[float], list[float], float]:
    """(P's and Q's coefficients in ``x^2``, lowest first; the fit's largest absolute error)."""
    x = np.sort(np.concatenate([np.linspace(0, clamp, 60001)[1:], np.geomspace(1e-8, 1e-2, 2000)]))
    t = np.tanh(x)
    u = (x / clamp) ** 2  # in [0, 1]: a better-conditioned basis than powers of x^2
    vp = np.stack([u**k for k in range(NUMERATOR + 1)], 1)
    vq = np.stack([u**k for k in range(DENOMINATOR + 1)], 1)
    weights, q_last = np.full_like(x, 1 / len(x)), np.ones_like(x)
    best: tuple[float, np.ndarray, np.ndarray] = (np.inf, vp[0], vq[0])
    for _ in range(ITERATIONS):
        a = np.concatenate([x[:, None] * vp, -t[:, None] * vq[:, 1:]], 1)
        scale = np.sqrt(weights) / q_last / t  # relative error
        sol = np.linalg.lstsq(a * scale[:, None], t * scale, rcond=None)[0]
        p, q = sol[: NUMERATOR + 1], np.concatenate([[1.0], sol[NUMERATOR + 1 :]])
        q_last = vq @ q
        error = np.abs(x * (vp @ p) / q_last - t)
        if error.max() < best[0]:
            best = (float(error.max()), p, q)
        weights = weights * (error / t + 1e-30)
        weights /= weights.sum()
    largest, p, q = best

    def in_x2(coefficients: np.ndarray) -> list[float]:  # from powers of u = (x / clamp)^2
        return [float(c) * clamp ** (-2 * k) for k, c in enumerate(coefficients)]

    return in_x2(p), in_x2(q), largest


def main() -> None:
    p, q, largest = fit(TANH_CLAMP)
    print(f"clamp {TANH_CLAMP}: float64 fit, largest absolute error {largest:.2e}")
    print("P (in x^2, lowest first):", p)
    print("Q (in x^2, lowest first):", q)
    x = torch.linspace(-20, 20, 4_000_001)
    exact = torch.tanh(x.double())
    largest = float((rational_tanh(x) - exact).abs().max())
    print(f"float32 rational_tanh, largest absolute error {largest:.2e}")


if __name__ == "__main__":
    main()
