"""Bad input at the public boundary: each edge found by probing (issue 9) gets a clear error or the right
answer. The hand is defined once (``tectum.hand.Hand``) and keys the caches whole."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import tectum
from tectum import Hand, ReflexConfig, paper, serial
from tectum.hand import rect_polygon
from tectum.raster import rasterise
from tectum.sim import trials
from tectum.sim.trials import TrialConfig

from conftest import BAR, BAR_GRASP, POS_TOL, bar

CFG = ReflexConfig()
GRASPABLE = rasterise([bar()], (50, 50)).astype(np.float32)  # a 12 x 2 bar: the reflex grasps it


# --- the hand ------------------------------------------------------------------------------------

def test_one_hand_read_by_every_config():
    hand = Hand(max_opening=6.0)
    cfg, tcfg = ReflexConfig(hand=hand), TrialConfig(hand=hand)
    assert cfg.max_opening == tcfg.max_opening == 6.0 and cfg.finger_length == tcfg.finger_length == 5.0
    assert Hand().finger_depth == 4.0
    assert hash(Hand(5, 5, 1, 4)) == hash(Hand()) and Hand(5, 5, 1, 4) == Hand()  # one cache key
    assert CFG.replace(max_opening=6.0).hand == hand  # replace routes the hand's fields into it
    with pytest.raises(AttributeError):
        cfg.max_opening = 3.0  # read-only


def test_the_old_loose_hand_fields_fail_with_a_message():
    with pytest.raises(TypeError, match=r"hand=Hand\(max_opening"):
        ReflexConfig(max_opening=7.0)
    with pytest.raises(TypeError, match="Hand"):
        ReflexConfig(hand=5.0)


@pytest.mark.parametrize("bad", [dict(max_opening=math.inf), dict(finger_length=0.0), dict(finger_width=-1.0),
                                 dict(finger_depth=math.nan), dict(max_opening="5")])
def test_a_hand_is_positive_and_finite(bad):
    with pytest.raises((ValueError, TypeError), match="Hand"):
        Hand(**bad)


# --- the reflex's parameters -----------------------------------------------------------------------

@pytest.mark.parametrize("bad", [dict(temperature=-0.1), dict(inhibition=-1.0), dict(bias_turn=math.nan),
                                 dict(bias_reach=-2.0), dict(clearance=-0.5), dict(min_strength=-1.0),
                                 dict(temperature=jnp.array([0.1, -0.1]))])
def test_gains_outside_their_domain_are_rejected(bad):
    with pytest.raises(ValueError, match="must be finite and >= 0"):
        ReflexConfig(**bad)


@pytest.mark.parametrize("pose", [np.zeros((3, 3)), np.zeros((2, 3)), (1.0, 2.0), (50.0, math.nan, 0.0)])
def test_start_pose_is_one_pose(pose):
    with pytest.raises(ValueError, match=r"start_pose is one finite \(x, y, theta\)"):
        ReflexConfig(start_pose=pose)


def test_traced_parameters_pass_unchecked():
    temps = jnp.array([0.0, 0.002, 0.01])
    swept = jax.vmap(lambda t: tectum.reflex(GRASPABLE, CFG.replace(temperature=t)).valid)(temps)
    assert np.asarray(swept).all()


def test_zero_temperature_is_the_hard_winner_take_all():
    """The docstring's limit, taken: no NaN, the winner one-hot on the strongest region (or shared among
    tied ones), and the command of a cold soft choice."""
    s = tectum.sheets(GRASPABLE, CFG.replace(temperature=0.0))
    win, reg = np.asarray(s.winner), np.asarray(s.regions)
    assert np.isfinite(win).all() and win.sum() == pytest.approx(1.0, abs=1e-6)
    top = reg == reg.max()
    np.testing.assert_allclose(win[top], 1.0 / top.sum(), rtol=1e-5)
    assert (win[~top] == 0).all()
    hard, cold = tectum.reflex(GRASPABLE, CFG.replace(temperature=0.0)), tectum.reflex(GRASPABLE, CFG.replace(temperature=1e-7))
    assert bool(hard.valid) and bool(s.command.valid)
    for f in ("x", "y", "theta", "width"):
        assert float(getattr(hard, f)) == pytest.approx(float(getattr(cold, f)), abs=POS_TOL)
    assert serial.reflex(GRASPABLE, CFG.replace(temperature=0.0)).valid


# --- retinas ------------------------------------------------------------------------------------

def test_a_picture_passed_as_0_255_is_declined_not_read():
    as_uint8 = np.round(GRASPABLE * 255).astype(np.uint8)
    assert bool(tectum.reflex(as_uint8 / 255.0).valid)
    for wrong in (as_uint8, as_uint8.astype(np.float32), GRASPABLE - 0.5):
        assert not bool(tectum.reflex(wrong).valid)
        assert not serial.reflex(np.asarray(wrong)).valid
    batch = tectum.reflex(np.stack([GRASPABLE, as_uint8.astype(np.float32)]))
    assert np.asarray(batch.valid).tolist() == [True, False]  # one bad retina spoils only itself


@pytest.mark.parametrize("far", [1e4, 1e8, 1e12])
def test_rasterise_far_vertices(far):
    square = np.array([[-far, -far], [far, -far], [far, far], [-far, far]])
    np.testing.assert_array_equal(rasterise([square]), np.ones((50, 50)))
    left = np.array([[-far, -far], [10.5, -far], [10.5, far], [-far, far]])
    right = np.array([[10.5, -far], [far, -far], [far, far], [10.5, far]])
    np.testing.assert_allclose(rasterise([left, right]), np.ones((50, 50)), atol=1e-9)
    diagonal = np.array([[-far, -far], [50 + far, -far], [-far, 50 + far]])  # below x + y = 50
    want = rasterise([np.array([[-100.0, -100.0], [150.0, -100.0], [-100.0, 150.0]])])
    np.testing.assert_allclose(rasterise([diagonal]), want, atol=4 * np.spacing(far))


# --- trials -------------------------------------------------------------------------------------

def test_no_trials_and_a_command_count_that_is_not_the_trial_count():
    with pytest.raises(ValueError, match="no trials"):
        trials.grasp_trials([], [])
    with pytest.raises(ValueError, match="2 commands for 1 trials"):
        trials.prepare([[BAR]], np.array([BAR_GRASP, BAR_GRASP]))
    cmd = tectum.GraspCommand(*(np.ones(3) for _ in range(5)), np.ones(3, bool))
    with pytest.raises(ValueError, match="3 commands for 2 trials"):
        trials.prepare([[BAR], [BAR]], cmd)


@pytest.mark.parametrize("bad", [dict(dt=0.0), dict(map_batch=0), dict(dt=math.inf), dict(steps_close=0),
                                 dict(grip_force=-1.0), dict(min_gap=-0.1)])
def test_trial_config_rejects_what_it_cannot_simulate(bad):
    with pytest.raises(ValueError, match=f"TrialConfig.{next(iter(bad))}"):
        TrialConfig(**bad)


def test_a_hand_with_an_infinite_opening_is_rejected_before_any_simulation():
    with pytest.raises(ValueError, match="Hand.max_opening"):
        TrialConfig(hand=Hand(max_opening=math.inf))


@pytest.mark.parametrize("size", [0.01, 0.1])
def test_an_object_too_small_to_simulate_is_rejected(size):
    speck = rect_polygon(0.0, (25, 25), (0, size, 0, size))
    with pytest.raises(ValueError, match="trial 0: object of .* below the"):
        trials.prepare([[speck]], np.array([BAR_GRASP]))
