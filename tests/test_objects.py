"""Real object sets (``tectum.sim.objects``): split refusal, determinism, silhouettes against the meshes'
own projections, exact retinas, soundness on the true shape, one native trial. Tests that need a set
skip, with the loader's message, where it is neither cached nor downloadable."""
import math
import subprocess
import sys

import numpy as np
import pytest

shapely = pytest.importorskip("shapely")
import shapely.affinity  # noqa: E402
trimesh = pytest.importorskip("trimesh")

from tectum.sim import objects as so  # noqa: E402


def _names(split):
    try:
        return so.names(split)
    except so.ObjectSetUnavailable as e:
        pytest.skip(str(e))


@pytest.fixture(scope="module")
def urdf_names():
    return _names("urdf_train")


@pytest.fixture(scope="module")
def rgb_names():
    return _names("rgb_train")


# --- splits (no files needed) ------------------------------------------------------------------------------

def test_split_rules():
    assert so._split_of("urdf", "120") == "urdf_test"
    assert so._split_of("urdf", "121") in ("urdf_train", "urdf_val")
    assert so._split_of("rgb", "heldout/x") == "rgb_heldout"
    assert so._split_of("rgb", "test_triplets/x") == "rgb_test_triplets"
    assert so._split_of("rgb", "train/x") in ("rgb_train", "rgb_val")
    with pytest.raises(ValueError):
        so._split_of("urdf", "12")
    with pytest.raises(ValueError):
        so._split_of("rgb", "other/x")
    # the validation split is a hash of the name: about VAL_FRACTION of any set of names
    val = np.mean([so._is_validation("urdf", f"{i:03d}") for i in range(1000)])
    assert abs(val - so.VAL_FRACTION) < 0.05


def test_held_out_objects_are_refused_under_training_splits():
    for split, name in (("urdf_train", "010"), ("urdf_val", "990"), ("rgb_train", "heldout/anything"),
                        ("rgb_val", "test_triplets/anything"), ("urdf_test", "011")):
        with pytest.raises(ValueError, match="not in split"):
            so.load_object(split, name)
    with pytest.raises(ValueError, match="unknown split"):
        so.names("urdf_all")


def test_objects_module_imports_no_mujoco():
    code = "import sys, tectum.sim.objects; assert 'mujoco' not in sys.modules, 'mujoco imported'"
    subprocess.run([sys.executable, "-c", code], check=True)


# --- the sets ------------------------------------------------------------------------------------------------

def test_training_splits_hold_no_held_out_object(urdf_names, rgb_names):
    urdf_val = _names("urdf_val")
    assert urdf_names and urdf_val and not set(urdf_names) & set(urdf_val)
    assert not any(n.endswith("0") for n in urdf_names + urdf_val)
    assert len(urdf_names) + len(urdf_val) == 900  # every number not ending in 0
    assert all(n.startswith("train/") for n in rgb_names + _names("rgb_val"))
    # nothing held out was taken out of the wheels while its split was not asked for
    root = so.cache_dir() / "random_urdfs"
    if not (root / ".extracted-urdf_test").exists():
        assert not [p for p in root.iterdir() if p.is_dir() and p.name.endswith("0")]
    rgb = so.cache_dir() / "rgb_objects"
    for folder in ("heldout", "test_triplets"):
        if not (rgb / f".extracted-rgb_{folder}").exists():
            assert not (rgb / folder).exists()


def test_same_seed_same_object(urdf_names):
    a = so.load_object("urdf_train", urdf_names[3], seed=5)
    b = so.load_object("urdf_train", urdf_names[3], seed=5)
    c = so.load_object("urdf_train", urdf_names[3], seed=6)
    assert all(np.array_equal(p, q) for p, q in zip(a.polygons, b.polygons))
    assert np.array_equal(a.retina, b.retina) and a.yaw == b.yaw
    assert c.yaw != a.yaw
    assert math.isclose(a.area, c.area, rel_tol=1e-6)  # a turn and a shift keep the silhouette's area
    assert [o.name for o in so.load("rgb_train", 3, seed=2)] == [o.name for o in so.load("rgb_train", 3, seed=2)]


def test_a_broken_mesh_is_refused_by_name_and_load_takes_the_next(urdf_names):
    """random_urdfs 168's vertices are all NaN: ``load_object`` says so (not qhull's error) and ``load``
    leaves it out with a warning, taking the next object of the seeded order in its place."""
    with pytest.raises(so.ObjectUnusable, match="168.*broken mesh"):
        so.load_object("urdf_train", "168")
    at = lambda seed: list(np.asarray(urdf_names)[np.random.default_rng(seed).permutation(len(urdf_names))])
    seed = next(s for s in range(10_000) if at(s)[0] == "168")
    with pytest.warns(UserWarning, match="168 left out"):
        got = so.load("urdf_train", 2, seed=seed)
    assert [o.name for o in got] == at(seed)[1:3]


@pytest.mark.parametrize("split", ["urdf_train", "rgb_train"])
def test_silhouette_area_is_the_meshes_projected_area(split, urdf_names, rgb_names):
    """Oracle: trimesh's own projection (``trimesh.path.polygons.projected``) of the mesh in the same
    resting pose (the most probable of ``compute_stable_poses``)."""
    for name in (urdf_names if split == "urdf_train" else rgb_names)[:3]:
        obj = so.load_object(split, name, cell=1.0)
        body = so._body(split, name)
        t, _ = trimesh.poses.compute_stable_poses(body.mesh, center_mass=body.centre_of_mass)
        rested = body.mesh.copy()
        rested.apply_transform(t[0])
        projected = trimesh.path.polygons.projected(rested, normal=[0, 0, 1], precise=True)
        area = projected.area * 100.0 ** 2  # m^2 -> squares at 1 cm a square
        assert obj.area == pytest.approx(area, rel=0.01), name
        assert obj.height == pytest.approx((rested.bounds[1, 2] - rested.bounds[0, 2]) * 100.0, rel=1e-6)


def test_retina_is_the_exact_area(urdf_names, rgb_names):
    objs = [so.load_object("urdf_train", n) for n in urdf_names[:4]] + [so.load_object("rgb_train", rgb_names[0], cell=0.5)]
    for o in objs:
        assert o.retina.sum() == pytest.approx(o.area, rel=1e-6, abs=1e-6)
        assert o.retina.min() >= 0 and o.retina.max() <= 1
        outer = sum(so.polygon_area(p) for p in o.polygons) - sum(so.polygon_area(p) for p in o.holes)
        assert outer == pytest.approx(o.area, rel=1e-9)
    big = so.load_object("rgb_train", rgb_names[0], cell=0.5)
    small = so.load_object("rgb_train", rgb_names[0], cell=1.0)
    assert big.area == pytest.approx(4 * small.area, rel=1e-6)  # half the cell: four times the squares


# --- soundness on the true shape (no files needed) -----------------------------------------------------------

def _rect(cx, cy, a, b):
    return shapely.box(cx - a / 2, cy - b / 2, cx + a / 2, cy + b / 2)


def test_sound_on_shape_reads_conventions():
    bar = _rect(25, 25, 12, 3)  # x in [19, 31], y in [23.5, 26.5]
    good = [[19, 25, 0.0, 4.0]]  # palm at the bar's end, fingers along it, 0.5 spare each side
    fp = so.sound_on_shape(bar, good, (50, 50))
    assert fp.sound[0] and fp.inside[0]
    assert fp.left[0] == pytest.approx(0) and fp.right[0] == pytest.approx(0) and fp.palm[0] == pytest.approx(0)
    assert fp.slot[0] == pytest.approx(5 * 3) and fp.inner[0] == pytest.approx(2.5 * 3)
    assert not so.sound_on_shape(bar, [[19, 25, 0.0, 2.0]], (50, 50)).sound[0]  # fingers on the bar
    assert not so.sound_on_shape(bar, [[20, 25, 0.0, 4.0]], (50, 50)).sound[0]  # palm on the bar
    assert not so.sound_on_shape(bar, good, (50, 23)).sound[0]  # fingertips off the retina (x = 24 > 23)
    assert not so.sound_on_shape(bar, [[19, 25, 0.0, 6.0]], (50, 50)).sound[0]  # wider than the hand
    assert not so.sound_on_shape(bar, [[19, 25, math.pi, 4.0]], (50, 50)).sound[0]  # fingers point away
    from tectum import GraspCommand
    declined = GraspCommand(*(np.array([v]) for v in (19.0, 25.0, 0.0, 4.0, 1.0)), np.array([False]))
    assert not so.sound_on_shape(bar, declined, (50, 50)).sound[0]


@pytest.mark.parametrize("angles", [8])
def test_exhaustive_on_shape_agrees_with_the_shapely_judge(angles):
    bar = _rect(25, 25, 12, 3)
    s = so.exhaustive_on_shape(bar, (50, 50), angles=angles)
    assert s.sound and s.n_sound > 0
    assert so.sound_on_shape(bar, s.command[None], (50, 50)).sound[0]
    # a disc 8 across: no pose of a 5-wide hand holds it
    assert not so.exhaustive_on_shape(shapely.Point(25, 25).buffer(4, 64), (50, 50), angles=angles).sound


def test_exhaustive_on_shape_counts_match_a_direct_count():
    """Every pose of the search's grid judged by shapely (``sound_on_shape``), against its summed-area
    tables; 8 angles: four of them by the quarter-turn of the grid."""
    shape = shapely.Polygon([(22, 23), (28, 22.5), (29, 26), (24, 27.5)])
    angles, step, widths = 8, 0.5, (3.0, 5.0)
    s = so.exhaustive_on_shape(shape, (50, 50), angles=angles, step=step, widths=widths)
    direct = 0
    for k in range(angles):
        phi = 2 * math.pi * k / angles
        c, sn = math.cos(phi), math.sin(phi)
        s0, t0, s1, t1 = shapely.affinity.rotate(shape, -phi, origin=(0, 0), use_radians=True).bounds
        # palm positions on multiples of step in the turned frame, every one whose slot can reach the shape
        sp, tp = np.meshgrid(np.arange(math.floor(s0 / step) - 12, math.ceil(s1 / step) + 2) * step,
                             np.arange(math.floor(t0 / step) - 7, math.ceil(t1 / step) + 8) * step)
        sp, tp = sp.ravel(), tp.ravel()
        for w in widths:
            cmds = np.stack([sp * c - tp * sn, sp * sn + tp * c, np.full(sp.shape, phi), np.full(sp.shape, w)], 1)
            direct += int(so.sound_on_shape(shape, cmds, (50, 50)).sound.sum())
    assert direct > 0 and s.n_sound == direct


def test_exhaustive_on_shape_leaves_out_straddling_poses_as_shapely_measures_them():
    """``straddle``: the search leaves out the sound poses over which the object reaches past both
    fingers' inner faces (measured here with shapely);
    a bar 4.4 wide with a collar 5.8 across near one end: a palm at that end takes the collar under
    both fingers (0.2 squares each, sound by CONVENTIONS' 6%), a palm at the other end does not."""
    from tectum.hand import parts, rect_polygon

    shape = shapely.union_all([_rect(25, 25, 12, 4.4), _rect(20.75, 25, 0.5, 5.8)])
    angles, step, widths = 8, 0.25, (4.5, 5.0)
    plain = so.exhaustive_on_shape(shape, (50, 50), angles=angles, step=step, widths=widths)
    clear = so.exhaustive_on_shape(shape, (50, 50), angles=angles, step=step, widths=widths, straddle=0.25)
    assert plain.sound and clear.sound and 0 < clear.n_sound < plain.n_sound

    def straddles(cmd, reach=0.25):
        x, y, th, w = cmd
        p = parts(w, 5.0, 1.0)
        deep = [shapely.Polygon(rect_polygon(th, (x, y), (0.0, 5.0, w / 2 + reach, w / 2 + 1.0))),
                shapely.Polygon(rect_polygon(th, (x, y), (0.0, 5.0, -w / 2 - 1.0, -w / 2 - reach)))]
        assert p["left"][2] == w / 2  # the left finger's inner face, as the deep strip assumes
        return all(d.intersection(shape).area > so.STRADDLE_TOL for d in deep)

    assert straddles([19.0, 25.0, 0.0, 5.0]) and so.sound_on_shape(shape, [[19.0, 25.0, 0.0, 5.0]], (50, 50)).sound[0]
    assert not straddles(clear.command) and so.sound_on_shape(shape, clear.command[None], (50, 50)).sound[0]
    with pytest.raises(ValueError, match="straddle"):
        so.exhaustive_on_shape(shape, (50, 50), angles=angles, step=step, widths=widths, straddle=0.1)


# --- trials ---------------------------------------------------------------------------------------------------

@pytest.mark.slow
def test_fallback_candidates_serial_equals_parallel(rgb_names):
    """The fit's fallbacks (``tectum.fit.candidates``: the averaged command turned, then each
    orientation's winning region) on real objects: the first three rgb_train objects of the seeded
    order (two of which, at seed 0, have no sound pose at the averaged command and are answered by a
    fallback); the serial organisation reaches the same command."""
    import tectum
    from tectum import serial
    from test_serial import agree

    order = np.random.default_rng(0).permutation(len(rgb_names))[:3]
    objs = [so.load_object("rgb_train", rgb_names[i], 0) for i in order]
    rs = np.stack([o.retina for o in objs]).astype(np.float32)
    par = tectum.reflex(rs)
    ok = [agree(tectum.GraspCommand(*(np.asarray(v)[k] for v in par)), serial.reflex(rs[k])) for k in range(len(rs))]
    assert all(ok), ok
    assert np.asarray(par.valid).sum() >= 2


def test_a_real_object_through_one_native_trial(rgb_names):
    pytest.importorskip("mujoco")
    from tectum.sim import world

    obj = so.load_object("rgb_train", rgb_names[1])
    cfg = so.trial_config(obj)
    mass, _, _ = world.prism_inertia(obj.polygons[0], cfg.height, cfg.density)
    assert mass == pytest.approx(obj.mass, rel=1e-9) and cfg.height == obj.height
    s = so.exhaustive_on_shape(obj)
    assert s.sound
    res = so.grasp_trials([obj], s.command[None], engine="native")
    assert res.attempted[0] and res.stable[0]
    assert res.success[0], f"the exhaustive search's best pose on {obj.name} did not hold (lift {res.lift[0]:.2f})"


def test_heights_and_masses_per_trial_build_the_per_config_models(rgb_names, urdf_names):
    """``grasp_trials`` runs every object in one config (heights through ``levels``, masses through
    ``masses``: one compiled MJX program for all); its models must equal those of the object's own
    config (``trial_config``), field for field. The urdf object has several convex parts' shadows but
    one ring; a multi-ring object shares its mass by area."""
    pytest.importorskip("mujoco")
    from tectum.sim import trials, world

    fields = ("body_mass", "body_inertia", "body_ipos", "body_iquat", "body_pos", "geom_size", "geom_pos",
              "geom_quat", "geom_rbound", "qpos0")
    for split, name in (("rgb_train", rgb_names[0]), ("rgb_train", rgb_names[2]), ("urdf_train", urdf_names[1])):
        obj = so.load_object(split, name)
        own = world.build(obj.polygons, so.trial_config(obj), 0.4)
        area = np.array([so.polygon_area(p) for p in obj.polygons])
        shared = world.build(obj.polygons, trials.TrialConfig(), 0.4, levels=[(0.0, obj.height)] * len(area),
                             masses=obj.mass * area / area.sum())
        bodies = [own.body(f"obj{i}").id for i in range(len(area))] + [own.body("palm").id]
        geoms = np.flatnonzero(np.isin(own.geom_bodyid, bodies))
        joints = np.flatnonzero(np.isin(own.jnt_bodyid, bodies))
        qpos = np.concatenate([np.arange(own.jnt_qposadr[j], own.jnt_qposadr[j] + 7) for j in joints
                               if own.jnt_type[j] == 0] + [np.arange(6)])  # the objects' free joints, the hand
        for f in fields:  # parked slots (off the table, never touched) keep the config's height
            rows = {"body": bodies, "geom": geoms, "qpos0": qpos}[f.split("_")[0]]
            np.testing.assert_allclose(getattr(shared, f)[rows], getattr(own, f)[rows], rtol=1e-9, atol=1e-12,
                                       err_msg=f"{name}: {f}")
        assert sum(shared.body_mass[shared.body(f"obj{i}").id] for i in range(len(area))) == pytest.approx(obj.mass)


def test_masses_are_checked():
    from tectum.sim import trials

    bar = np.array([[20, 24], [30, 24], [30, 26], [20, 26]], float)
    for bad, message in (([[0.1, 0.2]], "2 masses for 1 objects"), ([[-0.1]], "positive"), ([[0.1], [0.1]], "2 entries")):
        with pytest.raises(ValueError, match=message):
            trials.prepare([[bar]], np.array([[31.0, 25, math.pi, 4]]), masses=bad)


@pytest.mark.slow
def test_mjx_agrees_with_native_on_real_objects(urdf_names):
    """Oracle: native MuJoCo. Three training objects (random_urdfs: RGB-objects rarely leave the fingers
    clear, bench/results/real_calibration.md), each with its own mesh-derived height and mass,
    in one MJX batch of one compiled program (the drawn families' program: the same config): the
    exhaustive search's best pose on the true shape, and the same pose moved a finger length along
    its approach so that the palm lands on the object. Clear-cut trials on purpose: on these the
    engines must agree exactly; the share of agreement over whole splits, borderline trials
    included, is ``bench.real --agreement``'s (docs/measurements.md)."""
    pytest.importorskip("mujoco")
    from tectum.sim import trials

    objs, rows = [], []
    for name in urdf_names[:12]:
        obj = so.load_object("urdf_train", name)
        s = so.exhaustive_on_shape(obj, angles=24)
        fp = so.sound_on_shape(obj, s.command[None]) if s.sound else None
        if s.sound and max(fp.left[0], fp.right[0]) < 1e-3:  # fingers clear of the object
            objs.append(obj)
            x, y, th, w = s.command
            rows += [s.command, [x + 5 * math.cos(th), y + 5 * math.sin(th), th, w]]
        if len(objs) == 3:
            break
    assert len(objs) == 3, "fewer than three training objects with a clear-fingered sound pose"
    objs = [o for o in objs for _ in range(2)]
    rows = np.array(rows)
    native = so.grasp_trials(objs, rows, engine="native")
    program = trials._mjx_program(trials.TrialConfig())
    mjx = so.grasp_trials(objs, rows, engine="mjx")
    assert len({o.height for o in objs}) == 3 and program._cache_size() <= 1  # three heights, one program
    assert list(native.success) == [True, False] * 3, native.lift
    assert np.array_equal(mjx.success, native.success), (mjx.lift, native.lift)
    assert mjx.finite.all() and mjx.stable[::2].all()  # a palm on an 8-box object may pass the contact
    # budget (overflow: unstable, never a success); a held grasp must not
    np.testing.assert_allclose(mjx.lift[::2], native.lift[::2], atol=1.0)
