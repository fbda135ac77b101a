"""tectum.sim: scenes, and grasp trials for the tectum reflex in MuJoCo MJX with native MuJoCo as the
referee (the repository's ``sim/`` folder, installed as ``tectum.sim``).

``tectum.sim.scenes`` needs no MuJoCo; the trial names below import it on first use.
"""
from . import scenes

__all__ = ["grasp_trials", "TrialConfig", "TrialResult", "scenes"]


def __getattr__(name):
    if name in ("grasp_trials", "TrialConfig", "TrialResult"):
        from . import trials
        return getattr(trials, name)
    raise AttributeError(f"module 'tectum.sim' has no attribute {name!r}")
