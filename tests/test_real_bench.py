"""bench.real's calibration report counts what it says: a hand-made run of five objects whose every
outcome is known (no object set, no physics)."""
import numpy as np

from bench import real

FP = {"slot": 10.0, "inner": 2.0, "left": 0.0, "right": 0.0, "palm": 0.0}


def _rec(name, graspable, valid, held, forced=None, finger=0.0, sound=True, ex_held=True):
    fp = dict(FP, left=finger)
    r = {"name": name, "split": "rgb_train",
         "exhaustive_on_shape": {"sound": graspable, "held": ex_held and graspable, "command": [25.0, 25.0, 0.0, 5.0],
                                 "n_sound": 10, "true_footprint": dict(FP)},
         "reflex": {"command": [25.0, 25.0, 0.0, 4.0], "valid": valid, "held": held and valid, "sound_true": sound and valid,
                    "sound_true_ignoring_valid": sound, "true_footprint": fp, "blocked": False,
                    "retina_footprint": {"slot": 10.0, "inner": 2.0, "left": 0.5, "right": 0.0, "palm": 0.0}}}
    if forced is not None:
        r["reflex_forced"] = {"held": forced}
    return r


def test_calibration_counts():
    recs = [_rec("a", True, True, True), _rec("b", True, True, False, finger=0.1),
            _rec("c", True, False, False, forced=True), _rec("d", False, False, False, forced=False, sound=False),
            _rec("e", True, False, False, forced=False, finger=0.25, ex_held=False)]
    rep = real.calibration({"records": recs, "methods": ["reflex"], "seed": 0, "split": "rgb_train"})
    c = rep["reflex"]
    assert (c["issued_held"], c["issued_failed"], c["declined_would_hold"], c["declined_would_fail"]) == (1, 1, 1, 2)
    assert c["withheld_would_hold"] == {"rate": 1 / 3, "count": 1, "of": 3}
    assert c["issued_fails"] == {"rate": 0.5, "count": 1, "of": 2}
    assert c["declined_would_hold_on_graspable"]["of"] == 2
    assert c["declined_but_exhaustive_pose_held"]["count"] == 1  # c only: e's exhaustive pose failed
    assert sum(c["by_cause"].values()) == 5
    j = rep["judge"]
    # trials: 4 exhaustive poses, 2 issued, 3 forced
    assert j["trials"] == 9
    clear = j["finger_cover_bins"][0]  # fingers clear: 3 held exhaustive poses, a (held), c forced (held), d forced (failed), e's exhaustive pose (failed)
    assert (clear["count"], clear["of"]) == (5, 7)
    assert sum(b["of"] for b in j["finger_cover_bins"]) == 9
    assert "| issued | 1 | 1 |" in real.calibration_markdown({"split": "rgb_train"}, rep)
