"""Pictures to retinas (``tectum.image``): Otsu's threshold against a brute-force oracle and against
scikit-image, polarity from the border and its doubts, 16-bit, animated and transparent pictures, exact
area averaging, the squares a picture covers, and the memory a pixel costs."""
import tracemalloc

import numpy as np
import pytest
from PIL import Image

from tectum.image import Levels, Picture, area_weights, load_retina, otsu_threshold, to_retina


def _brute_otsu(values, n_bins):
    """The threshold maximising the between-class variance, straight from the definition, over pixels."""
    v = values.astype(np.float64)
    best, arg = -1.0, None
    for t in range(n_bins - 1):
        lo, hi = v[v <= t], v[v > t]
        if len(lo) == 0 or len(hi) == 0:
            continue
        between = len(lo) * len(hi) / len(v) ** 2 * (lo.mean() - hi.mean()) ** 2
        if between > best + 1e-9:
            best, arg = between, t
    return arg, best / v.var()


def _bimodal(rng, n=4000):
    a = np.concatenate([rng.normal(rng.uniform(20, 110), rng.uniform(4, 30), n),
                        rng.normal(rng.uniform(130, 235), rng.uniform(4, 30), rng.integers(n // 20, 2 * n))])
    return np.clip(np.rint(a), 0, 255).astype(np.uint8)


@pytest.mark.parametrize("seed", range(6))
def test_otsu_equals_the_definition(seed):
    a = _bimodal(np.random.default_rng(seed))
    t, eff = otsu_threshold(np.bincount(a, minlength=256))
    t_ref, eff_ref = _brute_otsu(a, 256)
    assert t == t_ref
    assert eff == pytest.approx(eff_ref, rel=1e-9)


@pytest.mark.parametrize("seed", range(6))
def test_otsu_equals_scikit_image(seed):
    filters = pytest.importorskip("skimage.filters")
    a = _bimodal(np.random.default_rng(100 + seed))
    assert otsu_threshold(np.bincount(a, minlength=256))[0] == filters.threshold_otsu(a)


def _save(path, array, **kw):
    Image.fromarray(array).save(path, **kw)
    return path


def _disc(h, w, centre, radius, inside, outside, dtype=np.uint8):
    yy, xx = np.mgrid[:h, :w]
    a = np.full((h, w), outside, dtype)
    a[(yy - centre[0]) ** 2 + (xx - centre[1]) ** 2 <= radius ** 2] = inside
    return a


def test_sixteen_bit_grey_reads_right(tmp_path):
    a = np.full((200, 300), 50000, np.uint16)
    a[60:140, 100:115] = 10000  # a dark 15 x 80 px bar
    p = _save(tmp_path / "grey16.png", a)
    assert Image.open(p).mode.startswith("I;16")
    img = load_retina(p, 60)
    assert img.levels.polarity == "dark" and not img.levels.warnings
    assert img.retina.max() == pytest.approx(1.0, abs=1e-6)
    # area: 15 x 80 px of object at 300 / 60 = 5 px a square
    assert img.retina.sum() == pytest.approx(15 * 80 / 25, rel=1e-4)


def test_light_objects_on_a_dark_table_are_taken_light(tmp_path):
    pic = np.maximum(_disc(240, 320, (80, 90), 25, 200, 40), _disc(240, 320, (150, 220), 30, 210, 40))
    img = load_retina(_save(tmp_path / "coins.png", pic), 40)
    assert img.levels.polarity == "light"
    assert "border" in img.levels.reason and not img.levels.warnings
    forced = load_retina(tmp_path / "coins.png", 40, polarity="light")
    assert np.array_equal(forced.retina, img.retina)
    area = (np.pi * 25 ** 2 + np.pi * 30 ** 2) / (320 / 40) ** 2
    assert img.retina.sum() == pytest.approx(area, rel=0.02)


def test_a_doubtful_polarity_is_said(tmp_path):
    a = np.full((100, 100), 230, np.uint8)
    a[:, :45] = 30  # a dark object over 45% of the picture, cut by three edges
    img = load_retina(_save(tmp_path / "half.png", a), 20)
    assert any("polarity doubtful" in w for w in img.levels.warnings)


def test_an_empty_picture_is_an_error(tmp_path):
    with pytest.raises(ValueError, match="empty image"):
        load_retina(_save(tmp_path / "flat.png", np.full((50, 80), 200, np.uint8) + np.eye(50, 80, dtype=np.uint8)), 20)


def test_animated_picture_uses_and_names_its_first_frame(tmp_path):
    first = _disc(120, 120, (60, 60), 8, 20, 230)
    second = np.full((120, 120), 230, np.uint8)
    frames = [Image.fromarray(first).convert("P"), Image.fromarray(second).convert("P")]
    p = tmp_path / "anim.gif"
    frames[0].save(p, save_all=True, append_images=frames[1:], duration=100)
    img = load_retina(p, 30)
    assert img.picture.notes == ("animated picture: frame 1 of 2 used",)
    assert img.retina.sum() == pytest.approx(np.pi * 8 ** 2 / 16, rel=0.1)


def test_transparent_cut_out(tmp_path):
    rgba = np.zeros((100, 160, 4), np.uint8)
    rgba[30:70, 40:60] = (200, 200, 200, 255)  # a light patch on full transparency
    img = load_retina(_save(tmp_path / "cut.png", rgba), 32)
    assert img.levels.polarity == "opaque"
    assert img.retina.sum() == pytest.approx(40 * 20 / 25, rel=1e-4)


def test_area_average_is_exact_and_seen_marks_the_picture():
    rng = np.random.default_rng(1)
    for n, size in ((37, 5), (40, 8), (1100, 50), (37, 37)):
        w = area_weights(n, size)
        assert w.shape == (size, n) and np.allclose(w.sum(1), 1.0, atol=1e-6)
    codes = rng.integers(0, 256, (1100, 700)).astype(np.uint8)  # taller than one block of rows
    lut = np.linspace(0, 1, 256, dtype=np.float32)
    p = Picture(codes, 255, None, np.zeros((1, 1, 3), np.uint8), ())
    lv = Levels(lut, "dark", 0.5, 1.0, 0.0, "", ())
    retina, seen, scale, (left, top) = to_retina(p, lv, 50)
    assert (left, top) == (200, 0) and scale == 22.0
    # area is conserved: the retina's total darkness is the picture's, in squares
    assert retina.sum() * scale ** 2 == pytest.approx(lut[codes].sum(dtype=np.float64), rel=1e-5)
    # 200 px of padding each side = 9.09 squares: 9 whole columns unseen each side, the 10th cut
    assert seen.all(0).sum() == 50 - 2 * 10 and seen[:, 10:40].all()
    blocks = rng.random((40, 40)).astype(np.float32)
    codes = np.rint(blocks * 255).astype(np.uint8)
    r, s, _, _ = to_retina(Picture(codes, 255, None, None, ()), lv, 8)
    assert s.all()
    assert np.allclose(r[::-1], lut[codes].reshape(8, 5, 8, 5).mean((1, 3)), atol=1e-6)


def test_memory_per_pixel(tmp_path):
    side = 1500
    a = np.full((side, side, 3), 220, np.uint8)
    a[300:900, 500:560] = 40
    p = _save(tmp_path / "big.png", a, compress_level=1)
    tracemalloc.start()
    load_retina(p, 50)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    # numpy-held peak (Pillow's own images are not traced): 7.4 B/px at this size, 3.1 at 4000 x 4000
    # (row blocks weigh less there); the float64 RGBA reader held 88 B/px
    assert peak / side ** 2 < 12.0
