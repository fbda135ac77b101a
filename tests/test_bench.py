"""Benchmark programs: the baselines' commands, the exhaustive search's oracle cases, the programs'
``--tiny`` runs and their JSON, and the MJX batch sharded over two CPU devices. Never a timing.

MJX batch shapes: 8 (shared with tests/test_trials.py, so the persistent cache serves it; run in the suite's
process, where that cache entry's device assignment holds) and 4 per device in the sharded run.
"""
import json
import math
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import tectum
from bench import baselines
from tectum.sim import scenes
from tectum import ReflexConfig
from tectum.hand import rect_polygon, sound

from conftest import ROOT, bar_retina as _bar

CFG = ReflexConfig()
POS_TOL = 1e-4  # float32 retina units
# cm: a trial in a sharded batch against the same trial unsharded. Success is identical; the lift is
# float32 contact dynamics vectorised at another batch width (measured 0.04-0.08 cm), tests/test_trials.py's
# tolerance for MJX against itself in another batch.
LIFT_TOL = 0.5


@pytest.fixture(scope="module")
def retinas():
    # four retinas: bench.success --tiny's chunk, so that its subprocess (test_success_program_tiny, later in
    # this file, on the same worker) reads the baselines' batch-4 programs from the persistent cache
    sc = scenes.generate("two", 1, seed=5) + scenes.generate("L", 1, seed=5)
    return np.stack([_bar(), np.zeros((50, 50))] + [s.retina for s in sc]).astype(np.float32)


@pytest.mark.parametrize("name", list(baselines.METHODS))
def test_baseline_commands_well_formed(retinas, name):
    cmd = baselines.METHODS[name](jnp.asarray(retinas), jax.random.PRNGKey(1), config=CFG)
    n = len(retinas)
    for f in tectum.GraspCommand._fields:
        assert np.shape(getattr(cmd, f)) == (n,), f
    v = np.asarray(cmd.valid)
    assert v.dtype == bool
    assert not v[1], "an empty retina gives no valid grasp"
    assert v[0], "a plain bar gives a valid command"
    for f in ("x", "y", "theta", "width"):
        assert np.all(np.isfinite(np.asarray(getattr(cmd, f))[v])), f
    w = np.asarray(cmd.width)[v]
    assert np.all((w > 0) & (w <= CFG.max_opening + 1e-5))
    th = np.asarray(cmd.theta)[v]
    assert np.all(np.abs(th) <= math.pi + 1e-5)


def test_exhaustive_finds_sound_pose_on_bar_and_none_on_empty():
    r = np.stack([_bar(0.3), _bar(1.2, (20, 30), 8, 3), np.zeros((50, 50))]).astype(np.float32)
    cmd = baselines.exhaustive(jnp.asarray(r), config=CFG)
    v = np.asarray(cmd.valid)
    assert v.tolist() == [True, True, False]
    for k in range(2):
        one = jax.tree_util.tree_map(lambda a: a[k], cmd)
        assert bool(sound(jnp.asarray(r[k]), one))


def test_exhaustive_screen_matches_direct_sampling():
    """The quarter-turn shortcut equals sampling the turned frame directly."""
    r = jnp.asarray(_bar(0.3), jnp.float32)
    _, radius, _, _ = baselines.exhaustive_grid((50, 50), CFG)
    a = baselines._frame_image(r, 0.2, radius)
    b = baselines._frame_image(r, 0.2 + math.pi / 2, radius)
    np.testing.assert_allclose(np.flip(np.swapaxes(np.asarray(a), 0, 1), 1), np.asarray(b), atol=0)


def test_centre_of_gravity_is_sheets_average(retinas):
    """The foil equals tectum.motor's averaging over tectum.sheets' maps with membership 1."""
    from tectum.concurrence import openings

    s = tectum.sheets(jnp.asarray(retinas[2:3]), CFG)
    c, d, e = (np.asarray(x[0], np.float64) for x in (s.c, s.d, s.e))
    k = c.shape[0]
    th = np.arange(k) * 2 * np.pi / k
    o = openings(CFG)[:, None, None, None]
    with np.errstate(invalid="ignore", divide="ignore"):
        ol = np.nan_to_num(np.sum(d * o, 0) / np.sum(d, 0))
        orr = np.nan_to_num(np.sum(e * o, 0) / np.sum(e, 0))
    shift = ol - orr
    gx = np.arange(50)[None, None] + 0.5 - shift * np.sin(th)[:, None, None]
    gy = np.arange(50)[None, :, None] + 0.5 + shift * np.cos(th)[:, None, None]
    tot = c.sum()
    theta = math.atan2(np.sum(c * np.sin(th)[:, None, None]) / tot, np.sum(c * np.cos(th)[:, None, None]) / tot)
    x = np.sum(c * gx) / tot - 2.5 * math.cos(theta)
    y = np.sum(c * gy) / tot - 2.5 * math.sin(theta)
    cmd = baselines.centre_of_gravity(jnp.asarray(retinas), config=CFG)  # the batch program of the test above
    np.testing.assert_allclose([cmd.x[2], cmd.y[2], cmd.theta[2]], [x, y, theta], atol=1e-3)


def test_principal_axis_on_bar_points_along_it():
    cmd = baselines.principal_axis(jnp.asarray(_bar(0.3)[None].astype(np.float32)), config=CFG)
    # fingers along the bar's long axis (0.3 or 0.3 + pi); of the two, the one nearer the start pose (pi)
    assert abs(math.cos(float(cmd.theta[0]) - (0.3 + math.pi))) > 0.999
    sx = float(cmd.x[0]) + 2.5 * math.cos(float(cmd.theta[0]))
    sy = float(cmd.y[0]) + 2.5 * math.sin(float(cmd.theta[0]))
    np.testing.assert_allclose([sx, sy], [25.0, 25.0], atol=1e-3)


def _run(args, env=None, timeout=600):
    e = dict(os.environ, **(env or {}))
    e["PYTHONPATH"] = ROOT + os.pathsep + e.get("PYTHONPATH", "")
    p = subprocess.run([sys.executable] + args, cwd=ROOT, env=e, capture_output=True, text=True, timeout=timeout)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    return p


@pytest.mark.slow
def test_success_program_tiny(tmp_path):
    out = tmp_path / "success.json"
    _run(["-m", "bench.success", "--tiny", "--json", str(out), "--workers", "1"])
    r = json.loads(out.read_text())
    for k in ("machine", "engine", "n_per_family", "families", "compute", "summary", "targets"):
        assert k in r, k
    assert set(r["families"]) == {"bar", "too_wide", "two"}
    for m in baselines.METHODS:
        row = r["families"]["two"][m]
        for k in ("soundness", "success", "between", "empty_slot", "seconds_per_grasp"):
            assert 0 <= row[k] <= 1 or k == "seconds_per_grasp", (m, k)
        assert r["compute"][m]["flops_per_grasp"] is None or r["compute"][m]["flops_per_grasp"] > 0
    assert "direct_search_flops_per_grasp" in r["compute"]["exhaustive"]
    assert (tmp_path / "success.png").exists()


@pytest.mark.slow
def test_trials_program_tiny(tmp_path):
    out = tmp_path / "trials.json"
    _run(["-m", "bench.trials", "--tiny", "--json", str(out), "--workers", "1"])
    r = json.loads(out.read_text())
    row = r["batches"]["8"]
    for k in ("compile_s", "run_s", "trials_per_s", "peak_host_mb"):
        assert k in row["mjx"], k
    for k in ("native_1thread", "native_mt", "mjx_over_native_mt", "agreement_mjx_native"):
        assert k in row, k
    assert "verdict" in r["summary"]
    assert (tmp_path / "trials.png").exists()


_SHARDED = r"""
import os, json, numpy as np, jax
jax.config.update("jax_compilation_cache_dir", os.path.expanduser("~/.cache/tectum-jax"))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
import sys
import tectum
from bench import _trials
from tectum.sim.trials import TrialConfig
cfg = TrialConfig()
assert len(jax.devices()) == 2, jax.devices()
objs = [s.polygons for s in _trials.generate("bar", 4, seed=3) + _trials.generate("two", 4, seed=3)]
cmd = tectum.GraspCommand(**{k: np.asarray(v) for k, v in json.loads(sys.argv[1]).items()})
two = _trials.run(objs, cmd, cfg)
print(json.dumps({"success": two.success.tolist(), "lift": two.lift.tolist(), "n": len(objs)}))
"""


@pytest.mark.slow
def test_mjx_batch_sharded_over_two_devices_matches_unsharded():
    # the reflex's commands and the unsharded trials come from this process (programs the suite compiles
    # anyway), the sharded trials from a process with two host devices
    from bench import _trials
    from tectum.sim.trials import TrialConfig
    sc = _trials.generate("bar", 4, seed=3) + _trials.generate("two", 4, seed=3)
    cmd = jax.tree_util.tree_map(np.asarray, tectum.reflex(np.stack([s.retina for s in sc]).astype(np.float32)))
    one = _trials.run([s.polygons for s in sc], cmd, TrialConfig(), devices=jax.devices()[:1])
    cmd = json.dumps({k: np.asarray(v).tolist() for k, v in cmd._asdict().items()})
    p = _run(["-c", _SHARDED, cmd], env={"XLA_FLAGS": "--xla_force_host_platform_device_count=2"})
    r = json.loads(p.stdout.strip().splitlines()[-1])
    assert r["n"] == 8
    assert r["success"] == one.success.tolist()
    assert np.nanmax(np.abs(np.asarray(r["lift"], float) - one.lift)) <= LIFT_TOL


def test_fit_before_refuses_a_commit_not_in_the_history():
    from bench import fit

    with pytest.raises(SystemExit, match="not in this repository's history"):
        fit.before([2], 1, commit="0" * 40)


@pytest.mark.slow
def test_fit_before_runs_both_trees_and_removes_its_worktree():
    """``bench.fit before`` against this checkout's own HEAD: both workers answer every round, and the
    temporary worktree is gone afterwards (no timing is asserted: timings live in the benchmarks)."""
    from bench import fit

    root = os.path.dirname(os.path.dirname(os.path.abspath(fit.__file__)))
    if subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True).returncode != 0:
        pytest.skip("not a git checkout")
    trees = lambda: subprocess.run(["git", "worktree", "list"], cwd=root, capture_output=True, text=True).stdout
    had = trees()
    r = fit.before([2], 2, commit="HEAD")
    assert set(r["per_scene_s"]) == {"here", "before"}
    assert all(v["2"] > 0 for v in r["per_scene_s"].values())
    assert r["ratio"]["2"] > 0 and r["bound"] == 1.5
    assert trees() == had


@pytest.mark.slow
def test_sensor_sweep_judges_an_object_the_trials_cannot_model_but_does_not_try_it(tmp_path, monkeypatch):
    """``bench.success --sensors`` on a real split whose third object carries a sliver under what the
    simulated world resolves: every object is judged for soundness, the sliver's object is not tried
    (its trial would refuse the whole batch, as it did on urdf_train's 128), and the JSON names it."""
    import shapely

    from bench import success
    from tectum import rasterise
    from tectum.sim import objects as so

    def obj(name, rings):
        shape = shapely.unary_union([shapely.Polygon(r) for r in rings])
        return so.RealObject(name=name, split="urdf_train", polygons=[np.asarray(r, float) for r in rings], holes=[],
                             shape=shape, retina=np.asarray(rasterise([np.asarray(r, float) for r in rings], (50, 50))),
                             height=3.0, mass=0.1, pose_probability=1.0, yaw=0.0, offset=np.zeros(2), cell=1.0,
                             scale=1.0)

    box = lambda x0, y0, w, h: [[x0, y0], [x0 + w, y0], [x0 + w, y0 + h], [x0, y0 + h]]
    sliver = [[34.0, 24.0], [34.05, 24.0], [34.05, 24.8], [34.0, 24.8]]
    objs = [obj("a", [box(23, 20, 3, 10)]), obj("b", [box(20, 23, 10, 3.5)]), obj("c", [box(23, 20, 3, 10), sliver])]
    monkeypatch.setattr(so, "load", lambda split, n, seed=0: objs[:n])
    out = tmp_path / "sensors.json"
    success.main(["--sensors", "--families", "urdf_train", "--n", "3", "--no-raw", "--json", str(out), "--workers", "1"])
    r = json.loads(out.read_text())["families"]["urdf_train"]
    assert r["n"] == 3 and r["n_trials"] == 2
    assert [t["name"] for t in r["not_tried"]] == ["c"] and "resolve" in r["not_tried"][0]["reason"]
    clean = r["clean"]["adapted"]
    assert clean["soundness"] in (0.0, 1 / 3, 2 / 3, 1.0)  # over all three objects
    assert clean["success"] in (0.0, 0.5, 1.0)  # over the two tried
    perturbed = (v for k, v in r.items() if k not in ("n", "n_trials", "not_tried", "clean"))
    assert all("success" in cell["adapted"] for levels in perturbed for cell in levels.values())


def test_scene_sets_drawn_in_workers_are_the_serial_ones():
    from bench import _trials
    sets = [("bar", 5, 3), ("three", 70, 4)]  # the second spans two blocks (block 64)
    serial = [s for f, n, seed in sets for s in _trials.generate(f, n, seed)]
    spread = _trials.generate_sets(sets, workers=2)
    assert len(spread) == len(serial) == 75
    for a, b in zip(serial, spread):
        np.testing.assert_array_equal(a.retina, b.retina)
        assert len(a.polygons) == len(b.polygons)
        for p, q in zip(a.polygons, b.polygons):
            np.testing.assert_array_equal(p, q)
