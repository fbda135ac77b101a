"""The ``tectum`` command line: ``demo`` (the paper's figures), ``grasp`` (a command from a picture) and
``evaluate`` (batched grasp trials on generated scenes).

Errors a user can cause (a missing or unreadable file, an empty picture, nothing graspable, a bad
option) end with one line on stderr and a non-zero exit status, never a traceback:
  1  ran, but nothing graspable (grasp) / no trial succeeded (evaluate)
  2  bad input or options
Heavy imports (jax, mujoco) happen inside the subcommands, so ``--help`` is quick.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

from tectum.report import Progress, write_json

__all__ = ["main"]

_SCENES = ("fig4", "fig5", "fig6")


class UserError(Exception):
    """A failure to report in one line (exit status ``code``)."""

    def __init__(self, message, code=2):
        super().__init__(message)
        self.code = code


def _figure(n_panels=1, size=4.0):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(size * n_panels, size), layout="constrained")
    axes = fig.subplots(1, n_panels, squeeze=False)[0]
    return fig, axes


def _command_dict(cmd, n_c=None):
    out = {"x": float(cmd.x), "y": float(cmd.y), "theta": float(cmd.theta),
           "theta_deg": math.degrees(float(cmd.theta)) % 360.0, "width": float(cmd.width),
           "strength": float(cmd.strength), "valid": bool(cmd.valid)}
    if n_c is not None:
        out["excited_c_in_region"] = int(n_c)
    return out


def _one(tree, i):
    import jax

    return jax.tree_util.tree_map(lambda v: v[i], tree)


# --- demo ---------------------------------------------------------------------------------------------

def _demo_scene(name, ret, sh, config, out):
    """The PNGs of one paper scene; returns their paths."""
    from tectum import plot

    cmd = sh.command
    files = []

    def save(fig, tag):
        path = out / f"{name}_{tag}.png"
        fig.savefig(path, dpi=110)
        files.append(path)

    fig, (ax,) = _figure()
    plot.retina(ax, ret)
    ax.set_title(f"{name}: the retina (darkness of each square)", fontsize=9)
    save(fig, "retina")
    for cls in ("a", "b", "c"):
        fig, (ax,) = _figure(size=5.0)
        plot.retina(ax, ret, alpha=0.35)
        plot.cells(ax, getattr(sh, cls), colour=plot.CELL_COLOURS[cls])
        ax.set_title(f"{name}: class {cls} cells (Fig. 2: one arrow per active cell)", fontsize=9)
        save(fig, cls)
    fig, (ax,) = _figure(size=5.0)
    plot.retina(ax, ret, alpha=0.35)
    plot.region(ax, sh.membership, sh.c)
    ax.set_title(f"{name}: the chosen region and its c cells", fontsize=9)
    save(fig, "region")
    fig, (ax,) = _figure()
    plot.retina(ax, ret)
    if bool(cmd.valid):
        plot.hand(ax, cmd, config)
    ax.set_title(f"{name}: the hand at the command", fontsize=9)
    save(fig, "hand")
    return files


def _receptive_fields(config, out):
    from tectum import plot
    from tectum.detectors import kernels

    k = kernels(config)
    n = k.shape[0]
    from matplotlib.figure import Figure

    fig = Figure(figsize=(1.8 * n, 4.0), layout="constrained")
    axes = fig.subplots(2, n)
    for o in range(n):
        deg = round(360 * o / n)
        plot.receptive_field(axes[0, o], k[o, 0:2], f"a, {deg} deg")
        plot.receptive_field(axes[1, o], k[o, 2:4], f"b, {deg} deg")
    fig.suptitle("Fig. 3: receptive fields of class a (tongue) and class b (inward boundedness) cells; "
                 "e excites, i inhibits", fontsize=9)
    path = out / "fig3_receptive_fields.png"
    fig.savefig(path, dpi=100)
    return path


def cmd_demo(args):
    import jax
    import numpy as np

    import tectum
    from tectum import paper, plot

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    config = tectum.ReflexConfig()
    rets = np.stack([paper.retina(n) for n in _SCENES])
    t0 = time.perf_counter()
    sh = tectum.sheets(rets, config)
    sh = jax.tree_util.tree_map(np.asarray, sh)
    t_reflex = time.perf_counter() - t0
    files = [_receptive_fields(config, out)]
    rows = {}
    print(f"{'scene':6} {'x':>7} {'y':>7} {'theta':>7} {'width':>6} {'c cells':>8}  valid")
    for i, name in enumerate(_SCENES):
        one = _one(sh, i)
        n_c = plot.excited_c(one.c, one.membership)
        rows[name] = _command_dict(one.command, n_c)
        r = rows[name]
        print(f"{name:6} {r['x']:7.2f} {r['y']:7.2f} {r['theta_deg']:6.1f}d {r['width']:6.2f} {n_c:8d}  "
              f"{'yes' if r['valid'] else 'no'}")
        files += _demo_scene(name, rets[i], one, config, out)
    write_json(out / "commands.json", rows, indent=2)
    print(f"x, y: palm centre (retina units); theta: approach direction; c cells: excited class c cells "
          f"in the chosen region (the paper reports eleven for fig4).")
    print(f"reflex (3 scenes, with compilation) {t_reflex:.1f} s; wrote {len(files)} PNGs and "
          f"commands.json to {out}/")
    return 0


# --- grasp --------------------------------------------------------------------------------------------

def cmd_grasp(args):
    import numpy as np

    import tectum
    from tectum import plot
    from tectum.image import load_retina

    if args.size < 12:
        raise UserError(f"--size must be at least 12 (the hand is 5 + 1 squares long), got {args.size}")
    try:
        img = load_retina(args.image, args.size, args.invert)
        retina = tectum.validate(img.retina)
    except ValueError as e:
        raise UserError(str(e)) from None
    config = tectum.ReflexConfig()
    cmd = tectum.reflex(retina, config)
    cmd = type(cmd)(*map(np.asarray, cmd))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    stem = Path(args.image).stem
    record = _command_dict(cmd)
    x_px = float(cmd.x) * img.scale - img.pad[0]
    y_px = (args.size - float(cmd.y)) * img.scale - img.pad[1]
    record.update(image=str(args.image), retina_size=args.size, invert=bool(args.invert),
                  pixels_per_unit=img.scale, palm_pixel={"column": x_px, "row": y_px})
    write_json(out / f"{stem}_command.json", record, indent=2)

    fig, (a0, a1) = _figure(2)
    h, w = img.picture.shape[:2]
    s, (pl, pt) = img.scale, img.pad
    a0.imshow(img.picture, origin="upper", interpolation="bilinear",
              extent=(pl / s, (w + pl) / s, args.size - (h + pt) / s, args.size - pt / s))
    plot.frame(a0, (args.size, args.size))
    a0.set_title("the picture", fontsize=9)
    plot.retina(a1, retina)
    a1.set_title(f"the retina, {args.size} x {args.size}", fontsize=9)
    if record["valid"]:
        for ax in (a0, a1):
            plot.hand(ax, cmd, config)
    fig.savefig(out / f"{stem}_grasp.png", dpi=110)
    if not record["valid"]:
        raise UserError(f"nothing graspable in {args.image} (wrote {out / (stem + '_grasp.png')})", code=1)
    print(f"x {record['x']:.2f}  y {record['y']:.2f}  theta {record['theta_deg']:.1f} deg  "
          f"width {record['width']:.2f}  (retina units; palm at pixel column {x_px:.0f}, row {y_px:.0f})")
    print(f"wrote {out / (stem + '_grasp.png')} and {out / (stem + '_command.json')}")
    return 0


# --- evaluate -----------------------------------------------------------------------------------------

def cmd_evaluate(args):
    import jax
    import numpy as np

    import tectum
    from tectum.sim import scenes
    from tectum.sim.trials import TrialConfig, grasp_trials

    fams = args.families or list(scenes.FAMILIES)
    unknown = [f for f in fams if f not in scenes.FAMILIES]
    if unknown:
        raise UserError(f"unknown families {unknown}; choose from {', '.join(scenes.FAMILIES)}")
    if args.n < 1 or args.batch < 1:
        raise UserError("--n and --batch must be positive")
    # MJX compiles one program per batch shape (15-25 s); a persistent cache makes reruns quick
    jax.config.update("jax_compilation_cache_dir", os.path.expanduser("~/.cache/tectum-jax"))
    config = TrialConfig()
    sc = [s for i, f in enumerate(fams) for s in scenes.generate(f, args.n, seed=args.seed + i)]
    cmd = tectum.reflex(np.stack([s.retina for s in sc]).astype(np.float32))
    cmd = type(cmd)(*map(np.asarray, cmd))
    rows = np.stack([cmd.x, cmd.y, cmd.theta, cmd.width], 1).astype(np.float64)
    objs = [s.polygons for s in sc]
    n, batch = len(sc), min(args.batch, len(sc))
    success = np.zeros(n, bool)
    attempted = np.zeros(n, bool)
    bar = Progress(n, f"trials ({args.engine})", unit="trial")
    for s in range(0, n, batch):
        idx = np.arange(s, s + batch) % n  # the last chunk wraps round: one batch shape, one compile
        r = grasp_trials([objs[i] for i in idx], rows[idx], config, engine=args.engine)
        take = idx[: min(batch, n - s)]
        success[take] = r.success[: len(take)]
        attempted[take] = r.attempted[: len(take)] & cmd.valid[take]
        bar.update(len(take))
    bar.close()
    fam = np.array([s.family for s in sc])
    summary = {}
    print(f"\n{'family':12} {'trials':>6} {'valid':>6} {'success':>8}")
    for f in fams + ["all"]:
        m = np.ones(n, bool) if f == "all" else fam == f
        summary[f] = {"trials": int(m.sum()), "valid": float(attempted[m].mean()),
                      "success": float(success[m].mean())}
        if f == "all":
            print("-" * 35)
        print(f"{f:12} {m.sum():6d} {attempted[m].mean():6.0%} {success[m].mean():8.1%}")
    if args.json:
        write_json(args.json, {"engine": args.engine, "n": args.n, "seed": args.seed, "families": summary},
                   indent=2)
    if args.save_failures:
        _save_failures(args, sc, rows, cmd, success, config)
    return 0 if success.any() else 1


def _save_failures(args, sc, rows, cmd, success, config):
    import numpy as np

    from tectum.sim import render
    from tectum import plot

    out = Path(args.save_failures)
    out.mkdir(parents=True, exist_ok=True)
    failed = np.flatnonzero(~success)[: args.max_failures]
    bar = Progress(len(failed), "rendering failures")
    for i in failed:
        stem = out / f"{sc[i].family}_{i:04d}"
        fig, (ax,) = _figure()
        plot.retina(ax, sc[i].retina)
        one = _one(cmd, i)
        if bool(one.valid):
            plot.hand(ax, one)
        ax.set_title(f"{sc[i].family} #{i}: " + ("the reflex's command" if bool(one.valid)
                                                  else "no valid command"), fontsize=9)
        fig.savefig(f"{stem}_retina.png", dpi=90)
        if bool(one.valid):
            render.save(sc[i].polygons, rows[i], stem, config)
        bar.update(1)
    bar.close()
    print(f"saved {len(failed)} failure(s) to {out}/ (retina with the command; frames and GIF of the "
          f"trial replayed in native MuJoCo)")


# --- main ---------------------------------------------------------------------------------------------

def _parser():
    p = argparse.ArgumentParser(
        prog="tectum", description="A visual grasp reflex after R. L. Didday: the paper's figures, "
        "grasp commands from pictures, and grasp trials in MuJoCo.")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", required=True)

    d = sub.add_parser("demo", help="the paper's scenes (Figs. 2-6): PNG figures and each command",
                       description="Run the reflex on the paper's three scenes (fig4: a blob with a "
                       "lobe; fig5: a pointed bar at 256 degrees; fig6: two objects) and write PNGs: "
                       "the retina, the a, b and c cell maps as oriented arrows (Fig. 2), the chosen "
                       "region, the hand at the command (Figs. 4-6) and the receptive fields (Fig. 3). "
                       "Prints each command and the number of excited c cells in the chosen region.")
    d.add_argument("--out", default="demo", help="folder for the PNGs and commands.json (default: ./demo)")
    d.set_defaults(run=cmd_demo)

    g = sub.add_parser("grasp", help="a grasp command from a top-down picture (PNG or JPEG)",
                       description="Read a top-down picture of dark objects on a light surround, "
                       "make a size x size retina of it (levels set from the picture's border, padded "
                       "with surround to a square, never cropped, then exact area averaging), run the "
                       "reflex, and write IMAGE_grasp.png (the hand over the picture and the retina) "
                       "and IMAGE_command.json. Exit status 1 when nothing is graspable, 2 when the "
                       "picture cannot be read or is empty.")
    g.add_argument("image", metavar="IMAGE", help="picture file (PNG, JPEG, anything Pillow reads)")
    g.add_argument("--size", type=int, default=50, help="retina squares a side (default 50, the "
                   "paper's); one square is one hand unit, the fingers are 5 long and up to 5 apart")
    g.add_argument("--invert", action="store_true", help="light objects on a dark surround")
    g.add_argument("--out", default=".", help="folder for the outputs (default: current folder)")
    g.set_defaults(run=cmd_grasp)

    e = sub.add_parser("evaluate", help="batched grasp trials of the reflex on generated scenes",
                       description="Generate N scenes per family (sim.scenes), run the reflex on all of "
                       "them in one batch, simulate every grasp (place, lower, close, lift) and print "
                       "the success per family. With --save-failures, write for each failed trial the "
                       "retina with the command and the trial's frames and GIF.")
    e.add_argument("--n", type=int, required=True, help="scenes per family")
    e.add_argument("--families", nargs="+", metavar="FAMILY",
                   help="families to run (default: all): bar ellipse pointed_bar L T cross small_blob "
                   "lobed_blob lumpy too_wide two three")
    e.add_argument("--engine", choices=("mjx", "native"), default="mjx",
                   help="mjx: one compiled batch (default); native: C MuJoCo rollouts (faster on a CPU)")
    e.add_argument("--batch", type=int, default=64, help="trials per simulated batch (default 64)")
    e.add_argument("--seed", type=int, default=0, help="scene seed (default 0)")
    e.add_argument("--json", metavar="PATH", help="also write the summary as JSON")
    e.add_argument("--save-failures", metavar="DIR", help="save pictures of failed trials here")
    e.add_argument("--max-failures", type=int, default=20, help="at most this many saved (default 20)")
    e.set_defaults(run=cmd_evaluate)
    return p


def main(argv=None) -> int:
    """Entry point of the ``tectum`` console script; returns the exit status."""
    args = _parser().parse_args(argv)
    try:
        return args.run(args)
    except UserError as e:
        print(f"tectum {args.command}: {e}", file=sys.stderr)
        return e.code
    except (OSError, ValueError) as e:
        print(f"tectum {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"tectum {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
