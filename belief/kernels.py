"""Likelihood kernels: P(action | beta_i, x_e) for a whole particle set, as fast as numpy allows.

The sigmoid gap model depends on the particles only through ``z_i = x_e / beta_i``
(``Delta = 1 - z``). ``SigmoidKernel`` evaluates it from the stored ``1 / beta_i``
in float32 with two exponentials and a handful of in-place products, written as one
rational function of ``X = exp(k (z + c_more - 1))`` and ``Q = 1 + exp(k_stop (1 - c_stop - z))``:

    s_more = 1 / (1 + X),   less = X / ((1 + r X)(1 + X)),   stop = 1 / Q,   r = exp(k (c_stop - c_more))
    P(more) ~ P Q,  P(less) ~ X Q,  P(stop) ~ P (1 + X),  all over  (P + X) Q + P (1 + X),  P = 1 + r X.

Both exponents are clamped to +-30 (float32 stays finite, no denormals). The clamp changes nothing
at float32 precision as long as ``c_stop <= c_more``, ``30 / k >= c_more - c_stop + 3 / k_stop`` and
``k_stop <= 10 k``:
when one score saturates, another is then of order one. Models outside that range (and models with a
noise floor below 1e-6) use ``ExactKernel``, the model's own float64 ``likelihood``. The test suite
checks the fast kernel against the model to 1e-5 relative on the whole range of gaps.
"""

from __future__ import annotations

import math

import numpy as np

from belief.observation import GOAL_EQUIVALENT, ObservationModel, SigmoidGapModel

_F = np.float32
_LIM = 30.0


class ExactKernel:
    """The model's own float64 likelihood on beta = 1 / inv_beta (any ObservationModel)."""

    def __init__(self, model: ObservationModel) -> None:
        self.model = model

    def __call__(self, action: str, inv_beta: np.ndarray, beta: np.ndarray, x_e: float) -> np.ndarray:
        return self.model.likelihood(action, beta, x_e)


class SigmoidKernel:
    """Float32 evaluation of ``SigmoidGapModel.likelihood`` with preallocated buffers (see module doc)."""

    def __init__(self, model: SigmoidGapModel, n: int) -> None:
        if not sigmoid_kernel_applies(model):
            raise ValueError(f"SigmoidKernel is not exact for {model}; use ExactKernel")
        self.model = model
        k, ks = model.slope, model.stop_slope
        self._r = _F(math.exp(k * (model.stop_offset - model.more_offset)))
        self._x_bias = _F(k * (model.more_offset - 1.0))
        self._q_bias = _F(ks * (1.0 - model.stop_offset))
        self._res_bias = _F(-ks * (1.0 - model.resume_offset))
        self._floor3, self._floor = _F(model.noise / 3.0), _F(model.noise)
        self._scale = _F(1.0 - model.noise)
        self._slope, self._stop_slope = float(k), float(ks)
        self._bias = np.array([[self._x_bias], [self._q_bias]], _F)
        self._coef = np.zeros((2, 1), _F)
        self._e = np.empty((2, n), _F)
        self._ex, self._eq = self._e[0], self._e[1]
        self._x, self._p, self._d = (np.empty(n, _F) for _ in range(3))

    def __call__(self, action: str, inv_beta: np.ndarray, beta: np.ndarray, x_e: float) -> np.ndarray:
        kind = GOAL_EQUIVALENT.get(action)
        if kind is None:
            return self.model.likelihood(action, beta, x_e)  # raises the model's one-line error
        if kind == "resume":  # noise + (1 - noise) / (1 + exp(k_stop z - k_stop (1 - c_resume)))
            x = self._x
            np.multiply(inv_beta, self._stop_slope * x_e, out=x)
            x += self._res_bias
            np.clip(x, -_LIM, _LIM, out=x)
            np.exp(x, out=x)
            x += 1.0
            np.divide(self._scale, x, out=x)
            x += self._floor
            return x
        # Both exponents in one (2, N) buffer: one multiply, add, clip and exp for X and Q - 1.
        e, p, d = self._e, self._p, self._d
        coef = self._coef
        coef[0, 0], coef[1, 0] = self._slope * x_e, -self._stop_slope * x_e
        np.multiply(inv_beta, coef, out=e)
        e += self._bias
        np.clip(e, -_LIM, _LIM, out=e)
        np.exp(e, out=e)
        x, q = self._ex, self._eq
        q += 1.0                             # Q
        np.multiply(x, self._r, out=p)
        p += 1.0                             # P = 1 + r X
        np.add(p, x, out=d)
        d *= q                               # (P + X) Q
        if kind == "more":
            q *= p                           # numerator P Q
        elif kind == "less":
            q *= x                           # numerator X Q
        x += 1.0
        x *= p                               # P (1 + X): the stop numerator
        d += x                               # denominator
        np.divide(x if kind == "stop" else q, d, out=d)
        d *= self._scale
        d += self._floor3
        return d


def sigmoid_kernel_applies(model: ObservationModel) -> bool:
    """True when ``SigmoidKernel`` is exact to float32 precision for this model (see module doc)."""
    if type(model) is not SigmoidGapModel:
        return False
    k, ks = model.slope, model.stop_slope
    return (k > 0 and 0 < ks <= 10.0 * k and model.noise >= 1e-6 and model.more_offset >= model.stop_offset
            and _LIM / k >= model.more_offset - model.stop_offset + 3.0 / ks)


def kernel_for(model: ObservationModel, n: int) -> ExactKernel | SigmoidKernel:
    """The fastest exact kernel for ``model`` over ``n`` particles."""
    return SigmoidKernel(model, n) if sigmoid_kernel_applies(model) else ExactKernel(model)
