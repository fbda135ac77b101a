"""GG-CNN, the learned peer of ``bench.reflex``: the forward pass of the Generative Grasping CNN of
Morrison, Corke and Leitner, "Closing the Loop for Robotic Grasping: A Real-time, Generative Grasp
Synthesis Approach" (RSS 2018), in JAX with random weights.

The layer list is the paper's and its repository's (github.com/dougsm/ggcnn, ``models/ggcnn.py``,
"equivalent to the Keras model used in the RSS paper"), each layer followed by a ReLU except the heads:

  conv    9x9, stride 3, padding 3, 32 channels
  conv    5x5, stride 2, padding 2, 16 channels
  conv    3x3, stride 2, padding 1,  8 channels
  convT   3x3, stride 2, padding 1, output padding 1,  8 channels
  convT   5x5, stride 2, padding 2, output padding 1, 16 channels
  convT   9x9, stride 3, padding 3, output padding 1, 32 channels
  heads   four 2x2 convs, no padding, 1 channel each (grasp quality, cos 2 theta, sin 2 theta, width)

At the paper's 300 x 300 depth input the maps are 100, 50, 25, 50, 100, 301 and 300 a side. The four
heads run as one 2x2 conv with 4 output channels (the same arithmetic). A transposed conv is PyTorch's
(``out[s i - p + a] += x[i] w[a]``), computed in one of two forms that give the same numbers:

  ``"phase"`` (default): the sub-pixel form. Output phase ``(a, b)`` (``a, b < s``) is an ordinary
    stride-1 conv of the input with the kernel taps ``w[s m + a, s n + b]``; all ``s^2`` phases run as
    one conv with ``s^2 C_out`` output channels, then interleave (depth to space). No multiply by a
    dilation zero (the 9x9/3 layer does exactly its work; the 5x5/2 and 3x3/2 layers pad the kernel to
    6x6 and 4x4).
  ``"dilated"``: XLA's ``lhs_dilation`` conv (what ``jax.lax.conv_transpose`` lowers to), which a
    backend may run as a cuDNN backward-data conv; on this CPU it multiplies the zeros (4.7x slower on
    the 9x9/3 layer).

``bench.reflex`` times the forms each backend is given and reports the faster as the peer. Layout
NHWC / HWIO. Forward pass only: what a user pays per scene before any post-processing.

``flops(size)`` counts the multiply-adds a direct implementation must do (2 FLOP each; a transposed
conv counted over its input, never over the dilation's zeros, plus the biases and ReLUs); it is the
count the paper's "real-time" claim rests on and the one to compare with the reflex's.
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["LAYERS", "init", "forward", "flops", "map_sizes"]

# (kind, out channels, kernel, stride, padding, output padding)
LAYERS = (
    ("conv", 32, 9, 3, 3, 0),
    ("conv", 16, 5, 2, 2, 0),
    ("conv", 8, 3, 2, 1, 0),
    ("convT", 8, 3, 2, 1, 1),
    ("convT", 16, 5, 2, 2, 1),
    ("convT", 32, 9, 3, 3, 1),
)
HEADS = 4  # quality, cos 2 theta, sin 2 theta, width: each a 2x2 conv to 1 channel
HEAD_KERNEL = 2


def map_sizes(size: int) -> list[int]:
    """Side of every layer's output map for a ``size x size`` input (PyTorch's arithmetic)."""
    out, n = [], size
    for kind, _, k, s, p, op in LAYERS:
        n = (n + 2 * p - k) // s + 1 if kind == "conv" else (n - 1) * s - 2 * p + k + op
        if n < 1:
            raise ValueError(f"GG-CNN needs a larger input than {size} x {size}")
        out.append(n)
    out.append(n - HEAD_KERNEL + 1)
    return out


def init(key: jax.Array, in_channels: int = 1) -> list[tuple[jax.Array, jax.Array]]:
    """Random weights (Xavier-uniform, as the repository initialises them), ``[(w HWIO, bias)]``."""
    c_in = (in_channels,) + tuple(layer[1] for layer in LAYERS)
    shapes = [(k, k, ci, c) for (_, c, k, *_), ci in zip(LAYERS, c_in)]
    shapes.append((HEAD_KERNEL, HEAD_KERNEL, c_in[-1], HEADS))
    params = []
    for shape in shapes:
        key, kw, kb = jax.random.split(key, 3)
        fan_in, fan_out = shape[0] * shape[1] * shape[2], shape[0] * shape[1] * shape[3]
        lim = float(np.sqrt(6.0 / (fan_in + fan_out)))
        params.append((jax.random.uniform(kw, shape, jnp.float32, -lim, lim),
                       jax.random.uniform(kb, (shape[3],), jnp.float32, -0.1, 0.1)))
    return params


_DN = ("NHWC", "HWIO", "NHWC")


def _conv_transpose(x, w, s, p, op, form):
    k = w.shape[0]
    n_out = (x.shape[1] - 1) * s - 2 * p + k + op
    if form == "dilated":
        q = k - 1 - p
        return jax.lax.conv_general_dilated(x, w[::-1, ::-1], (1, 1), [(q, q + op), (q, q + op)],
                                            lhs_dilation=(s, s), dimension_numbers=_DN)
    taps = -(-k // s)  # kernel taps per phase and axis
    c_in, c_out = w.shape[2], w.shape[3]
    wp = jnp.pad(w, [(0, taps * s - k), (0, taps * s - k), (0, 0), (0, 0)])
    # phase (a, b): y[i, j] = sum_{m, n} x[i - m, j - n] w[s m + a, s n + b]: a correlation with the
    # flipped per-phase kernel; the s^2 phases stacked on the output channels.
    wq = wp.reshape(taps, s, taps, s, c_in, c_out)[::-1, :, ::-1].transpose(0, 2, 4, 1, 3, 5)
    y = jax.lax.conv_general_dilated(x, wq.reshape(taps, taps, c_in, s * s * c_out), (1, 1),
                                     [(taps - 1, taps - 1)] * 2, dimension_numbers=_DN)
    nb, h, wd = y.shape[:3]
    y = y.reshape(nb, h, wd, s, s, c_out).transpose(0, 1, 3, 2, 4, 5).reshape(nb, h * s, wd * s, c_out)
    y = jnp.pad(y, [(0, 0), (0, max(0, p + n_out - h * s)), (0, max(0, p + n_out - wd * s)), (0, 0)])
    return y[:, p:p + n_out, p:p + n_out]


def forward(params, depth: jax.Array, form: str = "phase") -> jax.Array:
    """The four output maps ``[N, h, w, 4]`` (quality, cos, sin, width) of ``depth [N, H, W]``;
    ``form`` picks the transposed convs' form (``"phase"`` or ``"dilated"``, the same numbers)."""
    if form not in ("phase", "dilated"):
        raise ValueError(f"form is 'phase' or 'dilated', got {form!r}")
    x = depth[..., None]
    for (kind, _, k, s, p, op), (w, b) in zip(LAYERS, params):
        if kind == "conv":
            x = jax.lax.conv_general_dilated(x, w, (s, s), [(p, p), (p, p)], dimension_numbers=_DN)
        else:
            x = _conv_transpose(x, w, s, p, op, form)
        x = jax.nn.relu(x + b)
    w, b = params[-1]
    return jax.lax.conv_general_dilated(x, w, (1, 1), [(0, 0), (0, 0)], dimension_numbers=_DN) + b


@functools.lru_cache(maxsize=None)
def flops(size: int) -> float:
    """FLOP of one ``size x size`` scene's forward pass, counted directly (see the module docstring):
    ``2 k^2 C_in C_out`` per output cell of a conv, per input cell of a transposed conv, plus a bias
    add and a ReLU per output element."""
    sides = map_sizes(size)
    total, n_in, c_in = 0.0, size, 1
    for (kind, c, k, *_), n_out in zip(LAYERS, sides):
        macs_cells = n_out ** 2 if kind == "conv" else n_in ** 2
        total += 2.0 * k * k * c_in * c * macs_cells + 2.0 * n_out ** 2 * c
        n_in, c_in = n_out, c
    total += 2.0 * HEAD_KERNEL ** 2 * c_in * HEADS * sides[-1] ** 2 + sides[-1] ** 2 * HEADS
    return total
