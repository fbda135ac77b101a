"""sim: grasp trials for the tectum reflex in MuJoCo MJX, with native MuJoCo as the referee."""
from sim import scenes

__all__ = ["scenes"]
