"""A deterministic MLP actor evaluated by one compiled kernel: the same bits on every x86-64 CPU.

A trained policy is a small multilayer perceptron (dense layers with tanh or ReLU between
them). torch evaluates it in float32 with matrix kernels chosen by the CPU (AVX2, AVX-512,
the thread count), and the closed loop amplifies their last-bit differences over an episode.
:class:`MlpActor` evaluates the same network with :func:`mlp_kernel` instead:

- in float64, from the float32 weights (exact) and the observation rounded to float32 (what
  SB3's ``predict`` gives the network);
- each output as ``b_j + w_j0 x_0 + w_j1 x_1 + ...``, summed left to right in plain loops (no
  BLAS, no ``fastmath``, no threads; numba asks LLVM for neither contraction into fused
  multiply-adds nor reassociation);
- with its own tanh (:func:`tanh`), from IEEE +, -, *, / only: glibc picks its ``exp`` and
  ``tanh`` by the CPU's features (FMA and AVX2 variants), so libm's may differ in the last bit.

Each row of a batch is computed on its own, so an arm's action does not depend on which arms
share its call. The result differs from torch's float32 forward pass by about 1e-7
(``tests/test_mlp.py``); it is the same on any CPU and at any thread count
(``tests/test_reproducibility.py``, docs/reproducibility.md).

This module knows nothing of SB3 or torch: :mod:`dzarm.train.actor` reads a network's layers
out of an SB3 policy.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba.extending import register_jitable
from numpy.typing import ArrayLike, NDArray

from dzarm.envs.arrays import FloatArray
from dzarm.envs.compiled import kernel

ACTIVATIONS = ("identity", "tanh", "relu")
"""The activations a layer may apply after its affine map (their codes are their indices)."""
IDENTITY, TANH, RELU = 0, 1, 2

TANH_SATURATION = 20.0
"""|x| from which tanh(x) is +-1 in float64 (1 - tanh(19.1) is below half an ulp of 1)."""
_LN2_HI = 6.93147180369123816490e-01  # ln 2 split as in fdlibm: k * _LN2_HI is exact
_LN2_LO = 1.90821492927058770002e-10
_INV_LN2 = 1.44269504088896338700e00
_POW2 = np.array([2.0**k for k in range(64)])
"""2^k, exact: the scaling of expm1's range reduction (k <= 58 below the saturation)."""
_EXPM1_TERMS = 13
_INV_FACTORIAL = np.array([1.0 / float(np.prod(np.arange(1, n + 1))) for n in range(1, 14)])
"""1/n! for n = 1 ... 13: the Taylor series of expm1 on |r| <= ln(2)/2 (truncation < 2e-17)."""


@kernel()
def expm1_nonnegative(y):  # pragma: no cover
    """exp(y) - 1 for 0 <= y <= 2 * TANH_SATURATION, from +, -, *, / only.

    y = k ln 2 + r with |r| <= ln(2)/2 (Cody and Waite's two-part ln 2), expm1(r) by its Taylor
    series in Horner form, then 2^k (1 + expm1(r)) - 1 = 2^k expm1(r) + (2^k - 1).
    """
    k = int(y * _INV_LN2 + 0.5)  # round(y / ln 2): truncation is floor for y >= 0
    r = (y - k * _LN2_HI) - k * _LN2_LO
    p = _INV_FACTORIAL[_EXPM1_TERMS - 1]
    for n in range(_EXPM1_TERMS - 2, -1, -1):
        p = _INV_FACTORIAL[n] + r * p
    p = r * p
    scale = _POW2[k]
    return scale * p + (scale - 1.0)


@kernel()
def tanh(x):  # pragma: no cover
    """The hyperbolic tangent from IEEE +, -, *, / only: t / (t + 2), t = expm1(2|x|), signed.

    Within a few ulps of libm's; NaN stays NaN, |x| >= :data:`TANH_SATURATION` gives +-1.
    """
    if x != x or x == 0.0:
        return x  # NaN, and +-0 with its sign
    ax = abs(x)
    if ax >= TANH_SATURATION:
        return 1.0 if x > 0.0 else -1.0
    t = expm1_nonnegative(2.0 * ax)
    value = t / (t + 2.0)
    return value if x > 0.0 else -value


@kernel()
def mlp_kernel(x, rows, weights, layout, low, high, unscale, out):  # pragma: no cover
    """The actor's output for rows ``rows`` of ``x`` (N, n_in), into the same rows of ``out``.

    Layer l reads ``layout[l]`` = (n_in, n_out, weight offset, bias offset, activation code):
    its weights are ``weights[w : w + n_in * n_out]``, transposed (n_in, n_out) row-major, its
    biases ``weights[b : b + n_out]``. Output j of a layer is ``b_j + w_j0 a_0 + w_j1 a_1 +
    ...`` added in that order; the outputs advance side by side (independent sums, so the CPU
    may pipeline them or put them in SIMD lanes, each lane doing the same IEEE operations).
    The input is rounded to float32 first (as SB3's ``predict``). The last layer's output y
    becomes ``low + 0.5 (y + 1) (high - low)`` if ``unscale`` (SB3's ``unscale_action`` of a
    squashed actor), else y clipped to [low, high] (SB3's clip; NaN stays NaN). Rows not in
    ``rows`` are left as they are.
    """
    width = 0
    for layer in range(layout.shape[0]):
        width = max(width, layout[layer, 0], layout[layer, 1])
    a = np.empty(width)
    z = np.empty(width)
    for m in range(rows.shape[0]):
        i = rows[m]
        for c in range(layout[0, 0]):
            a[c] = np.float64(np.float32(x[i, c]))
        for layer in range(layout.shape[0]):
            affine(a, z, weights, layout[layer])
            activate(z, a, layout[layer, 1], layout[layer, 4])
        for j in range(out.shape[1]):
            out[i, j] = output(a[j], low[j], high[j], unscale)


@register_jitable
def affine(a, z, weights, layer):  # pragma: no cover
    """``z = b + W a`` of one layer (``layer`` = its row of the layout), summed left to right."""
    n_in, n_out, w, b = layer[0], layer[1], layer[2], layer[3]
    for j in range(n_out):
        z[j] = weights[b + j]
    for c in range(n_in):
        ac = a[c]
        row = w + c * n_out
        for j in range(n_out):
            z[j] += weights[row + j] * ac


@register_jitable
def activate(z, a, n_out, act):  # pragma: no cover
    """``a[:n_out] = activation(z[:n_out])`` for the activation code ``act``."""
    if act == TANH:
        for j in range(n_out):
            a[j] = tanh(z[j])
    elif act == RELU:
        for j in range(n_out):
            a[j] = 0.0 if z[j] < 0.0 else z[j]
    else:
        for j in range(n_out):
            a[j] = z[j]


@register_jitable
def output(y, low, high, unscale):  # pragma: no cover
    """SB3's ``unscale_action`` of a squashed output (``unscale``), else its clip (NaN stays)."""
    if unscale:
        return low + 0.5 * (y + 1.0) * (high - low)
    if y < low:
        return low
    if y > high:
        return high
    return y


@dataclass(frozen=True)
class Dense:
    """One layer: ``activation(weight @ x + bias)``.

    Attributes:
        weight: (n_out, n_in).
        bias: (n_out,).
        activation: One of :data:`ACTIVATIONS`.
    """

    weight: FloatArray
    bias: FloatArray
    activation: str = "identity"


class MlpActor:
    """A deterministic MLP actor: dense layers, then a clip or an unscale to the action box.

    Args:
        layers: The dense layers, input first.
        low: The action space's lower bounds, (n_out,).
        high: Its upper bounds, (n_out,).
        unscale: Map the last layer's output (tanh-squashed, in [-1, 1]) onto [low, high] as
            SB3's ``unscale_action``; False clips it to [low, high] as SB3's ``predict`` does
            for an unsquashed Gaussian policy.

    Raises:
        ValueError: For layers whose shapes do not chain, an unknown activation, or bounds
            that are not finite with low <= high. Non-finite weights are taken: they give
            non-finite actions, as in torch, which the controllers refuse.
    """

    def __init__(
        self, layers: Sequence[Dense], low: ArrayLike, high: ArrayLike, unscale: bool
    ) -> None:
        if not layers:
            raise ValueError("an MLP actor needs at least one layer")
        blocks, rows = [], []
        offset, n_in = 0, np.asarray(layers[0].weight).shape[-1]
        for k, layer in enumerate(layers):
            weight = np.asarray(layer.weight, dtype=np.float64)
            bias = np.asarray(layer.bias, dtype=np.float64)
            if weight.ndim != 2 or weight.shape[1] != n_in or bias.shape != weight.shape[:1]:
                raise ValueError(
                    f"layer {k}: weight {weight.shape} and bias {bias.shape} do not take "
                    f"{n_in} inputs to (n_out,) outputs"
                )
            if layer.activation not in ACTIVATIONS:
                raise ValueError(
                    f"layer {k}: unknown activation {layer.activation!r}; "
                    f"valid: {', '.join(ACTIVATIONS)}"
                )
            n_out = weight.shape[0]
            rows.append(
                (n_in, n_out, offset, offset + weight.size, ACTIVATIONS.index(layer.activation))
            )
            blocks += [weight.T.ravel(), bias]  # transposed: (n_in, n_out)
            offset += weight.size + n_out
            n_in = n_out
        self.weights = np.concatenate(blocks)
        self.layout = np.array(rows, dtype=np.int64)
        self.low = np.array(low, dtype=np.float64).reshape(-1)
        self.high = np.array(high, dtype=np.float64).reshape(-1)
        if self.low.shape != (n_in,) or self.high.shape != (n_in,):
            raise ValueError(
                f"the action bounds must have {n_in} entries (the last layer's "
                f"outputs), got {self.low.shape} and {self.high.shape}"
            )
        if not (
            np.isfinite(self.low).all()
            and np.isfinite(self.high).all()
            and (self.low <= self.high).all()
        ):
            raise ValueError(
                f"the action bounds must be finite with low <= high, got {self.low} and {self.high}"
            )
        self.unscale = bool(unscale)

    @property
    def in_dim(self) -> int:
        """Inputs of the first layer."""
        return int(self.layout[0, 0])

    @property
    def out_dim(self) -> int:
        """Outputs of the last layer (the action's size)."""
        return int(self.layout[-1, 1])

    def predict(
        self,
        observation: ArrayLike,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[FloatArray, Any]:
        """SB3-style ``(actions, state)`` of a (d,) or (N, d) observation (always deterministic)."""
        x = np.asarray(observation, dtype=np.float64)
        actions = self.act(x.reshape(1, -1) if x.ndim == 1 else x)
        return (actions[0] if x.ndim == 1 else actions), state

    def act(self, x: ArrayLike, rows: NDArray[np.int64] | None = None) -> FloatArray:
        """The actions (N, out_dim) of observations ``x`` (N, in_dim); zeros outside ``rows``.

        ``rows`` are the row indices to compute (all by default).
        """
        x = np.ascontiguousarray(x, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != self.in_dim:
            raise ValueError(f"the actor takes (N, {self.in_dim}) observations, got {x.shape}")
        picked = (
            np.arange(len(x), dtype=np.int64)
            if rows is None
            else np.ascontiguousarray(rows, dtype=np.int64)
        )
        if len(picked) and not (0 <= picked.min() and picked.max() < len(x)):
            raise ValueError(f"rows must index the {len(x)} observations")
        out = np.zeros((len(x), self.out_dim))
        mlp_kernel(x, picked, self.weights, self.layout, self.low, self.high, self.unscale, out)
        return out
