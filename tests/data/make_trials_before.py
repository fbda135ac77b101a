"""Before-numbers for the staged trial API (run at the commit before the change)."""
import json, math, sys
import numpy as np, jax
import tectum
from tectum.sim import scenes
from tectum.sim.trials import grasp_trials
from tectum.hand import rect_polygon

BAR = rect_polygon(0.0, (25, 25), (-3, 3, -1, 1))
TILTED = rect_polygon(0.3, (25, 25), (-5, 5, -1, 1))
objs = [[BAR], [TILTED], [BAR], [BAR], [BAR]]
cmds = [(29.5, 25, math.pi, 3.5), (30.5, 26.6, 0.3 + math.pi, 3.0), (40, 40, 0.0, 3.0), (25.5, 25, math.pi / 2, 4.0), (math.nan, 25, 0, 3)]
sc = [s for f in ("bar", "ellipse", "two", "too_wide", "lumpy") for s in scenes.generate(f, 2, seed=5)]
cmd = jax.tree_util.tree_map(np.asarray, tectum.reflex(np.stack([s.retina for s in sc]).astype(np.float32)))
objs += [s.polygons for s in sc]
rows = np.concatenate([np.array(cmds, float), np.stack([cmd.x, cmd.y, cmd.theta, cmd.width], 1).astype(float)])
valid = np.concatenate([np.ones(len(cmds), bool), cmd.valid.astype(bool)])
g = tectum.GraspCommand(*(rows[:, k] for k in range(4)), np.ones(len(rows)), valid)
r = grasp_trials(objs, g, engine="native")
out = {"objects": [[p.tolist() for p in o] for o in objs], "commands": rows.tolist(), "valid": valid.tolist(),
       "success": r.success.tolist(), "lift": np.nan_to_num(r.lift).tolist(), "attempted": r.attempted.tolist(),
       "gap": r.gap.tolist(), "blocked": r.blocked.tolist()}
json.dump(out, open(sys.argv[1], "w"))
print(r.success, r.attempted, np.round(r.lift, 3))
