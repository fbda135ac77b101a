"""sim: grasp trials for the tectum reflex in MuJoCo MJX, with native MuJoCo as the referee."""
from sim import scenes
from sim.trials import TrialConfig, TrialResult, grasp_trials

__all__ = ["grasp_trials", "TrialConfig", "TrialResult", "scenes"]
