"""Write the README's results tables from the benchmarks' JSON (``python -m bench.readme``).

Reads ``bench/results/{reflex,trials,success}_{cpu,gpu}.json`` and ``real_<split>[_fit].json`` where
present (write them with each program's ``--json``) and replaces the text between ``<!-- results:begin -->`` and
``<!-- results:end -->`` in README.md. Every figure names the machine or card it came from.
"""
from __future__ import annotations

import argparse
import json
import os
import re

HERE = os.path.dirname(os.path.abspath(__file__))
RESULTS = os.path.join(HERE, "results")
README = os.path.join(os.path.dirname(HERE), "README.md")


def _named(prefix):
    """The result files ``prefix*.json`` in ``RESULTS``, sorted (none when there is no such folder)."""
    if not os.path.isdir(RESULTS):
        return []
    return sorted(n for n in os.listdir(RESULTS) if n.startswith(prefix) and n.endswith(".json"))


def _load(name):
    path = os.path.join(RESULTS, name)
    if not os.path.exists(path):
        return None
    with open(path) as f:
        return json.load(f)


def _where(r):
    m = r.get("machine", {})
    kind = r.get("device_kind") or m.get("device_kind") or "?"
    if (r.get("platform") or m.get("platform")) == "cpu" or kind == "cpu":
        return f"CPU, {m.get('cpu_count', '?')} cores ({m.get('processor') or m.get('cpu') or m.get('machine', '')})"
    return str(kind)


def _fmt(v, digits=3):
    if v is None:
        return "-"
    if isinstance(v, (int, float)):
        return f"{v:,.0f}" if abs(v) >= 100 else f"{v:.{digits}g}"
    return str(v)


def reflex_table(runs):
    rows = ["| where | best scenes/s (batch) | one scene p50 / p99 (ms) | matmul GFLOP/s | scenes per matmul GFLOP | speed-up vs serial |",
            "|---|---|---|---|---|---|"]
    for r in runs:
        rows.append(f"| {_where(r)} | {_fmt(r['best_scenes_per_s'])} ({r['best_batch']}) | "
                    f"{_fmt(r['latency_ms_p50'])} / {_fmt(r['latency_ms_p99'])} | {_fmt(r['matmul_gflops'])} | "
                    f"{_fmt(r['scenes_per_matmul_gflop'])} | {_fmt(r['speedup_vs_serial'])} |")
    return "\n".join(rows)


def trials_table(runs):
    rows = ["| where | batch | MJX trials/s | native 1 thread | native, all threads | MJX / native (all threads) |",
            "|---|---|---|---|---|---|"]
    for r in runs:
        for b, row in sorted(r["batches"].items(), key=lambda kv: int(kv[0])):
            n1, nm = row.get("native_1thread", {}), row.get("native_mt", {})
            rows.append(f"| {_where(r)} | {b} | {_fmt(row['mjx']['trials_per_s'])} | {_fmt(n1.get('trials_per_s'))} | "
                        f"{_fmt(nm.get('trials_per_s'))} | {_fmt(row.get('mjx_over_native_mt'))} |")
    return "\n".join(rows)


def success_table(r):
    methods = list(r["compute"])
    head = "| family | " + " | ".join(f"{m} (sound / success)" for m in methods) + " |"
    rows = [head, "|---" * (len(methods) + 1) + "|"]
    for fam, out in r["families"].items():
        cells = [f"{out[m]['soundness']:.2f} / {out[m]['success']:.2f}" for m in methods]
        rows.append(f"| {fam} ({out['n']}) | " + " | ".join(cells) + " |")
    comp = [f"{m}: {_fmt(r['compute'][m].get('flops_per_grasp'))} FLOP" for m in methods]
    rows.append("")
    rows.append(f"{_where(r)}, engine {r['engine']}, {r['n_per_family']} scenes a family. Compute per grasp: "
                + "; ".join(comp) + ".")
    return "\n".join(rows)


def real_runs():
    """Per split (urdf_train, urdf_val, rgb_train, rgb_val) where either exists: ``(reflex run, baselines
    run)``. The reflex's run is ``real_<split>_fit.json`` (the reflex as it ships, ``bench.real``'s
    default) where present, else ``real_<split>.json``; the baselines come from ``real_<split>.json``
    (``bench.real --methods ...``), whose reflex rows (``fit=False`` before the fit was the default) are
    not shown when a fit run exists."""
    out = []
    for k in ("urdf_train", "urdf_val", "rgb_train", "rgb_val"):
        fit, base = _load(f"real_{k}_fit.json"), _load(f"real_{k}.json")
        if fit or base:
            out.append((fit or base, base))
    return out


def real_table(runs):
    """One row a ``bench.real`` split (``real_runs``): how many objects the exhaustive search on the
    true shape finds graspable and how often its best pose holds (from the reflex's run), the reflex's
    sound / held shares on those and issue 8's reflex numbers, then each baseline's sound / held."""
    baselines = []
    for _, base in runs:
        for m in (base or {}).get("methods", []):
            if m != "reflex" and m not in baselines:
                baselines.append(m)
    rate = lambda d: _fmt(d["rate"], 2) if d["rate"] is not None else "-"
    count = lambda d: f"{d['count']}/{d['of']}" if d else "-"  # '-': a run from before the figure existed
    rows = ["| split (objects, graspable) | exhaustive pose held | reflex (sound / held) | reflex held where the "
            "exhaustive pose held | reflex: rest declined or failing | withheld would hold | issued fails | "
            + " | ".join(f"{m} (sound / held)" for m in baselines) + " |",
            "|---" * (len(baselines) + 7) + "|"]
    for run, base in runs:
        s = run["summary"]
        rf, c = s["methods"]["reflex"], s["calibration"]
        cells = []
        for m in baselines:
            b = (base or {}).get("summary", {}).get("methods", {}).get(m)
            cells.append(f"{rate(b['graspable_sound'])} / {rate(b['graspable_held'])}" if b else "-")
        rows.append(f"| {run['split']} ({s['n']}, {s['graspable']}) | {rate(s['exhaustive_on_shape_held_given_graspable'])} | "
                    f"{rate(rf['graspable_sound'])} / {rate(rf['graspable_held'])} | {count(rf.get('held_where_search_held'))} | "
                    f"{rate(rf['ungraspable_declined_or_failing'])} | "
                    f"{c['withheld_would_hold']['count']}/{c['withheld_would_hold']['of']} | "
                    f"{c['issued_fails']['count']}/{c['issued_fails']['of']} | " + " | ".join(cells) + " |")
    first = runs[0][0]
    cfgs = sorted({r.get("reflex_config", "?") for r, _ in runs})
    other = [f"{base['split']}'s first {base['summary']['n']}" for run, base in runs
             if base and base is not run and base["summary"]["n"] != run["summary"]["n"]]
    rows += ["", f"{_where(first)}, native MuJoCo trials with each object's height and mass, {first['cell_cm']} cm a "
             f"square, seed {first['seed']}; reflex: {', '.join(cfgs)} (`real_<split>_fit.json`); baselines from "
             "`real_<split>.json` (run "
             + ", ".join(f"{b['split']} {b['machine'].get('date', '?')[:10]}" for _, b in runs if b)
             + (f"; on their own objects: {', '.join(other)}" if other else "") + "; '-': not run on that split)."]
    return "\n".join(rows)


def render() -> str:
    parts = ["Generated by `python -m bench.readme` from `bench/results/*.json`; rerun the programs with "
             "`--json bench/results/NAME.json` to refresh."]
    reflex = [r for r in (_load("reflex_cpu.json"), _load("reflex_gpu.json")) if r]
    if reflex:
        parts += ["", "**The reflex** (`python -m bench.reflex`)", "", reflex_table(reflex)]
    more = _named("trials_gpu_")  # runs of one batch size on a card (e.g. 16,384 in a call of its own)
    trials = [r for r in [_load("trials_cpu.json"), _load("trials_gpu.json")] + [_load(n) for n in more] if r]
    if trials:
        parts += ["", "**Grasp trials** (`python -m bench.trials`)", "", trials_table(trials)]
    real = real_runs()
    if real:
        parts += ["", "**Real objects** (`python -m bench.real`): of the objects the exhaustive search on the true "
                  "shape can grasp, the share each method grasps soundly (true shape) / holds in physics", "",
                  real_table(real)]
    for name in _named("success_"):
        r = _load(name)
        if r and r.get("compute"):  # the height reflex's runs (success_height_*) have a table of their own kind
            parts += ["", "**Grasp quality** (`python -m bench.success`): geometric soundness / trial success", "",
                      success_table(r)]
    height = _load(HEIGHT_RUN)
    if height and height.get("height_families"):
        fams = " ".join(height["height_families"])
        parts += ["", f"**Heights** (`python -m bench.success --height-families {fams} --n {height['n_per_family']} "
                  f"--engine {height['engine']}`, `{HEIGHT_RUN}`): the height reflex on exact coverage, the darkness "
                  "reflex on the silhouette and the exhaustive search at the slices' heights, on the same scenes; "
                  "held where sound: over the scenes where the exhaustive search found a grasp sound in 3-D", "",
                  height_table(height)]
    return "\n".join(parts)


HEIGHT_RUN = "success_height_fit_n64.json"  # the height families' run the README shows


def height_table(r):
    """The height families of a ``bench.success --height-families`` run: valid / sound in 3-D / held /
    held where sound, per family and method, and the issue's targets."""
    rows = [f"{_where(r)}, {r['engine']} MuJoCo trials with the "
            f"true heights, {r['n_per_family']} scenes a family, seed {r['seed']}.", "",
            "| family | method | valid | sound in 3-D | held | held where sound |", "|---|---|---|---|---|---|"]
    for fam, out in r["height_families"].items():
        for m in ("height", "darkness", "exhaustive"):
            v = out[m]
            rows.append(f"| {fam} | {m} | {v['valid']:.3f} | {v['sound_3d']:.3f} | {v['success']:.3f} | "
                        f"{'-' if v['held_where_sound'] is None else format(v['held_where_sound'], '.3f')} |")
    t = r.get("height_targets") or {}
    if t:
        rows += ["", "Targets (issue 12): held where sound >= 0.95 on every family but flat (least: "
                 f"{_fmt(t.get('held_where_sound_min'))}), flat declined >= 0.95 ({_fmt(t.get('flat_declined'))}), "
                 f"stacked: the height reflex's held rate minus the darkness reflex's >= 0.30 ({_fmt(t.get('stacked_gain'))})."]
    return "\n".join(rows)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--check", action="store_true", help="print the tables instead of writing README.md")
    a = p.parse_args(argv)
    text = render()
    if a.check:
        print(text)
        return
    with open(README) as f:
        readme = f.read()
    new = re.sub(r"(<!-- results:begin -->\n).*?(\n<!-- results:end -->)", lambda m: m.group(1) + text + m.group(2),
                 readme, flags=re.S)
    with open(README, "w") as f:
        f.write(new)


if __name__ == "__main__":
    main()
