"""The fit's sub-square picture (``tectum.fit.edge_ramps``) against the exact area of straight edges,
and the serial transcription against the parallel one. Never a timing."""
import math

import jax.numpy as jnp
import numpy as np
import pytest

from tectum import fit, serial
from tectum.raster import rasterise

EDGE_TOL = 1.0 / fit.SAMPLES  # the half-plane edge is placed within one sample of the true edge


def _half_plane_retina(phi, offset, size=12):
    """A big polygon bounded by the line ``n . p = offset`` (``n = (cos phi, sin phi)``), dark beyond it."""
    n = np.array([math.cos(phi), math.sin(phi)])
    u = np.array([-n[1], n[0]])
    c = n * offset + size / 2
    far = 4 * size
    poly = np.array([c - far * u, c - far * u + far * n, c + far * u + far * n, c + far * u])
    if (poly[1] - poly[0])[0] * (poly[2] - poly[0])[1] - (poly[1] - poly[0])[1] * (poly[2] - poly[0])[0] < 0:
        poly = poly[::-1]
    box = np.array([[0, 0], [size, 0], [size, size], [0, size]], float)
    from shapely.geometry import Polygon
    from shapely.geometry.polygon import orient
    clip = orient(Polygon(poly).intersection(Polygon(box)), 1.0)
    return rasterise([np.asarray(clip.exterior.coords)[:-1]], (size, size)), n, c


@pytest.mark.parametrize("phi", [0.1, 0.4, math.pi / 4, 1.0, 2.3, 3.9, 5.5])
def test_ramps_keep_each_squares_darkness_and_find_a_straight_edge(phi):
    pytest.importorskip("shapely")
    retina, n, c = _half_plane_retina(phi, 0.37)
    ramps = np.asarray(fit.edge_ramps(jnp.asarray(retina, jnp.float32)))
    k = 4 * fit.SAMPLES  # fine samples a side, to integrate the ramp
    u = (np.arange(k) + 0.5) / k - 0.5
    ux, uy = np.meshgrid(u, u)
    for i, j in np.argwhere((retina > 0.02) & (retina < 0.98)):
        if min(i, j) < 2 or max(i, j) > retina.shape[0] - 3:
            continue  # the edge must cross the neighbourhood as a straight line
        a, b, cc = ramps[i, j]
        picture = np.clip(a * ux + b * uy + cc, 0, 1)
        assert picture.mean() == pytest.approx(retina[i, j], abs=0.02)
        # where the ramp says the edge is, against where it is: centre of the dark-light transition
        px, py = j + 0.5 + ux, i + 0.5 + uy
        true_dark = (px - c[0]) * n[0] + (py - c[1]) * n[1] > 0
        assert np.mean((picture > 0.5) != true_dark) <= EDGE_TOL * 2


def test_serial_ramps_equal_parallel():
    rng = np.random.default_rng(3)
    retina = (rng.random((20, 20)) < 0.3) * rng.random((20, 20))
    dense = np.asarray(fit.edge_ramps(jnp.asarray(retina, jnp.float32)))
    keys, abc = serial.edge_ramps(retina)
    edge = np.zeros(retina.shape, bool)
    edge.flat[keys] = True
    np.testing.assert_allclose(dense.reshape(-1, 3)[keys], abc, rtol=1e-4, atol=1e-3)
    plain = ~edge
    np.testing.assert_allclose(dense[..., 2][plain], retina[plain], atol=1e-6)
    assert np.all(dense[..., :2][plain] == 0)


def _tight_bars():
    """Bars 10 long and 4.4-4.6 wide (0.2-0.3 spare a side in the 5-wide hand) at four angles."""
    from tectum.hand import rect_polygon
    from tectum.sim.scenes import Scene

    out = []
    for w, th in ((4.5, 0.3), (4.6, 1.1), (4.4, 2.0), (4.5, 0.0)):
        p = rect_polygon(th, (25.0, 25.0), (-5, 5, -w / 2, w / 2))
        out.append(Scene([p], rasterise([p]), "tight"))
    return out


def test_tight_fits_are_grasped_at_sub_square_precision():
    """Issue 8's tight fits: the footprint veto's square-level reading declines all four bars (a finger
    on a partly covered boundary square is charged its whole darkness); the fit grasps all four soundly
    on the true polygons, opened wide (the bar at 63 degrees, whose averaged angle is 18 degrees off
    its axis, since the side shifts reach 1.5 squares), and the serial organisation agrees. (The
    fallbacks on real objects: test_objects.)"""
    import tectum
    from conftest import sound_on_polygons
    from test_serial import agree

    sc = _tight_bars()
    rs = np.stack([s.retina for s in sc]).astype(np.float32)
    veto = tectum.reflex(rs, tectum.ReflexConfig(fit=False))
    assert not np.any(np.asarray(veto.valid))
    cfg = tectum.ReflexConfig(fit=True)
    fitted = tectum.reflex(rs, cfg)
    assert sound_on_polygons(sc, fitted).all()
    assert np.all(np.asarray(fitted.width) > 4.4)  # opened wide
    ok = [agree(tectum.GraspCommand(*(np.asarray(v)[k] for v in fitted)), serial.reflex(rs[k], cfg)) for k in range(len(rs))]
    assert all(ok), ok


def test_footprint_veto_serial_equals_parallel():
    """With ``fit=False`` (the square-level footprint veto of the bare command) the serial organisation
    still mirrors the sheets."""
    import tectum
    from tectum.sim import scenes
    from test_serial import agree

    cfg = tectum.ReflexConfig(fit=False)
    sc = [s for f in ("bar", "lumpy", "two", "too_wide") for s in scenes.generate(f, 3, seed=11)]
    rs = np.stack([s.retina for s in sc]).astype(np.float32)
    par = tectum.reflex(rs, cfg)
    ok = [agree(tectum.GraspCommand(*(np.asarray(v)[k] for v in par)), serial.reflex(rs[k], cfg)) for k in range(len(rs))]
    assert np.mean(ok) >= 11 / 12, ok


def _frame_oracle(per_pose):
    """The frame's sample coordinates ``(S, T)`` ``[Ns, Nt]`` for ``HAND`` and, given them,
    ``per_pose(S, T, w, d_s, d_t)`` evaluated at every pose of ``fit.pose_grid`` (``[n_w, n_s, n_t]``):
    the tests' sample-by-sample oracle of ``fit.poses``' summed-area readings."""
    from tectum.hand import HAND

    s, t, _, _ = fit.frame(float(HAND.max_opening), float(HAND.finger_length), float(HAND.finger_width))
    S, T = np.meshgrid(s, t, indexing="ij")
    ds, dt, ws = fit.pose_grid(HAND.max_opening)
    return S, T, lambda *args: np.array([[[per_pose(S, T, w, d_s, d_t, *args) for d_t in dt] for d_s in ds]
                                          for w in ws])


def _fingers(S, T, w, d_s, d_t, dark):
    """``(left, right)``: the frame image's darkness under each finger of the pose (squares), summed
    sample by sample (the oracle of ``fit.poses``' finger readings)."""
    from tectum.hand import HAND

    l, fw = HAND.finger_length, HAND.finger_width
    h2 = (1.0 / fit.SAMPLES) ** 2
    along = (S >= d_s) & (S < d_s + l)
    left = dark[along & (T >= d_t + w / 2) & (T < d_t + w / 2 + fw)].sum() * h2
    right = dark[along & (T >= d_t - w / 2 - fw) & (T < d_t - w / 2)].sum() * h2
    return left, right


def test_object_under_both_fingers_costs_what_the_frame_image_says(monkeypatch):
    """``fit.poses`` charges ``STRADDLE_COST`` a square of the lesser of the two fingers' darkness,
    summed here sample by sample from the frame image (oracle), so the winner leaves a finger clear
    where a sound pose does. A 3-wide bar with ears 5.4 across at s in [3, 3.5): the 5-wide hand
    centred on it has both fingers over the ears (CONVENTIONS' 6% allows it; in physics the hand
    lands on them); shifted a quarter square aside, one finger only."""
    from tectum.hand import HAND

    S, T, over_poses = _frame_oracle(lambda *pose: min(_fingers(*pose)))
    dark = (((np.abs(T) <= 1.5) & (S >= 0.5)) | ((np.abs(T) <= 2.7) & (S >= 3.0) & (S < 3.5))).astype(np.float32)
    unseen = np.zeros_like(dark)
    with_cost, cost = fit.poses(dark, unseen, HAND, xp=np)[0], fit.STRADDLE_COST
    monkeypatch.setattr(fit, "STRADDLE_COST", 0.0)
    without = fit.poses(dark, unseen, HAND, xp=np)[0]
    lesser = over_poses(dark)
    sound = np.isfinite(without)
    assert np.any(sound & (lesser > 0.05)) and np.any(sound & (lesser == 0))  # exercised both ways
    np.testing.assert_allclose(without[sound] - with_cost[sound], cost * lesser[sound], atol=1e-3)
    assert lesser.reshape(-1)[np.argmax(with_cost.reshape(-1))] == 0
    assert lesser.reshape(-1)[np.argmax(without.reshape(-1))] > 0.05  # without the cost: both fingers on it


def test_a_clean_pose_reads_both_fingers_clear(monkeypatch):
    """``fit.poses`` grades a sound pose ``CLEAN`` only where neither finger reads more than
    ``CLEAR_FINGER`` squares of object (summed here sample by sample from the frame image: oracle):
    without that rule the grades are the same but for ``CLEAN`` on the poses whose finger lies on the
    object's edge (in physics it lands there). A 3-wide bar with a nub 0.25 x 0.25 at t in [2.5, 2.75):
    the 5-wide hand centred on it has the nub under its left finger."""
    import jax.numpy as jnp
    from tectum.hand import HAND

    S, T, over_poses = _frame_oracle(lambda *pose: max(_fingers(*pose)))
    dark = (((np.abs(T) <= 1.5) & (S >= 0.5)) | ((T >= 2.5) & (T < 2.75) & (S >= 3.0) & (S < 3.25))).astype(np.float32)
    unseen = np.zeros_like(dark)
    scores, grades = fit.poses(dark, unseen, HAND, xp=np)
    device_grades = np.asarray(fit.poses(jnp.asarray(dark), jnp.asarray(unseen), HAND)[1])
    np.testing.assert_array_equal(device_grades, grades)
    clear = fit.CLEAR_FINGER
    monkeypatch.setattr(fit, "CLEAR_FINGER", np.inf)
    loose = fit.poses(dark, unseen, HAND, xp=np)[1]
    finger = over_poses(dark)
    sound = np.isfinite(scores)
    was_clean = sound & ((loose & fit.CLEAN) > 0)
    assert np.any(was_clean & (finger > 0.05)) and np.any(was_clean & (finger == 0))  # exercised both ways
    expected = np.where(was_clean & (finger > clear + 1e-6), loose - fit.CLEAN, loose)
    np.testing.assert_array_equal(grades[sound], expected[sound])


def test_object_before_the_palm_costs_what_the_frame_image_says(monkeypatch):
    """``fit.poses`` charges ``PALM_GAP_COST`` a square of darkness on the palm plate stood forward by
    ``PALM_GAP`` (``-fw <= s <= PALM_GAP`` across the palm's width), summed here sample by sample from
    the frame image (oracle), in the numpy path and in the JAX path alike. A 3-wide bar from s = 0.5:
    without the cost the winner brings its palm up to the bar's end (the inner half fills); with it the
    palm stands back until nothing lies within ``PALM_GAP`` before it."""
    import jax.numpy as jnp
    from tectum.hand import HAND

    fw = HAND.finger_width
    h2 = (1.0 / fit.SAMPLES) ** 2

    def before_palm(S, T, w, d_s, d_t, dark):
        near = (S >= d_s - fw) & (S < d_s + fit.PALM_GAP) & (np.abs(T - d_t) < w / 2 + fw)
        return dark[near].sum() * h2

    S, T, over_poses = _frame_oracle(before_palm)
    dark = ((np.abs(T) <= 1.5) & (S >= 0.5)).astype(np.float32)
    unseen = np.zeros_like(dark)
    with_cost, grades = fit.poses(dark, unseen, HAND, xp=np)
    on_device, device_grades = (np.asarray(v) for v in fit.poses(jnp.asarray(dark), jnp.asarray(unseen), HAND))
    np.testing.assert_allclose(on_device, with_cost, atol=1e-3)
    np.testing.assert_array_equal(device_grades, grades)
    cost = fit.PALM_GAP_COST
    monkeypatch.setattr(fit, "PALM_GAP_COST", 0.0)
    without = fit.poses(dark, unseen, HAND, xp=np)[0]
    zone = over_poses(dark)
    sound = np.isfinite(without)
    assert np.any(sound & (zone > 0.05)) and np.any(sound & (zone == 0))  # exercised both ways
    np.testing.assert_allclose(without[sound] - with_cost[sound], cost * zone[sound], atol=1e-3)
    assert zone.reshape(-1)[np.argmax(with_cost.reshape(-1))] == 0
    assert zone.reshape(-1)[np.argmax(without.reshape(-1))] > 0.05  # without the cost: palm at the bar


def _picture_over(ramps, poly, k=16):
    """The sub-square picture's darkness integrated over polygon ``poly`` (``k`` samples a unit)."""
    from shapely import Polygon, contains_xy

    p = Polygon(poly)
    x0, y0, x1, y1 = p.bounds
    xs = np.arange(math.floor(x0), math.ceil(x1), 1 / k) + 0.5 / k
    ys = np.arange(math.floor(y0), math.ceil(y1), 1 / k) + 0.5 / k
    x, y = np.meshgrid(xs, ys)
    j, i = np.floor(x).astype(int), np.floor(y).astype(int)
    a, b, c = (ramps[i, j, n] for n in range(3))
    return float((np.clip(a * (x - j - 0.5) + b * (y - i - 0.5) + c, 0, 1) * contains_xy(p, x, y)).sum() / k ** 2)


@pytest.mark.parametrize("side,turn,apex_s", [(5.6, math.pi / 4, 1.8), (6.0, math.pi / 4 + 0.1, 1.7),
                                              (5.4, math.pi / 4 - 0.2, 2.0), (6.2, math.pi / 4, 1.9)])
def test_a_corner_under_the_fingers_is_read_to_a_tenth_of_a_square(side, turn, apex_s):
    """Issue 8's "knife edges": a body wider than the opening taken by its corner at the fingertips,
    a flank under each finger. The sub-square picture puts each finger's and the inner half's object
    area within a tenth of a square of the exact area (shapely, the oracle), the slot's within 0.15;
    the half-plane model errs most at the apex square (measured: 0.06 at most on the fingers here,
    0.00-0.06 at rgb_train's knife edges, docs/measurements.md). A tenth of a square is the
    resolution the fit's 5% finger bar allows for; the knife edges pass the judge's bars by 0.00-0.02."""
    pytest.importorskip("shapely")
    from shapely import Polygon

    from tectum.hand import parts, rect_polygon

    body = rect_polygon(turn, (25.3, 24.8), (-side / 2, side / 2, -side / 2, side / 2))
    ramps = np.asarray(fit.edge_ramps(jnp.asarray(rasterise([body], (50, 50)), jnp.float32)))
    apex = body[np.argmin(body[:, 0])]  # the hand points +x at the corner nearest -x
    origin = (apex[0] - apex_s, apex[1])
    for name, rect in parts(5.0, 5.0, 1.0).items():
        part = rect_polygon(0.0, origin, rect)
        exact = Polygon(body).intersection(Polygon(part)).area
        tol = 0.15 if name == "slot" else 0.1
        assert _picture_over(ramps, part) == pytest.approx(exact, abs=tol), name
