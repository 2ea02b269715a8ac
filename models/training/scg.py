"""Scaled conjugate gradient (Moller 1993), the paper's optimiser for the noise network.

Full-batch, second-order information from a finite difference of gradients, a Levenberg-Marquardt
style scale instead of a line search. Written against a closure that returns the loss and the
gradient of a flat parameter vector, as in MATLAB's ``trainscg``.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

Closure = Callable[[torch.Tensor], tuple[float, torch.Tensor]]


def scg(fun: Closure, w: torch.Tensor, iterations: int, sigma0: float = 5e-5,
        lam: float = 5e-7) -> tuple[torch.Tensor, list[float]]:
    """Minimise ``fun`` from ``w`` (1-D, float64 advised); returns the weights and the loss history."""
    w = w.clone()
    loss, grad = fun(w)
    r = -grad
    p = r.clone()
    lam_bar = 0.0
    success = True
    history = [loss]
    n = w.numel()
    delta = 0.0
    for k in range(1, iterations + 1):
        p2 = float(p @ p)
        if p2 == 0.0:
            break
        if success:
            sigma = sigma0 / p2**0.5
            _, g_sigma = fun(w + sigma * p)
            s = (g_sigma - grad) / sigma
            delta = float(p @ s)
        delta += (lam - lam_bar) * p2
        if delta <= 0:
            lam_bar = 2.0 * (lam - delta / p2)
            delta = -delta + lam * p2
            lam = lam_bar
        mu = float(p @ r)
        alpha = mu / delta
        new_loss, new_grad = fun(w + alpha * p)
        comparison = 2.0 * delta * (loss - new_loss) / mu**2
        if comparison >= 0:
            w = w + alpha * p
            loss, grad = new_loss, new_grad
            r_new = -grad
            lam_bar = 0.0
            success = True
            if k % n == 0:
                p = r_new.clone()
            else:
                beta = (float(r_new @ r_new) - float(r_new @ r)) / mu
                p = r_new + beta * p
            r = r_new
            if comparison >= 0.75:
                lam = 0.25 * lam
        else:
            lam_bar = lam
            success = False
        if comparison < 0.25:
            lam = lam + delta * (1.0 - comparison) / p2
        history.append(loss)
        if float(r @ r) < 1e-20:
            break
    return w, history
