"""The paper's serial organisation (``tectum.serial``) against the parallel sheets (``tectum.reflex``).

The serial reflex is the oracle of the parallel one and its speed baseline: the same command on the
paper's scenes and on seeded random scenes of every family, lists that hold only firing cells and
agree with the dense maps cell by cell, and a cost that follows the active cells, not the retina.
"""
import math
import tracemalloc

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import tectum
from tectum.sim import scenes
from tectum import paper, serial

from conftest import reflex_in_passes

CONFIG = tectum.ReflexConfig()
FAMILIES = (*scenes.GRASPABLE, "two", "three", "too_wide")
N_PER_FAMILY = 17  # 12 families: 204 random scenes for the agreement rate
N_STRICT = 3  # the first scenes of each family must agree one by one
SEED = 2024
POS_TOL = 0.05  # retina units, for x, y and width
THETA_TOL = math.radians(0.5)
MIN_AGREEMENT = 0.98
MAP_TOL = {"a": 1e-6, "b": 1e-6, "d": 1e-6, "e": 1e-6, "c": 1e-7}  # float32 sheets, absolute


def agree(par, ser) -> bool:
    """Same ``valid``; where valid, the same command within the tolerances."""
    if bool(par.valid) != bool(ser.valid):
        return False
    if not ser.valid:
        return True
    turn = abs((float(par.theta) - ser.theta + math.pi) % (2 * math.pi) - math.pi)
    return (abs(float(par.x) - ser.x) <= POS_TOL and abs(float(par.y) - ser.y) <= POS_TOL
            and abs(float(par.width) - ser.width) <= POS_TOL and turn <= THETA_TOL)


def _random_scenes():
    return {f"{family}/{n}": s.retina.astype(np.float32)
            for family in FAMILIES for n, s in enumerate(scenes.generate(family, N_PER_FAMILY, seed=SEED))}


@pytest.mark.parametrize("name", sorted(paper.SCENES))
def test_paper_scene_serial_equals_parallel(name):
    retina = paper.retina(name)
    par, ser = tectum.reflex(retina, CONFIG), serial.reflex(retina, CONFIG)
    assert ser.valid, name
    assert agree(par, ser), (par, ser)


def test_random_scenes_serial_equals_parallel():
    """Every random scene through the parallel reflex, 32 a call (``conftest.reflex_in_passes``: the
    suite's batch-32 program): the first ``N_STRICT`` of each family agree one by one, and all of them
    at least ``MIN_AGREEMENT``."""
    named = _random_scenes()
    par = reflex_in_passes(np.stack(list(named.values())), CONFIG)
    par = [tectum.GraspCommand(*(np.asarray(v)[n] for v in par)) for n in range(len(named))]
    ok = {name: agree(p, serial.reflex(r, CONFIG)) for p, (name, r) in zip(par, named.items())}
    strict = [f"{f}/{n}" for f in FAMILIES for n in range(N_STRICT)]
    assert all(ok[name] for name in strict), [name for name in strict if not ok[name]]
    rate = np.mean(list(ok.values()))
    assert rate >= MIN_AGREEMENT, f"serial and parallel agree on {rate:.1%} of {len(ok)} scenes"


def test_empty_retina_is_invalid_in_both():
    empty = np.zeros((50, 50), np.float32)
    assert not bool(tectum.reflex(empty, CONFIG).valid) and not serial.reflex(empty, CONFIG).valid
    s = serial.sheets(empty, CONFIG)
    assert len(s.a) == len(s.b) == len(s.d) == len(s.e) == len(s.c) == len(s.regions) == 0
    assert s.zero_regions == CONFIG.n_orient * 50 * 50


def test_non_finite_retina_is_invalid():
    r = paper.retina("fig4")
    r[3, 4] = np.nan
    assert not serial.reflex(r, CONFIG).valid
    assert not bool(tectum.reflex(r, CONFIG).valid)


def test_bad_shape_raises():
    with pytest.raises(ValueError, match="one retina"):
        serial.reflex(np.zeros((2, 50, 50), np.float32))


def _dense(cells, shape):
    out = np.zeros(shape)
    index = (cells["k"], cells["i"], cells["j"])
    if "opening" in cells.dtype.names:
        index = (cells["opening"],) + index
    out[index] = cells["excitation"]
    return out


@pytest.mark.parametrize("name", sorted(paper.SCENES))
def test_lists_hold_only_firing_cells_and_match_the_sheets(name):
    retina = paper.retina(name)
    s = serial.sheets(retina, CONFIG)
    p = tectum.sheets(retina, CONFIG)
    for field, tol in MAP_TOL.items():
        cells, dense = getattr(s, field), np.asarray(getattr(p, field))
        assert len(cells) > 0 and np.all(cells["excitation"] > 0), field
        key = [cells[f] for f in ("opening", "k", "i", "j") if f in cells.dtype.names]
        assert len(np.unique(np.stack(key), axis=1).T) == len(cells), f"{field}: a cell listed twice"
        assert np.max(np.abs(_dense(cells, dense.shape) - dense)) <= tol, field
    assert np.all(s.regions["excitation"] > 0)
    regions = _dense(s.regions, p.regions.shape)
    np.testing.assert_allclose(regions, np.asarray(p.regions), atol=1e-7)
    winner = np.full(p.winner.shape, s.zero_winner)
    winner[s.regions["k"], s.regions["i"], s.regions["j"]] = s.regions["winner"]
    assert math.isclose(winner.sum(), 1.0, rel_tol=1e-9)
    np.testing.assert_allclose(winner, np.asarray(p.winner), atol=1e-4)
    membership = np.asarray(p.membership)[s.c["k"], s.c["i"], s.c["j"]]
    np.testing.assert_allclose(s.membership, membership, atol=1e-4)


def test_numpy_footprint_matches_hand_footprint():
    retina = paper.retina("fig5")
    rng = np.random.default_rng(0)
    n = 50
    cmds = tectum.GraspCommand(*rng.uniform([15, 15, -math.pi, 0.5, 0, 1], [35, 35, math.pi, 5, 0, 1], (n, 6)).T)
    theirs = jax.jit(jax.vmap(tectum.hand.footprint, (None, 0)))(jnp.asarray(retina), jax.tree_util.tree_map(jnp.float32, cmds))
    for m in range(n):
        mine = serial.footprint(retina, tectum.GraspCommand(*(float(v[m]) for v in cmds)))
        np.testing.assert_allclose(mine, [float(v[m]) for v in theirs], atol=1e-4)
    assert sum(serial.sound(retina, tectum.GraspCommand(*(float(v[m]) for v in cmds))) for m in range(n)) \
        == int(jnp.sum(jax.vmap(tectum.hand.clear, (None, 0, None))(jnp.asarray(retina), cmds, CONFIG)))


def test_no_dense_maps_cost_follows_active_cells():
    """The same object on a 50 x 50 and on a 4000 x 4000 retina (start pose and reach bias moved
    with it): the same command, shifted, and the big retina's peak memory exceeds the small one's by
    less than one byte per square. A single float32 map of one orientation would be four. The tectal
    lists are what is measured: the retina's adaptation (a dense stage of the retina's own, before
    them) is off."""
    small = paper.retina("fig5")
    peaks, commands = [], []
    for side in (50, 4000):
        offset = (side - 50) // 2
        retina = np.zeros((side, side), np.float32)
        retina[offset:offset + 50, offset:offset + 50] = small
        cfg = CONFIG.replace(start_pose=(50.0 + offset, 25.0 + offset, math.pi), bias_reach=side / 50,
                             adapt=False)
        tracemalloc.start()
        cmd = serial.reflex(retina, cfg)
        peaks.append(tracemalloc.get_traced_memory()[1])
        tracemalloc.stop()
        commands.append(cmd._replace(x=cmd.x - offset, y=cmd.y - offset))
    assert peaks[1] - peaks[0] < 4000 * 4000, peaks
    for u, v in zip(commands[0], commands[1]):
        assert u == pytest.approx(v, abs=1e-6)
