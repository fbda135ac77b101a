"""The ``tectum`` command line: demo, grasp (on pictures drawn by Pillow, not by the project), evaluate,
bad input and --help."""
import json
import math
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image, ImageDraw, ImageFilter

from tectum import cli
from tectum.image import load_retina

PX = 10  # picture pixels per retina unit in the photo-like pictures (640 px wide on a 64 retina)


def _photo(path, shapes, size=(640, 410), seed=0, quality=None):
    """A photo-like top-down picture: a light, slightly shaded and noisy surround, dark shapes with soft
    edges. ``shapes``: list of ("polygon", points) or ("ellipse", box) in pixels."""
    rng = np.random.default_rng(seed)
    w, h = size
    shade = np.linspace(-8, 8, w)[None, :, None]  # light falling off across the table
    bg = np.clip(rng.normal(222, 5, (h, w, 3)) + shade, 0, 255).astype(np.uint8)
    im = Image.fromarray(bg)
    d = ImageDraw.Draw(im)
    for kind, geom in shapes:
        getattr(d, kind)(geom, fill=(45, 40, 55))
    im = im.filter(ImageFilter.GaussianBlur(1.2))
    if quality:
        im.save(path, quality=quality)
    else:
        im.save(path)
    return path


# A bar about 3 units wide and 23 long, tilted a little, and a disc too wide for the hand.
BAR = ("polygon", [(100, 150), (330, 120), (334, 150), (104, 180)])
DISC = ("ellipse", [420, 250, 560, 380])


def _run(argv, capsys):
    code = cli.main(argv)
    out, err = capsys.readouterr()
    return code, out, err


def _one_line_error(err):
    assert "Traceback" not in err
    lines = [l for l in err.splitlines() if l.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("tectum ")


def test_demo_writes_its_figures(tmp_path, capsys):
    code, out, _ = _run(["demo", "--out", str(tmp_path)], capsys)
    assert code == 0
    names = {p.name for p in tmp_path.glob("*.png")}
    assert "fig3_receptive_fields.png" in names
    for scene in ("fig4", "fig5", "fig6"):
        for part in ("retina", "a", "b", "c", "region", "hand"):
            assert f"{scene}_{part}.png" in names
    for p in tmp_path.glob("*.png"):
        assert Image.open(p).size[0] > 100
    rows = json.loads((tmp_path / "commands.json").read_text())
    assert set(rows) == {"fig4", "fig5", "fig6"}
    assert all(r["valid"] and r["excited_c_in_region"] > 0 for r in rows.values())
    assert "fig4" in out and "eleven" in out


# 50 (the default size) wherever the size is not the point: the reflex's programs for one and two 50 x 50
# retinas are the suite's own; 37 stands for any other size
@pytest.mark.parametrize("fmt, size", [("png", 50), ("jpg", 50), ("png", 37)])
def test_grasp_on_a_photo_like_picture(tmp_path, capsys, fmt, size):
    pic = _photo(tmp_path / f"table.{fmt}", [BAR, DISC], quality=80 if fmt == "jpg" else None)
    code, out, err = _run(["grasp", str(pic), "--size", str(size), "--out", str(tmp_path)], capsys)
    assert code == 0, err
    rec = json.loads((tmp_path / "table_command.json").read_text())
    assert rec["valid"] and rec["retina_size"] == size
    assert (tmp_path / "table_grasp.png").exists()
    # the hand takes the bar (the disc is 14 units across), at one of its ends, along its axis
    col, row = rec["palm_pixel"]["column"], rec["palm_pixel"]["row"]
    ends = [(np.array([332, 135]), 0.0), (np.array([102, 165]), math.pi)]  # pixel, axis direction
    dist = [np.hypot(col - e[0], row - e[1]) for e, _ in ends]
    assert min(dist) < 3 * PX * 64 / size
    axis = math.atan2(30, 230)  # the bar rises 30 px over 230 px: in retina y (up) that is +7.4 degrees
    along = [abs(math.remainder(rec["theta"] - (a + math.pi + axis), 2 * math.pi)) for _, a in ends]
    assert along[int(np.argmin(dist))] < math.radians(20)


def test_grasp_invert(tmp_path, capsys):
    pic = _photo(tmp_path / "dark.png", [BAR])
    inverted = Image.fromarray(255 - np.asarray(Image.open(pic)))
    inverted.save(tmp_path / "light.png")
    code, _, err = _run(["grasp", str(tmp_path / "light.png"), "--size", "50", "--invert", "--out",
                         str(tmp_path)], capsys)
    assert code == 0, err
    plain = load_retina(pic, 50)
    light = load_retina(tmp_path / "light.png", 50, polarity="light")
    assert plain.levels.polarity == "dark"
    assert load_retina(tmp_path / "light.png", 50).levels.polarity == "light"  # auto: from the border
    assert np.allclose(light.retina, plain.retina, atol=0.02)


def test_grasp_bad_input(tmp_path, capsys):
    (tmp_path / "junk.png").write_bytes(b"not a picture at all")
    Image.new("RGB", (120, 90), (230, 230, 230)).save(tmp_path / "blank.png")
    disc = _photo(tmp_path / "disc.png", [("ellipse", [100, 50, 400, 350])])
    for path, code, words in [(tmp_path / "junk.png", 2, "cannot read"),
                              (tmp_path / "missing.png", 2, "no such file"),
                              (tmp_path / "blank.png", 2, "empty image"),
                              (disc, 1, "nothing graspable")]:
        got, _, err = _run(["grasp", str(path), "--size", "50", "--out", str(tmp_path)], capsys)
        assert got == code, err
        _one_line_error(err)
        assert words in err
    got, _, err = _run(["grasp", str(disc), "--size", "4"], capsys)
    assert got == 2 and "--size" in err


@pytest.mark.slow
def test_no_traceback_from_the_console_entry():
    r = subprocess.run([sys.executable, "-m", "tectum.cli", "grasp", "/nonexistent/picture.png"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    _one_line_error(r.stderr)


@pytest.mark.parametrize("sub", [[], ["demo"], ["grasp"], ["evaluate"]])
def test_help(sub, capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(sub + ["--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert "usage: tectum" in out
    for word in {"demo": ["--out"], "grasp": ["--size", "--invert", "--out"],
                 "evaluate": ["--n", "--families", "--engine", "--save-failures"]}.get(sub[0] if sub else "", []):
        assert word in out


def test_evaluate_native_with_failures(tmp_path, capsys):
    summary = tmp_path / "summary.json"
    code, out, err = _run(["evaluate", "--n", "2", "--families", "bar", "too_wide", "--engine", "native",
                           "--batch", "3", "--json", str(summary), "--save-failures", str(tmp_path / "f")],
                          capsys)
    assert code == 0, err
    res = json.loads(summary.read_text())["families"]
    assert res["bar"]["trials"] == 2 and res["all"]["trials"] == 4
    assert "too_wide" in out and "trials" in err  # the table on stdout, the progress bar on stderr
    failures = round(res["all"]["trials"] * (1 - res["all"]["success"]))
    assert failures >= 1  # objects too wide for the hand
    assert len(list((tmp_path / "f").glob("*_retina.png"))) == failures


def test_evaluate_never_attempts_a_declined_command(tmp_path, capsys, monkeypatch):
    """The reflex's commands on bars, every one declined: nothing is attempted, nothing succeeds (the
    trials once got bare rows and grasped anyway)."""
    import tectum

    real = tectum.reflex
    monkeypatch.setattr(tectum, "reflex", lambda r, *a, **k: real(r, *a, **k)._replace(valid=np.zeros(len(r), bool)))
    summary = tmp_path / "s.json"
    code, _, err = _run(["evaluate", "--n", "2", "--families", "bar", "--engine", "native", "--json",
                         str(summary)], capsys)
    res = json.loads(summary.read_text())["families"]["all"]
    assert code == 1, err
    assert res["valid"] == 0 and res["attempted"] == 0 and res["success"] == 0
    monkeypatch.setattr(tectum, "reflex", real)
    code, _, err = _run(["evaluate", "--n", "2", "--families", "bar", "--engine", "native", "--json",
                         str(summary)], capsys)
    res = json.loads(summary.read_text())["families"]["all"]
    assert code == 0 and res["valid"] == 1 and res["success"] == 1  # the same bars, not declined


def test_auto_engine(monkeypatch):
    import jax

    assert cli.resolve_engine("auto") == ("native" if jax.default_backend() == "cpu" else "mjx")
    monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
    assert cli.resolve_engine("auto") == "mjx"
    monkeypatch.setattr(jax, "default_backend", lambda: "cpu")
    assert cli.resolve_engine("auto") == "native"
    assert cli.resolve_engine("mjx") == "mjx"


@pytest.mark.slow
def test_evaluate_mjx_success_within_valid(tmp_path, capsys):
    summary = tmp_path / "s.json"
    code, _, err = _run(["evaluate", "--n", "2", "--families", "bar", "too_wide", "--engine", "mjx",
                         "--batch", "4", "--json", str(summary)], capsys)
    res = json.loads(summary.read_text())
    assert res["engine"] == "mjx"
    for f in res["families"].values():
        assert f["success"] <= f["attempted"] <= f["valid"]
    assert res["families"]["too_wide"]["success"] == 0


def test_unusable_outputs_are_refused_before_any_work(tmp_path, capsys):
    (tmp_path / "file").write_text("")
    for argv, words in [(["evaluate", "--n", "1", "--json", str(tmp_path / "no" / "s.json")], "--json"),
                        (["evaluate", "--n", "1", "--json", str(tmp_path)], "is a folder"),
                        (["evaluate", "--n", "1", "--save-failures", str(tmp_path / "file")], "--save-failures"),
                        (["grasp", str(tmp_path / "any.png"), "--out", str(tmp_path / "file")], "--out"),
                        (["demo", "--out", str(tmp_path / "file" / "x")], "--out")]:
        code, out, err = _run(argv, capsys)
        assert code == 2, err
        _one_line_error(err)
        assert words in err and "trials" not in err and not out


def test_grasp_several_pictures_and_a_folder(tmp_path, capsys):
    pics = tmp_path / "pics"
    pics.mkdir()
    _photo(pics / "one.png", [BAR])
    _photo(pics / "two.png", [BAR], seed=3)
    (pics / "notes.txt").write_text("not a picture")
    code, out, err = _run(["grasp", str(pics), "--size", "50", "--out", str(tmp_path / "o")], capsys)
    assert code == 0, err
    assert {p.name for p in (tmp_path / "o").glob("*.json")} == {"one_command.json", "two_command.json"}
    for name in ("one", "two"):
        rec = json.loads((tmp_path / "o" / f"{name}_command.json").read_text())
        assert rec["valid"] and rec["polarity"] == "dark" and "border" in rec["polarity_reason"]
    # one bad picture among good ones: reported on its own line, the others still done
    (pics / "junk.png").write_bytes(b"junk")
    code, out, err = _run(["grasp", str(pics / "junk.png"), str(pics / "one.png"), "--size", "50",
                           "--out", str(tmp_path / "o2")], capsys)
    assert code == 2 and "junk.png" in err and "cannot read" in err
    assert (tmp_path / "o2" / "one_command.json").exists()


def test_no_hint_to_invert_when_the_polarity_was_given(tmp_path, capsys):
    disc = _photo(tmp_path / "disc.png", [("ellipse", [100, 50, 400, 350])])
    for flags in (["--invert"], ["--polarity", "dark"]):
        code, _, err = _run(["grasp", str(disc), "--size", "50", "--out", str(tmp_path), *flags], capsys)
        assert code in (1, 2) and "try --" not in err


def test_help_and_version_import_no_jax():
    code = ("import sys\nfrom tectum import cli\nfor argv in (['--help'], ['--version'], ['grasp', '--help']):\n"
            "    try:\n        cli.main(argv)\n    except SystemExit as e:\n        assert e.code == 0\n"
            "print('JAX' if 'jax' in sys.modules else 'NO JAX')")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().endswith("NO JAX")
    import tectum

    assert f"tectum {tectum.__version__}" in r.stdout


def test_evaluate_bad_family(capsys):
    code, _, err = _run(["evaluate", "--n", "1", "--families", "spoon"], capsys)
    assert code == 2
    _one_line_error(err)
