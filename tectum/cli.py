"""The ``tectum`` command line: ``demo`` (the paper's figures), ``grasp`` (a command from a picture) and
``evaluate`` (batched grasp trials on generated scenes).

Errors a user can cause (a missing or unreadable file, an empty picture, nothing graspable, a bad
option) end with one line on stderr and a non-zero exit status, never a traceback:
  1  ran, but nothing graspable (grasp) / no trial succeeded (evaluate)
  2  bad input or options
Heavy imports (jax, mujoco) happen inside the subcommands, after the options and output paths are
checked, so ``--help``, ``--version`` and a bad option answer at once. Compiled programs go to JAX's
persistent cache (``tectum.cache``), so a second ``tectum grasp`` does not recompile the reflex.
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
    out = _writable_dir(args.out, "--out")
    from tectum import cache
    cache.use_compilation_cache()
    import jax
    import numpy as np

    import tectum
    from tectum import paper, plot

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

_PICTURE_SUFFIXES = {".png", ".jpg", ".jpeg", ".gif", ".tif", ".tiff", ".bmp", ".webp", ".ppm", ".pgm"}


def _writable_dir(path, flag):
    """Make folder ``path`` (or fail now, before any work, with a ``UserError``)."""
    out = Path(path)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UserError(f"{flag} {path}: cannot make the folder ({e.strerror or e})") from None
    if not os.access(out, os.W_OK | os.X_OK):
        raise UserError(f"{flag} {path}: the folder is not writable")
    return out


def _writable_file(path, flag):
    """Check now that file ``path`` can be written (its folder exists and is writable, it is no folder)."""
    p = Path(path)
    if p.is_dir():
        raise UserError(f"{flag} {path}: is a folder")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise UserError(f"{flag} {path}: no folder {parent}")
    if not os.access(parent, os.W_OK | os.X_OK) or (p.exists() and not os.access(p, os.W_OK)):
        raise UserError(f"{flag} {path}: not writable")
    return p


def _pictures(names):
    """The picture files named, folders expanded to the pictures they hold (sorted)."""
    files = []
    for name in names:
        p = Path(name)
        if p.is_dir():
            inside = sorted(q for q in p.iterdir() if q.suffix.lower() in _PICTURE_SUFFIXES and q.is_file())
            if not inside:
                raise UserError(f"{name}: a folder with no pictures ({', '.join(sorted(_PICTURE_SUFFIXES))})")
            files += inside
        else:
            files.append(p)
    return files


def _grasp_figure(img, retina, cmd, config, size, path):
    import numpy as np

    from tectum import plot

    fig, (a0, a1) = _figure(2)
    h, w = img.shape
    s, (pl, pt) = img.scale, img.pad
    a0.imshow(img.picture.preview, origin="upper", interpolation="bilinear",
              extent=(pl / s, (w + pl) / s, size - (h + pt) / s, size - pt / s))
    plot.frame(a0, (size, size))
    a0.set_title(f"the picture ({img.levels.polarity} objects)", fontsize=9)
    plot.retina(a1, retina)
    if not img.seen.all():
        a1.contourf(np.arange(size) + 0.5, np.arange(size) + 0.5, (~img.seen).astype(float), levels=[0.5, 1.5],
                    colors="none", hatches=["///"])
    a1.set_title(f"the retina, {size} x {size} (hatched: not in the picture)", fontsize=9)
    if bool(cmd.valid):
        for ax in (a0, a1):
            plot.hand(ax, cmd, config)
    fig.savefig(path, dpi=110)


def cmd_grasp(args):
    import numpy as np

    from tectum.image import load_retina

    if args.size < 12:
        raise UserError(f"--size must be at least 12 (the hand is 5 + 1 squares long), got {args.size}")
    polarity = "light" if args.invert else args.polarity
    files = _pictures(args.image)
    out = _writable_dir(args.out, "--out")
    loaded, failed = [], []
    for f in files:
        try:
            loaded.append((f, load_retina(f, args.size, polarity)))
        except ValueError as e:
            failed.append(f)
            print(f"tectum grasp: {f}: {e}", file=sys.stderr)
    if not loaded:
        return 2
    from tectum import cache
    cache.use_compilation_cache()
    import tectum

    config = tectum.ReflexConfig()
    retinas = np.stack([tectum.validate(img.retina) for _, img in loaded])
    seen = np.stack([img.seen for _, img in loaded])
    cmds = tectum.reflex(retinas, config, seen=seen)  # the padding is unseen: the hand stays in the picture
    cmds = type(cmds)(*map(np.asarray, cmds))
    nothing = 0
    for k, (f, img) in enumerate(loaded):
        cmd = _one(cmds, k)
        stem = f.stem if len(loaded) == 1 or len({g.stem for g, _ in loaded}) == len(loaded) else \
            f"{f.stem}_{f.suffix.lstrip('.')}"
        record = _command_dict(cmd)
        x_px = float(cmd.x) * img.scale - img.pad[0]
        y_px = (args.size - float(cmd.y)) * img.scale - img.pad[1]
        lv = img.levels
        record.update(image=str(f), retina_size=args.size, polarity=lv.polarity, polarity_reason=lv.reason,
                      otsu_threshold=lv.threshold, surround_luminance=lv.surround,
                      objects_luminance=lv.objects, warnings=list(lv.warnings), notes=list(img.picture.notes),
                      pixels_per_unit=img.scale, palm_pixel={"column": x_px, "row": y_px},
                      seen_fraction=float(img.seen.mean()))
        write_json(out / f"{stem}_command.json", record, indent=2)
        _grasp_figure(img, retinas[k], cmd, config, args.size, out / f"{stem}_grasp.png")
        for line in img.picture.notes + lv.warnings:
            print(f"tectum grasp: {f}: note: {line}", file=sys.stderr)
        head = f"{f}: {lv.polarity} objects ({lv.reason})"
        if not record["valid"]:
            nothing += 1
            other = {"dark": "light", "light": "dark"}.get(lv.polarity)
            hint = f"; try --polarity {other}?" if polarity == "auto" and other and lv.warnings else ""
            print(f"tectum grasp: {f}: nothing graspable inside the picture{hint} "
                  f"(wrote {out / (stem + '_grasp.png')})", file=sys.stderr)
            continue
        print(f"{head}\n  x {record['x']:.2f}  y {record['y']:.2f}  theta {record['theta_deg']:.1f} deg  "
              f"width {record['width']:.2f}  (retina units; palm at pixel column {x_px:.0f}, row {y_px:.0f})"
              f"\n  wrote {out / (stem + '_grasp.png')} and {out / (stem + '_command.json')}")
    return 2 if failed else (1 if nothing else 0)


# --- evaluate -----------------------------------------------------------------------------------------

def resolve_engine(engine: str) -> str:
    """``"auto"``: native MuJoCo on a CPU (faster there, and the referee), MJX on an accelerator."""
    if engine != "auto":
        return engine
    import jax

    return "native" if jax.default_backend() == "cpu" else "mjx"


def cmd_evaluate(args):
    import numpy as np

    from tectum import cache

    if args.n < 1 or args.batch < 1:
        raise UserError("--n and --batch must be positive")
    if args.json:
        _writable_file(args.json, "--json")
    if args.save_failures:
        _writable_dir(args.save_failures, "--save-failures")
    from tectum.sim import scenes

    fams = args.families or list(scenes.FAMILIES)
    unknown = [f for f in fams if f not in scenes.FAMILIES]
    if unknown:
        raise UserError(f"unknown families {unknown}; choose from {', '.join(scenes.FAMILIES)}")
    cache.use_compilation_cache()  # MJX compiles one program per batch shape (15-25 s)
    import jax

    import tectum
    from tectum.sim.trials import TrialConfig, grasp_trials

    engine = resolve_engine(args.engine)
    config = TrialConfig()
    sc = [s for i, f in enumerate(fams) for s in scenes.generate(f, args.n, seed=args.seed + i)]
    cmd = tectum.reflex(np.stack([s.retina for s in sc]).astype(np.float32))
    cmd = jax.tree_util.tree_map(np.asarray, cmd)
    objs = [s.polygons for s in sc]
    n, batch = len(sc), min(args.batch, len(sc))
    success = np.zeros(n, bool)
    attempted = np.zeros(n, bool)
    bar = Progress(n, f"trials ({engine})", unit="trial")
    for s in range(0, n, batch):
        idx = np.arange(s, s + batch) % n  # the last chunk wraps round: one batch shape, one compile
        # the GraspCommand itself, so that a declined command (valid=False) is never attempted
        r = grasp_trials([objs[i] for i in idx], jax.tree_util.tree_map(lambda v: v[idx], cmd), config,
                         engine=engine)
        take = idx[: min(batch, n - s)]
        success[take] = r.success[: len(take)]
        attempted[take] = r.attempted[: len(take)]
        bar.update(len(take))
    if np.any(success & ~cmd.valid) or np.any(attempted & ~cmd.valid):
        raise RuntimeError("a declined command was attempted: the trials ignored GraspCommand.valid")
    bar.close()
    fam = np.array([s.family for s in sc])
    summary = {}
    print(f"\nengine {engine}\n{'family':12} {'trials':>6} {'valid':>6} {'success':>8}")
    for f in fams + ["all"]:
        m = np.ones(n, bool) if f == "all" else fam == f
        summary[f] = {"trials": int(m.sum()), "valid": float(cmd.valid[m].mean()),
                      "attempted": float(attempted[m].mean()), "success": float(success[m].mean())}
        if f == "all":
            print("-" * 35)
        print(f"{f:12} {m.sum():6d} {cmd.valid[m].mean():6.0%} {success[m].mean():8.1%}")
    if args.json:
        write_json(args.json, {"engine": engine, "engine_asked": args.engine, "n": args.n,
                               "seed": args.seed, "tectum": tectum.__version__,
                               "families": summary}, indent=2)
    if args.save_failures:
        _save_failures(args, sc, cmd, success, config)
    return 0 if success.any() else 1


def _save_failures(args, sc, cmd, success, config):
    import numpy as np

    from tectum.sim import render
    from tectum import plot

    out = Path(args.save_failures)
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
            render.save(sc[i].polygons, [float(one.x), float(one.y), float(one.theta), float(one.width)],
                        stem, config)
        bar.update(1)
    bar.close()
    print(f"saved {len(failed)} failure(s) to {out}/ (retina with the command; frames and GIF of the "
          f"trial replayed in native MuJoCo)")


# --- main ---------------------------------------------------------------------------------------------

def _version():
    import tectum  # its __init__ imports nothing heavy

    return tectum.__version__


def _parser():
    p = argparse.ArgumentParser(
        prog="tectum", description="A visual grasp reflex after R. L. Didday: the paper's figures, "
        "grasp commands from pictures, and grasp trials in MuJoCo.")
    p.add_argument("--version", action="version", version=f"tectum {_version()}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", required=True)

    d = sub.add_parser("demo", help="the paper's scenes (Figs. 2-6): PNG figures and each command",
                       description="Run the reflex on the paper's three scenes (fig4: a blob with a "
                       "lobe; fig5: a pointed bar at 256 degrees; fig6: two objects) and write PNGs: "
                       "the retina, the a, b and c cell maps as oriented arrows (Fig. 2), the chosen "
                       "region, the hand at the command (Figs. 4-6) and the receptive fields (Fig. 3). "
                       "Prints each command and the number of excited c cells in the chosen region.")
    d.add_argument("--out", default="demo", help="folder for the PNGs and commands.json (default: ./demo)")
    d.set_defaults(run=cmd_demo)

    g = sub.add_parser("grasp", help="grasp commands from top-down pictures (PNG, JPEG, ...)",
                       description="Read top-down pictures of objects on a plain surround, make a "
                       "size x size retina of each (Otsu's threshold sets the levels; the surround is "
                       "the class that covers the picture's border; centred in a square, never cropped, "
                       "exact area averaging), run the reflex on all of them in one batch, and write "
                       "STEM_grasp.png (the hand over the picture and the retina) and STEM_command.json "
                       "for each. The hand stays inside the picture: what lies outside it is unknown. "
                       "Exit status 1 when a picture holds nothing graspable, 2 when one cannot be read "
                       "or is empty.")
    g.add_argument("image", metavar="IMAGE", nargs="+", help="picture files (anything Pillow reads) or "
                   "folders of them")
    g.add_argument("--size", type=int, default=50, help="retina squares a side (default 50, the "
                   "paper's); one square is one hand unit, the fingers are 5 long and up to 5 apart")
    g.add_argument("--polarity", choices=("auto", "dark", "light"), default="auto",
                   help="dark objects on a light surround, light on dark, or auto (default): the "
                   "surround is the class of Otsu's threshold that covers most of the border")
    g.add_argument("--invert", action="store_true", help="the same as --polarity light")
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
    e.add_argument("--engine", choices=("auto", "mjx", "native"), default="auto",
                   help="auto (default): native on a CPU, MJX on an accelerator; mjx: one compiled "
                   "batch; native: C MuJoCo rollouts (faster on a CPU, and the referee)")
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
