"""The camera's sensor models (``tectum.sim.sensors``, re-exported by ``tectum.sim.scenes``): each
model's invariants, seeding, batching and bad input."""
import numpy as np
import pytest

from tectum.sim import scenes, sensors

SHAPE = (50, 50)


def _scene(seed=0, family="bar"):
    return scenes.generate(family, 1, seed=seed)[0].retina


def _rng(seed=0):
    return np.random.default_rng(seed)


def test_reexported_from_scenes():
    assert scenes.perturb is sensors.perturb and scenes.LEVELS is sensors.LEVELS


def test_all_levels_zero_is_the_clean_retina():
    r = _scene()
    out = scenes.perturb(r, _rng())
    assert out.dtype == np.float32 and out.shape == r.shape
    np.testing.assert_allclose(out, r, atol=1e-7)


@pytest.mark.parametrize("model", sensors.MODELS)
def test_seeded_in_range_and_each_retina_its_own_draw(model):
    r = np.stack([_scene(1)] * 2)
    level = {model: max(sensors.LEVELS[model])}
    a, b = scenes.perturb(r, _rng(5), **level), scenes.perturb(r, _rng(5), **level)
    np.testing.assert_array_equal(a, b)
    assert a.min() >= 0 and a.max() <= 1 and a.shape == r.shape
    if model != "blur" and model != "table":  # the random models draw per retina
        assert not np.array_equal(a[0], a[1])


def test_noise_has_its_standard_deviation():
    grey = np.zeros((4,) + SHAPE)
    out = scenes.perturb(grey, _rng(), table=0.5, noise=0.1) - 0.5
    assert abs(out.mean()) < 0.005 and abs(out.std() - 0.1) < 0.005


def test_table_mixes_with_the_objects_cover():
    r = _scene(2)
    np.testing.assert_allclose(scenes.perturb(r, _rng(), table=0.3), 0.3 + 0.7 * r, atol=1e-6)
    np.testing.assert_allclose(scenes.perturb(r, _rng(), table=0.3, contrast=0.6), 0.6 * r + 0.3 * (1 - r), atol=1e-6)


def test_gradient_is_a_plane_from_zero_to_its_level():
    out = scenes.perturb(np.zeros(SHAPE), _rng(3), gradient=0.3).astype(np.float64)
    assert out.min() == pytest.approx(0.0, abs=1e-6) and out.max() == pytest.approx(0.3, abs=1e-6)
    yy, xx = np.mgrid[0:50, 0:50]
    design = np.stack([np.ones(2500), xx.ravel(), yy.ravel()], 1)
    resid = out.ravel() - design @ np.linalg.lstsq(design, out.ravel(), rcond=None)[0]
    assert np.abs(resid).max() < 1e-5


def test_blur_keeps_the_darkness_and_spreads_it():
    r = _scene(4)  # objects lie MARGIN from the edges: no darkness leaves the retina
    out = scenes.perturb(r, _rng(), blur=1.0)
    assert out.sum() == pytest.approx(r.sum(), rel=1e-4)
    assert out.max() < r.max() and (out > 1e-3).sum() > (r > 1e-3).sum()
    centroid = lambda x: np.array([(x * g).sum() / x.sum() for g in np.mgrid[0:50, 0:50]])
    np.testing.assert_allclose(centroid(out), centroid(r), atol=1e-3)


def test_shadow_darkens_only_the_table_beside_the_object():
    r = _scene(5)
    out = scenes.perturb(r, _rng(6), shadow=0.3).astype(np.float64)
    extra = out - r
    assert extra.min() >= -1e-6 and extra.max() <= 0.3 + 1e-6  # darker, by at most the shadow
    np.testing.assert_allclose(out[r == 1.0], 1.0)  # a black object stays black
    # there is a shadow, and it lies beside the object: within shadow_length (2), a bilinear square
    # and the soft edge's reach (2 squares) of it
    assert extra.sum() > 1.0
    obj = np.argwhere(r > 0)
    shade = np.argwhere(extra > 1e-3)
    reach = np.sqrt(((shade[:, None, :] - obj[None, :, :]) ** 2).sum(-1)).min(1)
    assert reach.max() <= 2.0 + 1.0 + 2.0 * np.sqrt(2)


def test_dead_pixels_are_stuck_at_zero_or_one():
    grey = np.full((4,) + SHAPE, 0.5)  # on grey both kinds of stuck pixel show
    out = scenes.perturb(grey, _rng(8), dead=0.05)
    changed = ~np.isclose(out, grey)
    assert 0.04 < changed.mean() < 0.06
    assert np.all(np.isin(out[changed], (0.0, 1.0))) and 0.4 < out[changed].mean() < 0.6


def test_sweep_lists_every_model_and_the_combination():
    sw = scenes.sweep()
    assert {m for m, _, _ in sw} == set(sensors.MODELS) | {"all"}
    assert sw[-1][2] == {m: max(v) / 2 for m, v in sensors.LEVELS.items()}


@pytest.mark.parametrize("bad", [dict(noise=-0.1), dict(table=1.5), dict(dead=2.0), dict(blur=-1.0)])
def test_bad_levels_raise(bad):
    with pytest.raises(ValueError):
        scenes.perturb(_scene(), _rng(), **bad)


def test_bad_retinas_raise():
    for r in (np.zeros(5), np.full(SHAPE, 2.0), np.full(SHAPE, np.nan)):
        with pytest.raises(ValueError):
            scenes.perturb(r, _rng())
