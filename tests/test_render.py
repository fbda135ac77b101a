"""sim.render: a known-good grasp replayed and rendered headless shows the object lifted."""
import math

import numpy as np
import pytest
from PIL import Image

from tectum.sim import render
from tectum.sim.trials import TrialConfig, grasp_trials
from tectum.hand import rect_polygon

from conftest import BAR, BAR_GRASP as GOOD  # tests/test_trials.py: it succeeds
BESIDE = (25.0, 35.0, -math.pi / 2, 3.5)  # fingers close on the table in front of the bar
LIFTED_CM = 5.0  # TrialConfig.success_lift


def _object_mask(img):
    """Pixels of the first object's colour (red; the hand is orange, the table grey)."""
    r, g, b = (img[..., k].astype(int) for k in range(3))
    return (r > 60) & (r > 2 * g) & (r > 2 * b)


def _centroid_row(img):
    rows, _ = np.nonzero(_object_mask(img))
    assert len(rows) > 20, "the object is not in view"
    return rows.mean()


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    return render.save([BAR], GOOD, tmp_path_factory.mktemp("render") / "bar")


def test_replay_lifts_the_object_and_agrees_with_the_trials():
    traj = render.simulate([BAR], GOOD)
    assert traj.qpos.shape[0] == TrialConfig().n_steps + 1
    assert traj.object_z[0, 0] == pytest.approx(0.0, abs=1e-9)
    assert traj.object_z[-1, 0] >= LIFTED_CM
    native = grasp_trials([[BAR]], np.array([GOOD]), engine="native")
    assert native.lift[0] == pytest.approx(traj.object_z[-1, 0], abs=0.05)


def test_pngs_and_gif_are_written(saved):
    for k in render.KEY_FRAMES:
        img = np.asarray(Image.open(saved[k]).convert("RGB"))
        assert img.shape == (240, 320, 3) and img.std() > 5
    with Image.open(saved["gif"]) as gif:
        assert gif.n_frames >= 40
    assert saved["lift_cm"] >= LIFTED_CM


def test_gif_shows_the_object_lifted(saved):
    with Image.open(saved["gif"]) as gif:
        first = np.asarray(gif.convert("RGB"))
        gif.seek(gif.n_frames - 1)
        last = np.asarray(gif.convert("RGB"))
    assert np.abs(first.astype(int) - last.astype(int)).mean() > 1.0  # the frames differ
    # the camera looks down at the table: an object that rises moves up the picture
    assert _centroid_row(first) - _centroid_row(last) > 20


def test_key_frames_differ_and_a_miss_leaves_the_object_down():
    traj = render.simulate([BAR], BESIDE)
    assert traj.object_z[-1, 0] < 0.5
    frames = render.key_frames(traj)
    assert set(frames) == set(render.KEY_FRAMES)
    before, lift = frames["before"], frames["lift"]
    assert np.abs(before.astype(int) - lift.astype(int)).mean() > 0.5  # the hand moved
    assert abs(_centroid_row(before) - _centroid_row(lift)) < 5  # the object did not


@pytest.mark.parametrize("command", [(25, 25, 0.0, 0.0), (25, 25, 0.0, 9.0), (np.nan, 25, 0.0, 3.0)])
def test_bad_command_raises(command):
    with pytest.raises(ValueError, match="command"):
        render.simulate([BAR], command)
