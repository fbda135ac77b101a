"""The benchmark's instruments: GG-CNN's transposed convs against PyTorch's definition (a scatter, in
numpy float64), its map sizes and FLOP count against the paper's 300 x 300 network, the jaxpr FLOP
counter on programs of known cost, and the reflex's pass sizes."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bench import ggcnn, roofline
from tectum.reflex import LANE_CELLS, lane_chunk, sheet_major


def _scatter_transpose(x, w, s, p, op):
    """PyTorch's ConvTranspose2d (no bias): ``out[s i - p + a] += x[i] w[a]``, NHWC / HWIO, float64."""
    x, w = np.asarray(x, np.float64), np.asarray(w, np.float64)
    n, h, wd, _ = x.shape
    k, c_out = w.shape[0], w.shape[3]
    full = np.zeros((n, (h - 1) * s + k + op, (wd - 1) * s + k + op, c_out))
    for i in range(h):
        for j in range(wd):
            full[:, i * s:i * s + k, j * s:j * s + k] += np.einsum("nc,abcd->nabd", x[:, i, j], w)
    side = (h - 1) * s - 2 * p + k + op
    return full[:, p:p + side, p:p + side]


@pytest.mark.parametrize("layer", [l for l in ggcnn.LAYERS if l[0] == "convT"], ids=lambda l: f"{l[2]}x{l[2]}/{l[3]}")
@pytest.mark.parametrize("form", ["phase", "dilated"])
def test_transposed_conv_is_pytorchs(layer, form):
    _, c_out, k, s, p, op = layer
    rng = np.random.default_rng(k * 10 + s)
    for h in (4, 7):
        x = rng.standard_normal((2, h, h, 3)).astype(np.float32)
        w = rng.standard_normal((k, k, 3, c_out)).astype(np.float32)
        want = _scatter_transpose(x, w, s, p, op)
        got = np.asarray(ggcnn._conv_transpose(jnp.asarray(x), jnp.asarray(w), s, p, op, form))
        assert got.shape == want.shape
        assert np.linalg.norm(got - want) / np.linalg.norm(want) < 1e-5


def test_published_shapes_and_flops():
    assert ggcnn.map_sizes(300) == [100, 50, 25, 50, 100, 301, 300]
    params = ggcnn.init(jax.random.PRNGKey(0))
    x = jax.random.uniform(jax.random.PRNGKey(1), (2, 100, 100))
    out = jax.jit(ggcnn.forward)(params, x)
    assert out.shape == (2, ggcnn.map_sizes(100)[-1], ggcnn.map_sizes(100)[-1], 4)
    assert bool(jnp.all(jnp.isfinite(out)))
    dilated = jax.jit(lambda p, v: ggcnn.forward(p, v, "dilated"))(params, x)
    assert np.linalg.norm(np.asarray(dilated - out)) / np.linalg.norm(np.asarray(out)) < 1e-5
    # ~1.06 GFLOP at 300 x 300; the phase form's padded 5x5/2 and 3x3/2 kernels add < 10%
    assert 1.0e9 < ggcnn.flops(300) < 1.1e9
    counted = roofline.jaxpr_flops(lambda v: ggcnn.forward(params, v), jnp.zeros((1, 300, 300)))["total"]
    assert ggcnn.flops(300) < counted < 1.1 * ggcnn.flops(300)
    with pytest.raises(ValueError):
        ggcnn.map_sizes(2)


def test_jaxpr_flops_counts_known_programs():
    x = jnp.ones((7, 5))
    y = jnp.ones((5, 3))

    def f(a, b):
        with jax.named_scope("mm"):
            m = a @ b  # 2 * 7 * 3 * 5
        with jax.named_scope("ew"):
            e = jnp.exp(a) * 2.0 + 1.0  # 3 * 35
        return m.sum() + e.max()  # 21 + 35 + 1

    c = roofline.jaxpr_flops(jax.jit(f), x, y)
    assert c["mm"] == 210 and c["ew"] == 105
    assert c["total"] == 210 + 105 + 21 + 35 + 1


def test_lane_passes_cover_the_batch_within_the_cell_budget():
    for side in (50, 100, 300, 400):
        for n in (1, 31, 33, 1000, 13422, 1048576):
            c = lane_chunk(n, (side, side), "gpu")
            assert 1 <= c and c * side * side <= LANE_CELLS
            if n > c:  # the fewest passes, split evenly: under one retina a pass of padding
                passes = -(-n // c)
                assert passes * c - n < passes
            assert lane_chunk(n, (side, side), "cpu") == (32 if side <= 100 else 1)
    assert sheet_major((101, 100), "cpu") and not sheet_major((100, 100), "cpu")
    assert not sheet_major((400, 400), "gpu")
