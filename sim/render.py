"""Pictures of a grasp trial: PNG frames (before, grasp, lift) and an animated GIF, rendered offscreen.

The trial is replayed in native MuJoCo on the very model, state and controls of
``tectum.sim.trials.prepare`` (the referee engine; MJX agrees with it on 95-98% of trials,
docs/measurements.md), recording every state, and drawn by ``mujoco.Renderer``.

Headless rendering: EGL, chosen by ``MUJOCO_GL=egl``, which ``tectum.sim`` sets before MuJoCo is first
imported when there is no display and the user chose no backend (see ``tectum.sim``). Mesa serves EGL
without a GPU or a screen (surfaceless platform, llvmpipe software rasteriser); Debian/Ubuntu packages:
``libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0`` (``setup.sh`` installs them).
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import NamedTuple

import mujoco
import numpy as np

from . import trials, world
from .trials import TrialConfig

__all__ = ["Trajectory", "simulate", "render", "key_frames", "save", "KEY_FRAMES"]

KEY_FRAMES = ("before", "grasp", "lift")
_TABLE_RGBA = (0.86, 0.84, 0.80, 1.0)
_HAND_RGBA = (0.95, 0.55, 0.15, 1.0)
_OBJECT_RGBA = ((0.75, 0.15, 0.15, 1.0), (0.15, 0.35, 0.75, 1.0), (0.2, 0.6, 0.25, 1.0))


def _renderer(model, height, width):
    try:
        return mujoco.Renderer(model, height, width)
    except Exception as e:  # no GL context: MuJoCo raises several types here, all of them a setup fault
        raise RuntimeError(f"cannot render (MUJOCO_GL={os.environ.get('MUJOCO_GL')!r}): with no display, "
                           "set MUJOCO_GL=egl before mujoco is first imported (importing tectum.sim first does "
                           "it) and install EGL (apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri "
                           f"libopengl0), or MUJOCO_GL=osmesa: {type(e).__name__}: {e}") from None


class Trajectory(NamedTuple):
    """A replayed trial. model: the trial's ``MjModel``; qpos: ``[n_steps + 1, nq]`` states from the
    start; object_z: ``[n_steps + 1, n_objects]`` each object's height above its start, cm;
    phases: step index of each of ``KEY_FRAMES``; command: ``(x, y, theta, width)``; objects: the
    polygons."""
    model: mujoco.MjModel
    qpos: np.ndarray
    object_z: np.ndarray
    phases: dict
    command: np.ndarray
    objects: list


def simulate(objects, command, config: TrialConfig = TrialConfig(), levels=None) -> Trajectory:
    """Replay one grasp trial in native MuJoCo, keeping every state.

    Args:
      objects: list of CCW polygons ``[m, 2]`` (retina units = cm), as for ``sim.grasp_trials``.
      command: ``(x, y, theta, width)`` in cm and radians, or a ``GraspCommand`` of scalars.
      config: ``TrialConfig``.
      levels: ``(base, top)`` cm per object, as ``sim.trials.prepare``'s (stacked bodies, true heights);
        a command may then carry its grasp height (``(..., z)`` or a ``tectum.HeightCommand``).
    Returns:
      ``Trajectory``.
    Raises:
      ValueError: bad objects (as ``grasp_trials``) or a command the hand cannot take.
    """
    rows = command if hasattr(command, "theta") else np.asarray(command, np.float64).reshape(1, -1)
    setup = trials.prepare([objects], rows, config, levels=None if levels is None else [levels])
    if not setup.attempted[0]:
        raise ValueError(f"command {tuple(setup.commands[0])} is declined (valid=False), not finite or its "
                         f"width is outside (0, {config.max_opening}]")
    # the very model, state and controls grasp_trials steps (boxes cut along the grip)
    model, qpos0, ctrl, polys = setup.models[0], setup.qpos[0], setup.ctrl[0], setup.objects[0]
    data = mujoco.MjData(model)
    data.qpos[:] = qpos0
    data.ctrl[:] = ctrl[0]
    mujoco.mj_forward(model, data)
    qpos = [data.qpos.copy()]
    for u in ctrl:
        data.ctrl[:] = u
        mujoco.mj_step(model, data)
        qpos.append(data.qpos.copy())
    qpos = np.asarray(qpos)
    z = 6 + 7 * np.arange(len(polys)) + 2
    object_z = (qpos[:, z] - qpos[:1, z]) / world.CM
    closed = config.steps_descend + config.steps_settle + config.steps_close
    phases = {"before": 0, "grasp": closed, "lift": config.n_steps}
    return Trajectory(model, qpos, object_z, phases, setup.commands[0], polys)


def _colour(model, n_objects):
    """Colours for the picture; feet and the padding's parked boxes are hidden."""
    rgba = model.geom_rgba
    for g in range(model.ngeom):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or ""
        if name == "table":
            rgba[g] = _TABLE_RGBA
        elif name in ("palm", "left", "right"):
            rgba[g] = _HAND_RGBA
        elif name.startswith("obj"):
            i = int(name[3:name.index("_")])
            used = i < n_objects and "_box" in name and model.geom_pos[g, 2] > -1.0
            rgba[g] = _OBJECT_RGBA[i % len(_OBJECT_RGBA)] if used else (0, 0, 0, 0)


def _camera(traj, distance, elevation):
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    centre = np.mean([p.mean(0) for p in traj.objects], 0) * world.CM
    cam.lookat[:] = [centre[0], centre[1], 0.06]  # between the table and the lifted object
    cam.distance = distance
    cam.elevation = elevation
    # from the fingertips' side and a little across: the object in front of the hand, both fingers seen
    cam.azimuth = np.degrees(traj.command[2]) + 130.0
    return cam


def render(traj: Trajectory, steps=None, width: int = 320, height: int = 240, distance: float = 0.33,
           elevation: float = -30.0) -> np.ndarray:
    """Frames ``[n, height, width, 3]`` (uint8) of ``traj`` at ``steps`` (default: every 4th step and
    the last), from a camera looking at the objects obliquely to the hand's approach."""
    model = traj.model
    _colour(model, len(traj.objects))
    model.vis.headlight.ambient[:] = 0.45  # the model has no lights of its own
    model.vis.headlight.diffuse[:] = 0.6
    if steps is None:
        steps = list(range(0, len(traj.qpos), 4)) + ([len(traj.qpos) - 1] if (len(traj.qpos) - 1) % 4 else [])
    data = mujoco.MjData(model)
    cam = _camera(traj, distance, elevation)
    renderer = _renderer(model, height, width)
    try:
        out = []
        for t in steps:
            data.qpos[:] = traj.qpos[t]
            mujoco.mj_forward(model, data)
            renderer.update_scene(data, camera=cam)
            out.append(renderer.render().copy())
    finally:
        renderer.close()
    return np.stack(out)


def key_frames(traj: Trajectory, **kw) -> dict:
    """``{"before", "grasp", "lift"}`` -> frame ``[height, width, 3]`` uint8."""
    imgs = render(traj, [traj.phases[k] for k in KEY_FRAMES], **kw)
    return dict(zip(KEY_FRAMES, imgs))


def save(objects, command, out_stem, config: TrialConfig = TrialConfig(), every: int = 4, levels=None,
         frame_ms: int = 40, **kw) -> dict:
    """Replay and render one trial: ``{stem}_before.png``, ``{stem}_grasp.png``, ``{stem}_lift.png``
    and the animated ``{stem}.gif`` (every ``every``-th step, ``frame_ms`` per frame, the last frame
    held).

    Returns:
      ``{"before": path, "grasp": path, "lift": path, "gif": path, "lift_cm": the most-lifted
      object's final rise}``.
    """
    from PIL import Image

    traj = simulate(objects, command, config, levels)
    stem = Path(out_stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    keys = [traj.phases[k] for k in KEY_FRAMES]
    steps = sorted(set(range(0, len(traj.qpos), every)) | set(keys))
    imgs = render(traj, steps, **kw)
    out = {}
    for k, t in zip(KEY_FRAMES, keys):
        out[k] = str(stem.with_name(f"{stem.name}_{k}.png"))
        Image.fromarray(imgs[steps.index(t)]).save(out[k])
    frames = [Image.fromarray(f) for f in imgs]
    durations = [frame_ms] * (len(frames) - 1) + [1000]
    out["gif"] = str(stem.with_name(f"{stem.name}.gif"))
    frames[0].save(out["gif"], save_all=True, append_images=frames[1:], duration=durations, loop=0)
    out["lift_cm"] = float(traj.object_z[-1].max())
    return out
