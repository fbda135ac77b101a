"""tectum.sim: scenes, and grasp trials for the tectum reflex in MuJoCo MJX with native MuJoCo as the
referee (the repository's ``sim/`` folder, installed as ``tectum.sim``).

``tectum.sim.scenes`` needs no MuJoCo; the trial names below import it on first use.

Headless rendering: MuJoCo picks its OpenGL backend from ``MUJOCO_GL`` when it is first imported. On a
Linux machine with no display (``DISPLAY`` and ``WAYLAND_DISPLAY`` unset) where the user chose none,
importing ``tectum.sim`` sets ``MUJOCO_GL=egl`` (Mesa serves EGL with no GPU and no screen), so that
``tectum.sim.render`` works; an explicit ``MUJOCO_GL`` is always respected.
"""
import os as _os
import platform as _platform

if (_platform.system() == "Linux" and not _os.environ.get("MUJOCO_GL")
        and not (_os.environ.get("DISPLAY") or _os.environ.get("WAYLAND_DISPLAY"))):
    _os.environ["MUJOCO_GL"] = "egl"

from . import scenes  # noqa: E402  (after MUJOCO_GL: scenes may import MuJoCo one day)

_TRIALS = ("grasp_trials", "prepare", "run", "outcome", "TrialConfig", "TrialResult", "TrialSetup", "RawTrials")
__all__ = list(_TRIALS) + ["scenes"]


def __getattr__(name):
    if name in _TRIALS:
        from . import trials
        return getattr(trials, name)
    raise AttributeError(f"module 'tectum.sim' has no attribute {name!r}")
