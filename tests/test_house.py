"""The house's structure, read from the source with ``ast``: no import cycle between modules or between
packages, the reflex (``tectum``) imports neither ``tectum.sim`` nor ``bench``, no module uses another
module's private name, and what ``import tectum`` and ``import tectum.sim.scenes`` pull in (a fresh
interpreter, a few seconds).

Every ``import`` counts, at module level or inside a function: a lazy import hides a cycle from the
interpreter, not from a reader.
"""
import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import ROOT

ROOT = Path(ROOT)
# source folder -> the dotted package it installs as (pyproject.toml: sim/ is tectum.sim, bench/ runs
# from the checkout)
PACKAGES = {"tectum": "tectum", "sim": "tectum.sim", "bench": "bench"}


def _modules():
    """``{dotted name: (path, is_package)}`` of every project module."""
    out = {}
    for folder, dotted in PACKAGES.items():
        for path in sorted((ROOT / folder).rglob("*.py")):
            rel = path.relative_to(ROOT / folder).with_suffix("")
            parts = [] if rel.name == "__init__" and rel.parent == Path(".") else list(rel.parts)
            if parts and parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join([dotted] + parts)] = (path, path.name == "__init__.py")
    return out


MODULES = _modules()


def _imports(name):
    """``[(module imported, names taken from it, line)]`` of module ``name``, relative imports resolved;
    ``from P import m`` of a submodule ``P.m`` is an import of ``P.m``."""
    path, is_pkg = MODULES[name]
    here = name if is_pkg else name.rpartition(".")[0]
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(a.name, (), node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = here.split(".")
                up = up[:len(up) - (node.level - 1)]
                base = ".".join(up + ([base] if base else []))
            for a in node.names:
                sub = f"{base}.{a.name}"
                out.append((sub, (), node.lineno) if sub in MODULES else (base, (a.name,), node.lineno))
    return out


def _graph():
    return {m: sorted({t for t, _, _ in _imports(m) if t in MODULES and t != m}) for m in MODULES}


def _cycles(graph):
    """Strongly connected components with more than one node (Tarjan)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def _layer(module):
    """The package a module belongs to: the reflex, the simulation, and above both the command line
    and the benchmarks."""
    if module == "tectum.cli":
        return "cli"
    if module.startswith("tectum.sim"):
        return "sim"
    return "bench" if module.startswith("bench") else "tectum"


def test_the_walk_finds_the_house():
    assert {"tectum.reflex", "tectum._lanes", "tectum.sim", "tectum.sim.trials", "bench.trials"} <= set(MODULES)
    assert "tectum.sim.scenes" in _graph()["tectum.sim"]
    assert _cycles({"a": ["b"], "b": ["c"], "c": ["a"], "d": ["a"]}) == [["a", "b", "c"]]


def test_no_import_cycle_between_modules():
    assert _cycles(_graph()) == []


def test_no_import_cycle_between_packages_and_the_reflex_stands_alone():
    allowed = {"tectum": {"tectum"}, "sim": {"sim", "tectum"}, "cli": {"cli", "sim", "tectum"},
               "bench": {"bench", "sim", "tectum"}}
    bad = [(m, t) for m, ts in _graph().items() for t in ts if _layer(t) not in allowed[_layer(m)]]
    assert bad == []
    layers = {}
    for m, ts in _graph().items():
        layers.setdefault(_layer(m), set()).update(_layer(t) for t in ts if _layer(t) != _layer(m))
    assert _cycles({k: sorted(v) for k, v in layers.items()}) == []


_NAMEDTUPLE_API = ("_fields", "_replace", "_asdict", "_make", "_field_defaults")  # public, by design
_DOCUMENTED = ("os._exit",)  # libraries' public names that merely start with "_"


def _private(name):
    return name.startswith("_") and not name.startswith("__") and name not in _NAMEDTUPLE_API


def test_no_module_uses_another_modules_private_name():
    """No ``from m import _x`` or ``m._x`` of another module (a project module or a library's), and a
    private module (``tectum._lanes``) is imported only from inside its own package."""
    bad = []
    for name, (path, _) in MODULES.items():
        tree = ast.parse(path.read_text(), str(path))
        aliases = {}
        for target, names, line in _imports(name):
            for n in names:
                if _private(n):
                    bad.append(f"{name}:{line} from {target} import {n}")
            parts = target.split(".")
            for k, part in enumerate(parts):
                owner = ".".join(parts[:k])
                if _private(part) and not (name == owner or name.startswith(owner + ".")):
                    bad.append(f"{name}:{line} imports the private module {target}")
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                for a in node.names:
                    aliases[a.asname or a.name.split(".")[0]] = a.name
            elif isinstance(node, ast.ImportFrom):
                for a in node.names:
                    aliases[a.asname or a.name] = a.name
        for node in ast.walk(tree):
            if isinstance(node, ast.Attribute) and _private(node.attr):
                root = node.value
                while isinstance(root, ast.Attribute):
                    root = root.value
                if isinstance(root, ast.Name) and root.id in aliases and root.id != "self" \
                        and ast.unparse(node) not in _DOCUMENTED:
                    bad.append(f"{name}:{node.lineno} {ast.unparse(node)}")
    assert bad == []


_PROBE = """
import json, sys
import {module}
print(json.dumps(sorted(m for m in sys.modules if m.split(".")[0] in ("mujoco", "bench", "tectum"))))
"""


@pytest.mark.parametrize("module, forbidden", [
    ("tectum", ("mujoco", "tectum.sim", "bench")),
    ("tectum.sim.scenes", ("mujoco", "bench")),
    ("tectum.sim.trials", ("bench",)),
])
def test_what_an_import_pulls_in(module, forbidden):
    p = subprocess.run([sys.executable, "-c", _PROBE.format(module=module)], cwd=ROOT, capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 0, p.stderr[-2000:]
    loaded = json.loads(p.stdout.strip().splitlines()[-1])
    assert [m for m in loaded if any(m == f or m.startswith(f + ".") for f in forbidden)] == []
    assert "Failed to import" not in p.stdout + p.stderr  # mujoco-mjx's notice that Warp is absent


def test_only_the_warp_is_absent_notice_is_quieted():
    from tectum.sim._quiet import WARP_ABSENT

    assert WARP_ABSENT.match("Failed to import warp: No module named 'warp'\n")
    assert WARP_ABSENT.match("Failed to import mujoco_warp: No module named 'warp'")
    assert not WARP_ABSENT.match("Failed to import warp: libcuda.so.1: cannot open shared object file")
    assert not WARP_ABSENT.match("Failed to import mujoco_warp: No module named 'numpy'")
