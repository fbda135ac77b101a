"""bench.real's calibration report counts what it says: a hand-made run of five objects whose every
outcome is known (no object set, no physics)."""
import numpy as np
import pytest

from bench import real

FP = {"slot": 10.0, "inner": 2.0, "left": 0.0, "right": 0.0, "palm": 0.0}


def _rec(name, graspable, valid, held, forced=None, finger=0.0, sound=True, ex_held=True):
    fp = dict(FP, left=finger)
    r = {"name": name, "split": "rgb_train",
         "exhaustive_on_shape": {"sound": graspable, "held": ex_held and graspable, "command": [25.0, 25.0, 0.0, 5.0],
                                 "n_sound": 10, "true_footprint": dict(FP)},
         "reflex": {"command": [25.0, 25.0, 0.0, 4.0], "valid": valid, "held": held and valid, "sound_true": sound and valid,
                    "sound_retina": sound and valid,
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


def test_summary_counts_held_where_the_search_held():
    """``held_where_search_held``: of the graspable objects whose exhaustive pose held, the share the
    reflex held (a, c's search held, b's and the ungraspable d's did not; the reflex held a and b)."""
    recs = [_rec("a", True, True, True), _rec("b", True, True, True, ex_held=False),
            _rec("c", True, False, False), _rec("d", False, True, True, sound=False)]
    s = real.summarise(recs, ["reflex"])
    assert s["methods"]["reflex"]["held_where_search_held"] == {"rate": 0.5, "count": 1, "of": 2}
    assert s["methods"]["reflex"]["graspable_held"] == {"rate": 2 / 3, "count": 2, "of": 3}


def test_readme_real_rows_take_the_reflex_from_the_fit_run(tmp_path, monkeypatch):
    """bench.readme's real-object table: the reflex's numbers from ``real_<split>_fit.json`` where it
    exists (the reflex as it ships), the baselines from ``real_<split>.json``; a split with only a fit
    run still gets a row, its baselines '-'."""
    import json

    from bench import readme

    def run(split, methods, sound, held, g=4):
        rate = lambda k, of=g: {"rate": k / of, "count": k, "of": of}
        per = {m: {"graspable_sound": rate(sound), "graspable_held": rate(held), "held_where_search_held": rate(min(held, 3), 3),
                   "ungraspable_declined_or_failing": {"rate": 1.0, "count": 1, "of": 1}} for m in methods}
        return {"split": split, "seed": 0, "cell_cm": 1.0, "methods": methods, "machine": {"platform": "cpu"},
                "reflex_config": "fit" if methods == ["reflex"] else "veto (fit=False)",
                "summary": {"n": g + 1, "graspable": g, "exhaustive_on_shape_held_given_graspable": rate(3),
                            "methods": per, "calibration": {"withheld_would_hold": {"count": 0, "of": 1},
                                                            "issued_fails": {"count": 1, "of": 3}}}}

    for name, r in (("real_rgb_train.json", run("rgb_train", ["reflex", "exhaustive"], 1, 1)),
                    ("real_rgb_train_fit.json", run("rgb_train", ["reflex"], 3, 2)),
                    ("real_urdf_val_fit.json", run("urdf_val", ["reflex"], 4, 4))):
        (tmp_path / name).write_text(json.dumps(r))
    monkeypatch.setattr(readme, "RESULTS", str(tmp_path))
    rows = [line for line in readme.real_table(readme.real_runs()).splitlines() if line.startswith("| ")]
    assert "exhaustive (sound / held)" in rows[0]
    urdf, rgb = rows[1], rows[2]
    assert urdf.startswith("| urdf_val (5, 4) | 0.75 | 1 / 1 | 3/3 |") and urdf.endswith("| - |")
    assert rgb.startswith("| rgb_train (5, 4) | 0.75 | 0.75 / 0.5 | 2/3 |") and rgb.endswith("| 0.25 / 0.25 |")


def test_objects_with_a_piece_the_trials_cannot_model_are_named():
    """A silhouette piece thinner than the simulated world resolves (``sim.trials.MIN_OBJECT_SIZE``)
    makes ``bench.real`` skip the object with a reason, where the trials would refuse the whole chunk."""
    from types import SimpleNamespace

    from tectum.sim.trials import TrialConfig, grasp_trials

    square = np.array([[20.0, 20.0], [26.0, 20.0], [26.0, 26.0], [20.0, 26.0]])
    sliver = np.array([[30.0, 20.0], [30.05, 20.0], [30.05, 20.8], [30.0, 20.8]])
    assert real.untriable(SimpleNamespace(polygons=[square]), TrialConfig()) == ""
    assert "under what the trials resolve" in real.untriable(SimpleNamespace(polygons=[square, sliver]), TrialConfig())
    many = [square + [10.0 * k, 0.0] for k in range(TrialConfig().max_objects + 1)]
    assert "separate pieces" in real.untriable(SimpleNamespace(polygons=many), TrialConfig())
    with pytest.raises(ValueError, match="resolves"):  # the trials' own check, which the skip mirrors
        grasp_trials([[square, sliver]], np.array([[10.0, 23.0, 0.0, 4.0]]), TrialConfig(), engine="native")
