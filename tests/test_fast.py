"""The fast paths against their references: the sparse detectors (readable and lane forms) against the
dense stacked convolution (``tectum.detectors.dense_tongue_and_bound``) and a direct numpy
convolution, for all eight orientations, on random retinas; the d/e-free lane read-out
(``tectum._lanes.orient_finger_room``) against ``concurrence`` and ``finger_room``; each lane stage
against its readable form; the reflex's lane layout against the per-sheet ``sheets``. Never a timing."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import tectum
from tectum import ReflexConfig
from tectum import _lanes
from tectum.concurrence import concurrence, finger_room
from tectum.detectors import dense_tongue_and_bound, kernels, tongue_and_bound
from tectum.select import select

from conftest import ANG_TOL as ANGLE_TOL, MAP_ATOL, MAP_RTOL, POS_TOL, sheets_one_by_one

CFG = ReflexConfig()


def _numpy_maps(retina, config):
    """Direct numpy cross-correlation of every kernel, in float64: ``[K, 4, H, W]``."""
    k = kernels(config).astype(np.float64)
    r = k.shape[-1] // 2
    h, w = retina.shape
    xp = np.pad(retina.astype(np.float64), r)
    out = np.zeros(k.shape[:2] + (h, w))
    for di in range(k.shape[-2]):
        for dj in range(k.shape[-1]):
            out += k[:, :, di, dj, None, None] * xp[None, None, di:di + h, dj:dj + w]
    g, area = config.inhibition, config.max_opening * config.finger_length
    return out[:, 0] / area * np.exp(-g * out[:, 1]), out[:, 2] / (area / 2) * np.exp(-g * out[:, 3])


def _close(x, y):
    np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=MAP_RTOL[np.float32], atol=MAP_ATOL[np.float32])


retinas = st.builds(
    lambda seed, density, size: (np.random.default_rng(seed).random((size, size)) < density)
    * np.random.default_rng(seed + 1).random((size, size)),
    st.integers(0, 2**31 - 1), st.floats(0.05, 0.9), st.sampled_from([24, 50]))


@settings(max_examples=8, deadline=None)
@given(retinas)
def test_fast_detectors_equal_dense_and_numpy_for_all_orientations(retina):
    retina = retina.astype(np.float32)
    a, b = tongue_and_bound(jnp.asarray(retina), CFG)
    a0, b0 = dense_tongue_and_bound(jnp.asarray(retina), CFG)
    al, bl = _lanes.orient_maps(jnp.asarray(retina), CFG)
    an, bn = _numpy_maps(retina, CFG)
    assert a.shape == b.shape == (CFG.n_orient,) + retina.shape
    for k in range(CFG.n_orient):
        _close(a[k], a0[k]), _close(b[k], b0[k]), _close(a[k], an[k]), _close(b[k], bn[k])
        _close(al[k], a0[k]), _close(bl[k], b0[k])


def test_fast_detectors_take_trailing_lanes():
    x = np.random.default_rng(0).random((50, 50, 3)).astype(np.float32)
    a, b = tongue_and_bound(jnp.asarray(x), CFG)
    for i in range(3):
        a0, b0 = dense_tongue_and_bound(jnp.asarray(x[..., i]), CFG)
        _close(a[..., i], a0), _close(b[..., i], b0)


@settings(max_examples=3, deadline=None)
@given(retinas)
def test_lane_finger_room_equals_concurrence(retina):
    a, b = tongue_and_bound(jnp.asarray(retina, jnp.float32), CFG)
    d, e, c = concurrence(a, b, CFG)
    c2, ol, orr = (np.stack(x) for x in _lanes.orient_finger_room(list(a), list(b), CFG))
    ol_ref, orr_ref = finger_room(d, e, CFG)
    o = np.asarray(tectum.concurrence.openings(CFG), np.float32)[:, None, None, None]
    d, e = np.asarray(d, np.float64), np.asarray(e, np.float64)
    ds, es = d.sum(0), e.sum(0)
    ok_l, ok_r = ds > 1e-6, es > 1e-6
    _close(c2, c)
    np.testing.assert_allclose(ol[ok_l], ((d * o).sum(0) / np.where(ok_l, ds, 1))[ok_l], rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(orr[ok_r], ((e * o).sum(0) / np.where(ok_r, es, 1))[ok_r], rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(ol[ok_l], np.asarray(ol_ref)[ok_l], rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(orr[ok_r], np.asarray(orr_ref)[ok_r], rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("region_orients", [3, 8])
def test_lane_select_equals_select(region_orients):
    cfg = CFG.replace(region_orients=region_orients)
    c = jnp.asarray(np.random.default_rng(4).random((CFG.n_orient, 30, 30)) ** 4, jnp.float32)
    want = select(c, cfg)
    got = _lanes.orient_select(list(c), cfg)
    for w, g in zip(want[:3], got[:3]):
        _close(np.stack(g), w)
    np.testing.assert_allclose(got[3], want[3], rtol=1e-5)


def _paper_and_random(n=6):
    from tectum import paper
    from tectum.hand import rect_polygon

    out = [paper.retina(name) for name in ("fig4", "fig5", "fig6")]
    rng = np.random.default_rng(3)
    for _ in range(n):
        half_w = rng.uniform(0.8, 2)
        poly = rect_polygon(rng.uniform(0, np.pi), rng.uniform(15, 35, 2), (-5, 5, -half_w, half_w))
        out.append(tectum.rasterise([poly], (50, 50)))
    return np.stack(out).astype(np.float32)


def test_reflex_lanes_equal_per_sheet_sheets():
    r = _paper_and_random()
    fast = tectum.reflex(r, CFG)
    ref = sheets_one_by_one(r, CFG).command  # the suite's one-retina sheets program
    assert np.array_equal(np.asarray(fast.valid), np.asarray(ref.valid))
    for f in ("x", "y", "width"):
        np.testing.assert_allclose(getattr(fast, f), getattr(ref, f), atol=POS_TOL)
    dt = np.angle(np.exp(1j * (np.asarray(fast.theta, np.float64) - np.asarray(ref.theta, np.float64))))
    assert np.abs(dt).max() < ANGLE_TOL
    np.testing.assert_allclose(fast.strength, ref.strength, rtol=1e-5, atol=1e-9)


def test_reflex_on_large_retinas_one_by_one_equals_per_sheet_sheets():
    """Retinas above ``SHEET_CELLS`` run one at a time with no lane axis on the CPU: the same commands
    as the per-sheet ``sheets``."""
    from tectum.reflex import sheet_major

    small = _paper_and_random(2)
    r = np.zeros((len(small), 110, 104), np.float32)
    r[:, 30:80, 40:90] = small  # the scenes inside a wider field of view
    assert sheet_major(r.shape[1:], "cpu")
    fast = tectum.reflex(r, CFG)
    ref = tectum.sheets(r, CFG).command
    assert np.asarray(ref.valid).any()
    assert np.array_equal(np.asarray(fast.valid), np.asarray(ref.valid))
    for f in ("x", "y", "width"):
        np.testing.assert_allclose(getattr(fast, f), getattr(ref, f), atol=POS_TOL)
    dt = np.angle(np.exp(1j * (np.asarray(fast.theta, np.float64) - np.asarray(ref.theta, np.float64))))
    assert np.abs(dt).max() < ANGLE_TOL


@settings(max_examples=3, deadline=None)
@given(st.integers(0, 2**31 - 1), st.integers(1, 2))
def test_written_out_gradients_are_the_transposes(seed, lanes):
    """``shifted_sum`` and ``box_sum`` carry their own gradients (their transposes as slices, for the
    compile time): each equals JAX's autodiff of the plain slice form, and meets the adjoint identity
    ``<f(x), g> = <x, f^T g>`` in float64 numpy, on the detectors' own taps and a random sparse stencil."""
    from tectum import _numerics
    from tectum.detectors import kernel_radius, tap_program

    rng = np.random.default_rng(seed)
    h, w = 13, 11
    taps = tap_program(CFG)[0]
    r = kernel_radius(CFG)
    stencils = [(taps[int(rng.integers(len(taps)))], r),
                (tuple((int(rng.integers(0, 5)), int(rng.integers(0, 5)), float(rng.normal())) for _ in range(7)), 2)]
    for tp, rad in stencils:
        xp = jnp.asarray(rng.normal(size=(h + 2 * rad, w + 2 * rad, lanes)), jnp.float32)
        g = jnp.asarray(rng.normal(size=(h, w, lanes)), jnp.float32)
        out, vjp = jax.vjp(lambda x: _numerics.shifted_sum(x, tp, (h, w)), xp)
        plain = jax.vjp(lambda x: _numerics._shifted_sum(x, tp, (h, w)), xp)[1](g)[0]
        np.testing.assert_allclose(vjp(g)[0], plain, rtol=1e-5, atol=1e-5)
        lhs = np.sum(np.asarray(out, np.float64) * np.asarray(g, np.float64))
        rhs = np.sum(np.asarray(xp, np.float64) * np.asarray(vjp(g)[0], np.float64))
        assert lhs == pytest.approx(rhs, rel=1e-4, abs=1e-3)
    x = jnp.asarray(rng.normal(size=(h, w, lanes)), jnp.float32)
    g = jnp.asarray(rng.normal(size=(h, w, lanes)), jnp.float32)
    for size in (1, 3, 5):
        mine = jax.vjp(lambda v: _numerics.box_sum(v, size), x)[1](g)[0]
        plain = jax.vjp(lambda v: _numerics._box_sum(v, size), x)[1](g)[0]
        np.testing.assert_allclose(mine, plain, rtol=1e-5, atol=1e-5)
