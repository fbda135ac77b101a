"""tectum.sim: scenes, and grasp trials for the tectum reflex in MuJoCo MJX with native MuJoCo as the
referee (the repository's ``sim/`` folder, installed as ``tectum.sim``).

``tectum.sim.scenes`` needs no MuJoCo; the trial names below import it on first use.
"""
from . import scenes

_TRIALS = ("grasp_trials", "prepare", "run", "outcome", "TrialConfig", "TrialResult", "TrialSetup", "RawTrials")
__all__ = list(_TRIALS) + ["scenes"]


def __getattr__(name):
    if name in _TRIALS:
        from . import trials
        return getattr(trials, name)
    raise AttributeError(f"module 'tectum.sim' has no attribute {name!r}")
