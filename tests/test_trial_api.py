"""The staged trial API (``prepare -> run -> outcome``) against the results of ``grasp_trials`` before
it existed, and every caller (``grasp_trials``, ``bench._trials.run``, ``sim.render.simulate``)
against it.

``tests/data/trials_before_staged_api.json`` holds native-MuJoCo results on 15 fixed trials (known
grasps, empty air, palm on top, a non-finite command, and the reflex's commands on 10 scenes of five
families, two of them declined), written by ``tests/data/make_trials_before.py`` at commit c63a61c, the
last before the staged API. Native MuJoCo is deterministic, so success must match exactly and lift to
``LIFT_TOL``; a trial that is not attempted is no longer simulated at all (its lift was the -0.002 cm
of settling, now 0). One number was re-measured since: trial 8's lift (a "two" scene), 9.915 -> 9.912
cm, when ``sim.world.feet`` began keeping the centre of mass ``FOOT_MARGIN`` inside an object's feet
(one of its objects' feet moved; success and gap unchanged).
"""
import json
from pathlib import Path

import numpy as np
import pytest

import tectum
from tectum.sim import render, trials
from tectum.sim.trials import TrialConfig

BEFORE = json.loads((Path(__file__).parent / "data" / "trials_before_staged_api.json").read_text())
LIFT_TOL = 1e-3  # cm: native MuJoCo against itself, another build of the same model
GAP_TOL = 1e-3


def _inputs():
    objects = [[np.asarray(p) for p in o] for o in BEFORE["objects"]]
    rows = np.asarray(BEFORE["commands"], float)
    valid = np.asarray(BEFORE["valid"], bool)
    cmd = tectum.GraspCommand(*(rows[:, k] for k in range(4)), np.ones(len(rows)), valid)
    return objects, cmd


@pytest.fixture(scope="module")
def staged():
    objects, cmd = _inputs()
    setup = trials.prepare(objects, cmd)
    return setup, trials.outcome(setup, trials.run(setup, "native"))


def test_staged_native_equals_the_results_before(staged):
    setup, r = staged
    att = np.asarray(BEFORE["attempted"])
    np.testing.assert_array_equal(r.attempted, att)
    np.testing.assert_array_equal(r.success, BEFORE["success"])
    np.testing.assert_allclose(r.lift[att], np.asarray(BEFORE["lift"])[att], atol=LIFT_TOL)
    np.testing.assert_allclose(r.gap[att], np.asarray(BEFORE["gap"])[att], atol=GAP_TOL)
    np.testing.assert_array_equal(r.blocked[att], np.asarray(BEFORE["blocked"])[att])


def test_declined_commands_are_never_built_nor_stepped(staged):
    setup, r = staged
    valid = np.asarray(BEFORE["valid"], bool)
    assert not setup.attempted[~valid].any()
    assert len(setup.models) == len(setup.index) == setup.attempted.sum() == len(setup.qpos)
    assert np.array_equal(setup.index, np.flatnonzero(setup.attempted))
    assert not r.success[~setup.attempted].any() and (r.lift[~setup.attempted] == 0).all()


def test_grasp_trials_is_the_three_stages(staged):
    _, r = staged
    objects, cmd = _inputs()
    again = trials.grasp_trials(objects, cmd, engine="native")
    for f in trials.TrialResult._fields:
        np.testing.assert_array_equal(getattr(again, f), getattr(r, f))


def test_bench_run_equals_the_staged_api(staged):
    from bench import _trials

    _, r = staged
    objects, cmd = _inputs()
    b = _trials.run(objects, cmd, engine="native", workers=1)
    np.testing.assert_array_equal(b.success, r.success)
    np.testing.assert_allclose(b.lift, r.lift, atol=LIFT_TOL)


def test_render_replays_the_staged_trial(staged):
    setup, r = staged
    k = int(setup.index[0])
    traj = render.simulate(setup.objects[k], setup.commands[k])
    assert traj.object_z[-1].max() == pytest.approx(r.lift[k], abs=0.05)
    with pytest.raises(ValueError, match="declined"):
        objects, cmd = _inputs()
        j = int(np.flatnonzero(~np.asarray(BEFORE["valid"]))[0])
        render.simulate(objects[j], tectum.GraspCommand(*(np.asarray(v)[j:j + 1] for v in cmd)))


def test_nothing_attempted_gives_a_result_without_stepping():
    objects, cmd = _inputs()
    declined = cmd._replace(valid=np.zeros(len(objects), bool))
    setup = trials.prepare(objects, declined)
    assert setup.models == [] and setup.qpos.shape[0] == 0
    r = trials.outcome(setup, trials.run(setup, "mjx"))
    assert not r.attempted.any() and not r.success.any()
    assert np.isfinite(r.object_pose).all()


@pytest.mark.slow
def test_staged_mjx_on_a_tiny_batch_agrees_with_native(staged):
    setup, native = staged
    sub = [int(i) for i in setup.index[:4]]
    objects, cmd = _inputs()
    s2 = trials.prepare([objects[i] for i in sub], np.asarray(BEFORE["commands"])[sub])
    r = trials.outcome(s2, trials.run(s2, "mjx"))
    assert np.mean(r.success == native.success[sub]) >= 0.75


@pytest.mark.slow
def test_an_overflowed_trial_is_stepped_again_at_the_larger_budget():
    """On curved objects a sound grasp can bring more hand-box pairs within 1 mm than MJX's
    ``max_geom_pairs`` = 8 (two of these eight ellipses). ``run`` steps those trials again with
    ``retry_geom_pairs`` = 24 and marks them ``retried``: their outcome is then that of the larger
    budget from the start, and every trial's success is native MuJoCo's. Without the second pass the
    overflowed trials are unstable failures."""
    import jax

    from tectum.sim import scenes

    sc = scenes.generate("ellipse", 8, seed=0)
    sc = sc[4:5] + sc[:4] + sc[5:]  # an overflowing trial first: the program pads its batch with copies of it
    objs = [s.polygons for s in sc]
    cmd = tectum.reflex(np.stack([s.retina for s in sc]).astype(np.float32))
    setup = trials.prepare(objs, cmd)
    cfg = setup.config
    never = setup._replace(config=cfg.replace(retry_geom_pairs=0))  # the first pass alone
    r0 = trials.outcome(never, trials.run(never, "mjx"))
    first = r0.overflow[setup.index]
    assert first.sum() >= 1 and not r0.retried.any()
    k = setup.index[first]
    assert not r0.stable[k].any() and not r0.success[k].any()
    r = trials.outcome(setup, trials.run(setup, "mjx"))
    np.testing.assert_array_equal(r.retried[setup.index], first)
    assert not r.overflow.any() and r.stable.all()
    native = trials.outcome(setup, trials.run(setup, "native"))
    np.testing.assert_array_equal(r.success, native.success)
    wide = setup._replace(config=cfg.replace(max_geom_pairs=cfg.retry_geom_pairs, retry_geom_pairs=0,
                                             map_batch=min(cfg.map_batch, cfg.retry_batch)))
    r24 = trials.outcome(wide, trials.run(wide, "mjx"))
    np.testing.assert_array_equal(r.success[k], r24.success[k])
    np.testing.assert_allclose(r.lift[k], r24.lift[k], atol=1e-5)
    program, args = trials.mjx_program(setup)  # the first pass's padded outputs, as a benchmark times them
    padded = program(*args)
    assert len(padded.overflow) > len(setup.index) and padded.overflow[len(setup.index):].all()
    again = trials.outcome(setup, trials.retry(setup, padded))
    np.testing.assert_array_equal(again.success, r.success)
    np.testing.assert_array_equal(again.retried, r.retried)

    class Elsewhere:  # a device of another process: in a run over several, each steps its own overflows
        process_index = jax.process_index() + 1
    spread = trials.outcome(setup, trials.retry(setup, padded, devices=[jax.local_devices()[0], Elsewhere()]))
    np.testing.assert_array_equal(spread.success, r.success)
    np.testing.assert_array_equal(spread.retried, r.retried)
