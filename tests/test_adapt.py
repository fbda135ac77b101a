"""The retina's adaptation stage (``tectum.adapt``): the identity on exact retinas, the same on numpy
and JAX, equal to a brute-force sliding-window oracle, and what it is for: a grey table, a light
gradient and dead pixels removed, the reflex's command kept, serial and parallel still agreeing."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from numpy.lib.stride_tricks import sliding_window_view
from scipy import ndimage

import tectum
from tectum import adapt as A
from tectum import paper, serial
from tectum.sim import scenes

CONFIG = tectum.ReflexConfig()
FAMILIES = (*scenes.GRASPABLE, "two", "three", "too_wide")
SEED = 14
NUMPY_JAX_TOL = 1e-4  # float64 numpy against float32 JAX, darkness units
ORACLE_TOL = 1e-4  # float64 both; the stage's gradient floor (GRAD_FLOOR) moves the blur estimate by ~1e-5
MEDIAN_BRACKET = A.MEDIAN_RANGE / 2 ** A.MEDIAN_STEPS  # the noise median's bisection


def _clean(n_per_family=2):
    return np.stack([s.retina for f in FAMILIES for s in scenes.generate(f, n_per_family, seed=SEED)]
                    ).astype(np.float32)


def _adapt_jax(retinas, config=CONFIG):
    """``tectum.adapt.adapt`` on a batch ``[N, H, W]`` as the reflex runs it (lanes last)."""
    f = jax.jit(lambda x, c: jnp.moveaxis(A.adapt(jnp.moveaxis(x, 0, -1), c), -1, 0))
    return np.asarray(f(jnp.asarray(retinas), config))


def _oracle(r, config=CONFIG, picture=False, blur_only=False):
    """The module docstring's model written directly with sliding windows and ``np.median`` (float64);
    with ``picture``, the fit's picture instead of the adapted retina; with ``blur_only``, the point
    spread it reads (squares, 0 below the gate)."""
    def win(x, rad, fn, mode="odd"):  # separable: rows, then columns, continued by odd reflection or edge
        for axis in (0, 1):
            pad = [(rad, rad) if a == axis else (0, 0) for a in (0, 1)]
            p = np.pad(x, pad, mode="edge") if mode == "edge" else np.pad(x, pad, mode="reflect", reflect_type="odd")
            x = fn(sliding_window_view(p, 2 * rad + 1, axis=axis), axis=-1)
        return x

    def ring(x, fn):  # the eight neighbours, mirrored beyond the edges
        v = sliding_window_view(np.pad(x, 1, mode="reflect"), (3, 3)).reshape(x.shape + (9,))
        return fn(np.delete(v, 4, axis=-1), axis=-1)

    r = r.astype(np.float64)
    b = win(win(win(r, 1, np.mean), config.surround, np.min, "edge"), config.surround, np.max)
    b = np.clip(b, 0, A.MAX_BACKGROUND)
    # the opening raised by the noise's share where the table lies above the sensor's floor (the
    # stage's bisected median goes on, as for the noise below)
    y0 = np.clip((r - b) / (1 - b), 0, 1)
    s0 = float(A.noise_level(y0, xp=np))
    assert abs(A.MAD_TO_SIGMA * np.median(np.abs(y0 - win(y0, 1, np.mean))) - s0) <= A.MAD_TO_SIGMA * MEDIAN_BRACKET
    if s0 > 0:
        ramp = lambda v: np.clip((v / s0 - A.TABLE_FLOOR_LOW) / (A.TABLE_FLOOR_HIGH - A.TABLE_FLOOR_LOW), 0, 1)
        gate = ramp(b) * ramp(b.mean())
        b = np.minimum(b + A.TABLE_BIAS * s0 * (1 - b) * gate, A.MAX_BACKGROUND)
    y = np.clip((r - b) / (1 - b), 0, 1)
    lo, hi = ring(y, np.min), ring(y, np.max)
    dark = y > A.EDGE_EPS
    g = (dark & (y < 1 - A.EDGE_EPS) & (lo > A.EDGE_EPS)).sum() / max(dark.sum(), 1)
    # stuck squares: beyond all eight neighbours; on a sheet with stuck pixels (squares beyond all
    # eight by STUCK_JUMP), beyond all but one (the second largest and smallest, from a sort)
    srt = lambda k: ring(y, lambda v, axis: np.sort(v, axis=axis)[..., k])
    lo2, hi2 = srt(1), srt(-2)
    stuck = ((y > hi + A.STUCK_JUMP) | (y < lo - A.STUCK_JUMP)).sum() >= A.STUCK_MIN
    if stuck:
        y = np.where(y > hi2 + A.OUTLIER, hi2, np.where(y < lo2 - A.OUTLIER, lo2, y))
    else:
        y = np.where(y > hi + A.OUTLIER, hi, np.where(y < lo - A.OUTLIER, lo, y))
    soft = lambda v, tau: np.where(v >= 2 * tau, v, np.clip(2 * (v - tau), 0, None))
    # the noise: np.median against the stage's bisection (within its bracket), whose value goes on, so
    # that the deconvolution below does not amplify the bisection's rounding
    sigma = A.MAD_TO_SIGMA * np.median(np.abs(y - win(y, 1, np.mean)))
    sigma_stage = float(A.noise_level(y, xp=np))
    assert abs(sigma - sigma_stage) <= A.MAD_TO_SIGMA * MEDIAN_BRACKET, (sigma, sigma_stage)
    tau = float(config.noise_gain) * sigma_stage
    if tau > 0:  # OFF and ON ends: the table to 0, a black interior to 1
        y = 1 - soft(1 - soft(y, tau), tau)
    gx, gy = (ndimage.correlate1d(y, [-0.5, 0, 0.5], axis=a, mode="nearest") for a in (1, 0))
    core = (y >= max(0.5 * y.max(), A.SPREAD_CORE)).astype(float)  # the objects, and the band around them
    near = ndimage.maximum_filter(core, size=2 * A.SPREAD_BAND + 1, mode="nearest")
    spread = math.sqrt(math.pi) * (near * y * (1 - y)).sum() / max((near * np.hypot(gx, gy)).sum(), 1e-6)
    blur = math.sqrt(max(spread ** 2 - 1 / 12, 0)) / A.SPREAD_BIAS
    blur *= np.clip((blur - A.SIGMA_LOW) / (A.SIGMA_HIGH - A.SIGMA_LOW), 0, 1)
    if blur_only:
        return blur
    if blur > 0:  # the Wiener filter of that point spread, designed by the FFT, applied by ndimage
        psf = np.exp(-0.5 * (np.arange(-A.PSF_RADIUS, A.PSF_RADIUS + 1) / blur) ** 2)
        G = np.fft.fft(np.roll(np.pad(psf / psf.sum(), (0, A.WIENER_FREQS - psf.size)), -A.PSF_RADIUS)).real
        h = np.roll(np.fft.ifft(G / (G ** 2 + A.WIENER_LAMBDA + A.WIENER_NOISE * sigma_stage ** 2)).real,
                    A.WIENER_RADIUS)[:2 * A.WIENER_RADIUS + 1]
        for axis in (0, 1):
            y = ndimage.correlate1d(y, h / h.sum(), axis=axis, mode="nearest")
        y = np.clip(y, 0, 1)
    ramp = np.clip((g - A.GREY_LOW) / (A.GREY_HIGH - A.GREY_LOW), 0, 1)
    out = soft(y, float(config.grey_threshold) * ramp)
    return out + A.GREY_KEEP * (y - out) if picture else out  # the fit's: a share of the cut kept


def _camera(retinas, seed=0, **levels):
    return scenes.perturb(retinas, np.random.default_rng(seed), **levels)


def test_identity_on_exact_retinas():
    """An exact retina (white table, exact darkness): the stage changes no square, on every family
    and on the paper's scenes, in numpy and in JAX."""
    clean = np.concatenate([_clean(), np.stack([paper.retina(n) for n in sorted(paper.SCENES)])])
    np.testing.assert_array_equal(_adapt_jax(clean), clean)
    f = jax.jit(lambda x: A.adapt(jnp.moveaxis(x, 0, -1), CONFIG, with_outline=True))
    adapted, picture, noise = f(jnp.asarray(clean))
    np.testing.assert_array_equal(np.moveaxis(np.asarray(picture), -1, 0), clean)  # the fit's picture too
    np.testing.assert_array_equal(np.asarray(noise), 0.0)  # and no noise: the fit's thresholds as built
    for r in clean[::5]:
        np.testing.assert_array_equal(A.adapt(r.astype(np.float64), CONFIG, xp=np), r)
        *pictures, noise = A.adapt(r.astype(np.float64), CONFIG, xp=np, with_outline=True)
        assert noise == 0.0
        for v in pictures:
            np.testing.assert_array_equal(v, r)


@pytest.mark.parametrize("levels", [dict(noise=0.1), dict(blur=1.0), dict(table=0.3, gradient=0.3),
                                    dict(shadow=0.3, dead=0.01),
                                    dict(noise=0.05, blur=0.5, table=0.15, gradient=0.15)])
def test_numpy_equals_jax_equals_oracle(levels):
    """The serial organisation's numpy stage (float64), the reflex's JAX stage (float32, lanes last)
    and a direct sliding-window oracle give the same adapted retina."""
    x = _camera(_clean(1), seed=3, **levels)
    par = _adapt_jax(x)
    ser = np.stack([A.adapt(r.astype(np.float64), CONFIG, xp=np) for r in x])
    ref = np.stack([_oracle(r) for r in x])
    np.testing.assert_allclose(par, ser, atol=NUMPY_JAX_TOL)
    np.testing.assert_allclose(ser, ref, atol=ORACLE_TOL)
    pic = np.stack([A.adapt(r.astype(np.float64), CONFIG, xp=np, with_outline=True)[1] for r in x])
    np.testing.assert_allclose(pic, np.stack([_oracle(r, picture=True) for r in x]), atol=ORACLE_TOL)


def test_fit_picture_keeps_a_share_of_the_grey_cut():
    """The fit's picture (``fit_picture``) gives back ``GREY_KEEP`` of what the grey threshold cut: on a
    defocused retina it holds more object than the adapted retina, and no less anywhere, and it is the
    adapted retina where nothing was cut; numpy and JAX agree; with the stage off the fit reads the raw
    retina."""
    r = _camera(_clean(1)[:2], seed=8, blur=1.0)
    off = A.adapt(r[0].astype(np.float64), CONFIG.replace(adapt=False), xp=np, with_outline=True)
    assert off[0] is off[1] and off[2] == 0.0
    adapted, picture, _ = A.adapt(r[0].astype(np.float64), CONFIG, xp=np, with_outline=True)
    assert picture.sum() > adapted.sum() + 1.0 and np.all(picture >= adapted)
    cut = picture > adapted
    assert np.all(adapted[cut] < 2 * float(CONFIG.grey_threshold))  # only where the soft threshold bit
    lanes = jnp.moveaxis(jnp.asarray(r, jnp.float32), 0, -1)
    par = jax.jit(lambda x: A.adapt(x, CONFIG, with_outline=True)[1])(lanes)
    np.testing.assert_allclose(np.asarray(par)[..., 0], picture, atol=NUMPY_JAX_TOL)
    y = np.linspace(0.0, 1.0, 11)
    np.testing.assert_allclose(A.fit_picture(y, y, xp=np), y)  # nothing cut: the identity
    np.testing.assert_allclose(A.fit_picture(np.zeros(3), np.full(3, 0.1), xp=np), A.GREY_KEEP * 0.1)


def test_unbatched_equals_lanes():
    x = _camera(_clean(1)[:6], seed=4, noise=0.05, table=0.2)
    one = np.stack([np.asarray(jax.jit(A.adapt)(jnp.asarray(r), CONFIG)) for r in x])
    np.testing.assert_allclose(one, _adapt_jax(x), atol=1e-6)


def test_noise_alone_is_not_read_as_blur():
    """Sensor noise on a sharp retina is not defocus: the stage reads no blur there (so the Wiener
    filter does not sharpen a sharp retina), and it still reads a real blur of one square. Over the
    whole sheet the table's residual noise read as 0.3-0.55 squares of blur (``edge_spread``)."""
    clean = _clean(2)
    for level in (0.03, 0.05, 0.1):
        read = [_oracle(r, blur_only=True) for r in _camera(clean, seed=7, noise=level)]
        assert np.mean(np.asarray(read) == 0) >= 0.95, (level, np.round(read, 2))
    read = np.asarray([_oracle(r, blur_only=True) for r in _camera(clean, blur=1.0)])
    assert np.mean(np.abs(read - 1.0) < 0.3) >= 0.9, np.round(read, 2)


def test_grey_table_and_gradient_are_removed():
    """A black object on a grey table of darkness t is ``t + (1 - t) r``: the stage inverts it
    exactly. A linear light gradient on a bare table is removed exactly, up to the edges; beside an
    object the surround's extreme corner may fall on it, so the table level is read a little high
    or low there (and grey squares may raise the soft threshold): small errors on most retinas."""
    clean = _clean(1)
    np.testing.assert_allclose(_adapt_jax(_camera(clean, table=0.3)), clean, atol=1e-5)
    empty = np.zeros((3, 50, 50), np.float32)
    np.testing.assert_allclose(_adapt_jax(_camera(empty, gradient=0.3)), empty, atol=1e-5)
    err = np.abs(_adapt_jax(_camera(clean, gradient=0.3)) - clean)
    assert err.mean() < 2e-3 and np.mean(err.max(axis=(1, 2)) < 0.05) >= 0.8, err.max(axis=(1, 2))


@pytest.mark.parametrize("table", [0.15, 0.3])
def test_the_table_level_is_the_noisy_grey_tables_mean(table):
    """On a grey table the sensor does not clip the noise, and the opening (a lower envelope) lies
    about 0.8 noise deviations under the table: ``table_level`` puts it back at the table's mean, so
    that squares are not read darker than they are; on a white table (noise clipped at 0) it is the
    opening itself, bitwise."""
    empty = np.zeros((8, 50, 50), np.float32)
    for noise in (0.05, 0.1):
        r = jnp.asarray(np.moveaxis(_camera(empty, seed=4, noise=noise, table=table), 0, -1))
        opening = A.background(r, CONFIG.surround)
        level = np.asarray(A.table_level(r, opening))
        assert float(np.mean(opening)) < table - 0.6 * noise  # the bias this corrects
        assert abs(float(np.mean(level)) - table) < 0.15 * noise, (noise, float(np.mean(level)))
        white = jnp.asarray(np.moveaxis(_camera(empty, seed=4, noise=noise), 0, -1))
        np.testing.assert_array_equal(A.table_level(white, A.background(white, CONFIG.surround)),
                                      A.background(white, CONFIG.surround))


def test_dead_pixels_and_noise_on_an_empty_table_vanish():
    """On an empty table with stuck pixels, every stuck-at-1 square vanishes, at the edges too, but
    those that touch two others or more (three side by side are a small object to any
    centre-surround field): a lone one and a pair go, which the sheets read as a small object to
    grasp; sensor noise on a grey table is cut to a trace."""
    empty = np.zeros((8, 50, 50), np.float32)
    dead = _camera(empty, seed=1, dead=0.04)  # 4%: pairs and triples on every sheet
    stuck = dead > 0
    p = np.pad(stuck, [(0, 0), (1, 1), (1, 1)], mode="reflect")  # the stage mirrors beyond the edges
    touching = sum(p[:, 1 + di:51 + di, 1 + dj:51 + dj].astype(int) for di in (-1, 0, 1) for dj in (-1, 0, 1)
                   if di or dj)
    left = _adapt_jax(dead) > 0
    paired = stuck & (touching == 1)
    assert stuck.sum() > 300 and paired.sum() >= 16  # the case the second rule is for is there
    np.testing.assert_array_equal(left, stuck & (touching >= 2))
    noisy = _camera(empty, seed=2, noise=0.1, table=0.3)
    assert _adapt_jax(noisy).mean() < 0.05 * noisy.mean()


def test_a_pair_goes_only_on_a_sensor_with_stuck_pixels():
    """Two dark squares side by side are a small object on a clean retina and are kept (the stage is
    the identity there); on a sheet that shows stuck pixels elsewhere (two lone squares at 1) they
    are taken for a stuck pair and go, with the lone ones."""
    r = np.zeros((50, 50), np.float32)
    r[20, 20:22] = 1.0
    np.testing.assert_array_equal(_adapt_jax(r[None])[0], r)
    stuck = r.copy()
    stuck[5, 40] = stuck[44, 7] = 1.0
    assert not _adapt_jax(stuck[None]).any()
    one = r.copy()
    one[5, 40] = 1.0  # one lone square is not yet a stuck sensor: it goes, the pair stays
    np.testing.assert_array_equal(_adapt_jax(one[None])[0], r)


def test_the_reflex_grasps_the_object_not_a_stuck_pair(monkeypatch):
    """rgb_train's m35 (a training object) under 1% dead pixels, the sweep's draw (tests/data: its
    clean and camera retinas): 13 squares stuck at 1 on the table, two of them side by side at row 46.
    The reflex's command is sound on the clean retina. Without the pair rule (its gate out of reach)
    the pair survives the adaptation, and the reflex grasped it: an opening of 2, nothing in the slot
    (docs/measurements.md, "Stuck pairs")."""
    import os

    data = np.load(os.path.join(os.path.dirname(__file__), "data", "stuck_pair_rgb_m35.npz"))
    clean, camera = data["clean"], data["camera"]
    command = tectum.reflex(jnp.asarray(camera), CONFIG)
    assert bool(command.valid) and bool(tectum.hand.sound(jnp.asarray(clean), command, CONFIG.hand))
    pair = (slice(46, 47), slice(16, 18))
    assert (camera[pair] == 1).all() and (clean[pair] == 0).all()
    assert (A.adapt(camera.astype(np.float64), CONFIG, xp=np)[pair] == 0).all()
    monkeypatch.setattr(A, "STUCK_MIN", 10 ** 6)  # numpy: nothing compiled holds the constant
    assert (A.adapt(camera.astype(np.float64), CONFIG, xp=np)[pair] == 1).all()


def test_off_is_the_raw_retina():
    x = _camera(_clean(1)[:4], seed=5, noise=0.1, table=0.2)
    raw = CONFIG.replace(adapt=False)
    np.testing.assert_array_equal(_adapt_jax(x, raw), x)
    np.testing.assert_array_equal(np.asarray(tectum.sheets(x, raw).retina), x)
    np.testing.assert_allclose(np.asarray(tectum.sheets(x).retina), _adapt_jax(x), atol=1e-6)


def test_differentiable():
    x = jnp.asarray(_camera(_clean(1)[:2], seed=6, noise=0.05, blur=0.5, table=0.15))
    g = jax.grad(lambda r: jnp.sum(jnp.moveaxis(A.adapt(jnp.moveaxis(r, 0, -1), CONFIG), -1, 0) ** 2))(x)
    assert np.isfinite(np.asarray(g)).all() and np.abs(np.asarray(g)).sum() > 0
    # the whole reflex through the stage (on by default): test_reflex.py's gradient test (its compile
    # takes two minutes on 2 cores; one such test is enough)


def test_clean_commands_unchanged():
    """On exact retinas the reflex's commands with the stage are those without it (it is the
    identity there): the same numbers, on every family."""
    clean = _clean(2)
    on, off = tectum.reflex(clean), tectum.reflex(clean, CONFIG.replace(adapt=False))
    for u, v in zip(on, off):
        np.testing.assert_array_equal(np.asarray(u), np.asarray(v))


def test_serial_equals_parallel_on_camera_retinas():
    """The serial organisation reads the same adapted retina: the same commands on camera-like
    retinas (every model together, at half the issue's levels)."""
    from test_serial import agree

    x = _camera(_clean(1), seed=7, noise=0.05, blur=0.5, table=0.15, gradient=0.15, shadow=0.15, dead=0.005)
    par = tectum.reflex(x)
    ok = [agree(tectum.GraspCommand(*(np.asarray(v)[n] for v in par)), serial.reflex(r)) for n, r in enumerate(x)]
    assert np.mean(ok) >= 0.98, ok


def test_config_checks_surround():
    with pytest.raises(ValueError, match="surround"):
        tectum.ReflexConfig(surround=0)


def test_grasp_command_line_reads_through_the_same_stage(tmp_path, capsys):
    """``tectum grasp`` on a picture (a dark bar on a grey, shaded, defocused table, drawn by Pillow)
    commands what the API's default reflex, adaptation on, commands on that picture's retina."""
    import json

    from PIL import Image, ImageDraw, ImageFilter

    from tectum import cli
    from tectum.image import load_retina

    shade = np.linspace(150, 200, 400)[None, :, None] * np.ones((300, 400, 3))
    im = Image.fromarray(shade.astype(np.uint8))
    ImageDraw.Draw(im).polygon([(80, 120), (300, 100), (303, 130), (83, 150)], fill=(40, 40, 40))
    pic = tmp_path / "bar.png"
    im.filter(ImageFilter.GaussianBlur(2.0)).save(pic)
    assert cli.main(["grasp", str(pic), "--out", str(tmp_path)]) == 0  # the default size, 50: the suite's program
    capsys.readouterr()
    rec = json.loads((tmp_path / "bar_command.json").read_text())
    img = load_retina(pic, 50)
    cmd = tectum.reflex(img.retina, CONFIG, seen=img.seen)
    assert rec["valid"] and bool(cmd.valid)
    for k in ("x", "y", "theta", "width"):
        assert rec[k] == pytest.approx(float(getattr(cmd, k)), abs=1e-4), k


@pytest.mark.parametrize("noise", [0.0, 0.05, 0.1])
def test_fit_asks_for_more_evidence_under_noise(noise):
    """The fit's reading of a pose (``tectum.fit.poses``) with the adaptation's noise estimate: the
    inner half must hold ``INNER_FRAC + INNER_NOISE noise`` of its area, the fingers and the palm at
    most ``FINGER_FRAC - FINGER_NOISE noise``. Oracle: a bar two squares wide along the approach that
    begins beyond the slot's inner half (4.625 ahead of the palm), whose parts' areas are written out
    for every pose; numpy (the serial organisation) and JAX read alike."""
    from tectum import fit as F

    hand = CONFIG.hand
    l, fw = hand.finger_length, hand.finger_width
    ds, dt, ws = F.pose_grid(hand.max_opening)
    s, t, _, _ = F.frame(float(hand.max_opening), float(l), float(fw))
    dark = ((s[:, None] >= 4.625) & (np.abs(t[None, :]) < 1.0)).astype(np.float64)
    unseen = np.zeros_like(dark)
    w, d_s, d_t = np.meshgrid(np.asarray(ws), np.asarray(ds), np.asarray(dt), indexing="ij")
    fingers_clear = np.abs(d_t) + 1.0 <= w / 2 + 1e-9  # any overlap is >= 1/8 wide: a whole finger's 0.625
    slot = 2.0 * (d_s + l - 4.625)
    inner = 2.0 * np.maximum(d_s + l / 2 - 4.625, 0.0)
    want = fingers_clear & (slot >= F.SLOT_FRAC * l * w) & (inner >= (F.INNER_FRAC + F.INNER_NOISE * noise) * l / 2 * w - 1e-9)
    assert want.any()
    ser = F.poses(dark, unseen, hand, np, noise)[0]  # the scores (their grades: tests/test_fit.py)
    par = np.asarray(jax.jit(lambda a, b, n: F.poses(a, b, hand, noise=n)[0])(
        jnp.asarray(dark, jnp.float32), jnp.asarray(unseen, jnp.float32), jnp.float32(noise)))
    np.testing.assert_array_equal(np.isfinite(ser), want)
    np.testing.assert_array_equal(np.isfinite(par), want)
    if noise:  # the tighter thresholds only withdraw poses; the scores of those kept are unchanged
        base = F.poses(dark, unseen, hand, np, 0.0)[0]
        assert want.sum() < np.isfinite(base).sum()
        np.testing.assert_array_equal(ser[want], base[want])
