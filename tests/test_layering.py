"""The package's layers, read from the source: every import runs down the documented order.

Every module is parsed; its imports of the package, module-level and inside functions alike,
and the module paths it names in strings (lazy exports, entry points) must point to its own
layer or one below. Two exceptions, both listed by the tests below:

* deprecated aliases of moved names (``sb3_egonav._deprecated``), which point to the new place;
* nothing else: a function-level import is only there to keep a module light, and
  :func:`test_function_level_imports_keep_modules_light` checks that each one does (the imported
  module loads a heavy library — torch, pybullet, SB3, matplotlib, scipy — that the importing
  module does not load at import time).
"""

from __future__ import annotations

import ast
import re
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "sb3_egonav"

#: The layers, bottom up (README "Layout"). A module may import its own layer and those below.
LAYERS: list[tuple[str, ...]] = [
    ("geometry", "actions", "metrics", "fileio", "console", "networks", "pretrained", "_deprecated"),
    ("scenes",),
    ("sim",),
    ("tasks",),
    ("envs",),
    ("odometry",),
    ("wrappers",),
    ("make",),
    ("policies",),
    ("agents",),
    ("rollout",),
    ("evaluation",),
    ("pipelines",),
    ("cli",),
]
LEVEL = {name: i for i, names in enumerate(LAYERS) for name in names}
#: Libraries whose import costs seconds or pulls native code; ``import sb3_egonav`` loads none.
HEAVY = ("torch", "pybullet", "pybullet_utils", "stable_baselines3", "sb3_contrib", "rl_zoo3", "matplotlib",
         "scipy", "skfmm", "trimesh", "PIL", "imageio", "imageio_ffmpeg", "tqdm", "small_gicp", "ray")
_MODULE_STRING = re.compile(r"sb3_egonav(\.[A-Za-z_]\w*)+(:[A-Za-z_]\w*)?")
_DEPRECATION_CALLS = ("moved_module", "moved_name")


@dataclass(frozen=True)
class Ref:
    """A reference from one module of the package to another."""

    source: str  # dotted module name
    target: str  # dotted module name (or a name inside a module)
    line: int
    function_level: bool
    kind: str  # "import", "string" or "deprecated"


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in sorted(ROOT.rglob("*.py"))}


def _resolve_relative(module: str, is_package: bool, level: int, name: str | None) -> str:
    base = module.split(".") if is_package else module.split(".")[:-1]
    base = base[: len(base) - (level - 1)]
    return ".".join(base + ([name] if name else []))


class _Visitor(ast.NodeVisitor):
    def __init__(self, module: str, is_package: bool) -> None:
        self.module, self.is_package = module, is_package
        self.depth = 0
        self.refs: list[Ref] = []
        self._deprecated_nodes: set[int] = set()

    def _add(self, target: str, node: ast.AST, kind: str) -> None:
        self.refs.append(Ref(self.module, target, node.lineno, self.depth > 0, kind))

    def _function(self, node: ast.AST) -> None:
        self.depth += 1
        self.generic_visit(node)
        self.depth -= 1

    visit_FunctionDef = visit_AsyncFunctionDef = visit_Lambda = _function

    def visit_Import(self, node: ast.Import) -> None:
        for alias in node.names:
            if alias.name.startswith("sb3_egonav"):
                self._add(alias.name, node, "import")

    def visit_ImportFrom(self, node: ast.ImportFrom) -> None:
        if node.level:
            mod = _resolve_relative(self.module, self.is_package, node.level, node.module)
        else:
            mod = node.module or ""
        if not mod.startswith("sb3_egonav"):
            return
        for alias in node.names:
            self._add(f"{mod}.{alias.name}" if mod == "sb3_egonav" else mod, node, "import")

    def visit_Call(self, node: ast.Call) -> None:
        fn = node.func
        name = fn.id if isinstance(fn, ast.Name) else fn.attr if isinstance(fn, ast.Attribute) else ""
        if name in _DEPRECATION_CALLS:
            for arg in node.args:
                self._deprecated_nodes.add(id(arg))
        self.generic_visit(node)

    def visit_Assign(self, node: ast.Assign) -> None:
        if any(isinstance(t, ast.Name) and t.id == "_MOVED" for t in node.targets) and isinstance(
            node.value, ast.Dict
        ):
            for v in node.value.values:
                self._deprecated_nodes.add(id(v))
        self.generic_visit(node)

    def visit_Expr(self, node: ast.Expr) -> None:
        if isinstance(node.value, ast.Constant) and isinstance(node.value.value, str):
            return  # a docstring
        self.generic_visit(node)

    def visit_Constant(self, node: ast.Constant) -> None:
        # a string naming a module of the package (not a tag such as "sb3_egonav.egomotion")
        if (
            isinstance(node.value, str)
            and _MODULE_STRING.fullmatch(node.value)
            and node.value.split(":")[0].split(".")[1] in _top_names()
        ):
            kind = "deprecated" if id(node) in self._deprecated_nodes else "string"
            self._add(node.value.split(":")[0], node, kind)


@lru_cache(maxsize=1)
def _top_names() -> frozenset[str]:
    return frozenset(p.stem if p.suffix else p.name for p in ROOT.iterdir() if p.suffix == ".py" or
                     (p / "__init__.py").exists())


@lru_cache(maxsize=1)
def _refs() -> tuple[Ref, ...]:
    out: list[Ref] = []
    for module, path in _modules().items():
        tree = ast.parse(path.read_text(), filename=str(path))
        v = _Visitor(module, path.name == "__init__.py")
        v.visit(tree)
        out.extend(v.refs)
    return tuple(out)


def _layer(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else None


def _real_module(target: str) -> str:
    """The module a reference loads (``pkg.mod.name`` -> ``pkg.mod`` when ``name`` is no module)."""
    mods = _modules()
    while target not in mods and "." in target:
        target = target.rsplit(".", 1)[0]
    return target


def test_every_module_is_in_a_layer() -> None:
    top = {_layer(m) for m in _modules()} - {None}
    assert top <= set(LEVEL), f"modules outside the documented layers: {sorted(top - set(LEVEL))}"


def test_imports_run_down_the_layers() -> None:
    """No import (module- or function-level) or module string points to a higher layer."""
    bad = []
    for ref in _refs():
        src, dst = _layer(ref.source), _layer(_real_module(ref.target))
        if src is None or dst is None or ref.kind == "deprecated":
            continue  # the package's root module is the facade above every layer
        if dst not in LEVEL:
            bad.append(f"{ref.source}:{ref.line} names {ref.target}, in no layer")
        elif LEVEL[dst] > LEVEL[src]:
            where = "inside a function" if ref.function_level else "at module level"
            bad.append(f"{ref.source}:{ref.line} -> {ref.target} ({where}; {src} is below {dst})")
    assert not bad, "imports against the layer order:\n" + "\n".join(bad)


def test_references_name_existing_modules() -> None:
    mods = _modules()
    missing = [f"{r.source}:{r.line} -> {r.target}" for r in _refs() if _real_module(r.target) not in mods]
    assert not missing, missing


def test_deprecated_aliases_point_to_the_new_places() -> None:
    """The only references against the order are the deprecated aliases of moved names; each
    points to a module that exists and sits above or beside the alias."""
    deprecated = [r for r in _refs() if r.kind == "deprecated"]
    assert deprecated, "no deprecated aliases found (remove this test with the last of them)"
    mods = _modules()
    for r in deprecated:
        assert r.target in mods, f"{r.source}:{r.line}: the alias points to {r.target}, no such module"


def _heavy_closure() -> dict[str, frozenset[str]]:
    """Heavy libraries each module loads at import time (through module-level imports)."""
    direct_heavy: dict[str, set[str]] = {}
    direct_internal: dict[str, set[str]] = {}
    for module, path in _modules().items():
        tree = ast.parse(path.read_text())
        heavy, internal = set(), set()
        for node in tree.body:
            stmts = [node]
            if isinstance(node, ast.Try) or (isinstance(node, ast.If) and "TYPE_CHECKING" not in ast.unparse(node.test)):
                stmts = list(ast.walk(node))  # guarded module-level imports (typing-only ones never run)
            for s in stmts:
                names: list[str] = []
                if isinstance(s, ast.Import):
                    names = [a.name for a in s.names]
                elif isinstance(s, ast.ImportFrom) and not s.level and s.module:
                    names = [s.module] + ([f"{s.module}.{a.name}" for a in s.names] if s.module == "sb3_egonav"
                                          else [])
                elif isinstance(s, ast.ImportFrom) and s.level:
                    names = [_resolve_relative(module, path.name == "__init__.py", s.level, s.module)]
                for n in names:
                    if n.split(".")[0] in HEAVY:
                        heavy.add(n.split(".")[0])
                    elif n.startswith("sb3_egonav"):
                        internal.add(_real_module(n))
        direct_heavy[module], direct_internal[module] = heavy, internal

    # importing a.b.c runs a and a.b first; iterate to the fixed point (the graph has cycles)
    deps = {m: set(direct_internal[m]) | {".".join(m.split(".")[:i]) for i in range(1, m.count(".") + 1)}
            for m in direct_internal}
    closure = {m: set(h) for m, h in direct_heavy.items()}
    changed = True
    while changed:
        changed = False
        for m, ds in deps.items():
            before = len(closure[m])
            for d in ds:
                closure[m] |= closure.get(d, set())
            changed |= len(closure[m]) != before
    return {m: frozenset(h) for m, h in closure.items()}


def test_function_level_imports_keep_modules_light() -> None:
    """A function-level import of the package is there to keep its module light: the module it
    imports loads a heavy library that the importing module does not load at import time."""
    heavy = _heavy_closure()
    pointless = []
    for ref in _refs():
        if not ref.function_level or ref.kind != "import":
            continue
        target = _real_module(ref.target)
        if target == ref.source:
            continue
        if not heavy.get(target, frozenset()) - heavy.get(ref.source, frozenset()):
            pointless.append(f"{ref.source}:{ref.line} imports {target} inside a function")
    assert not pointless, (
        "function-level imports that keep nothing light (move them to the module level):\n"
        + "\n".join(pointless)
    )


@pytest.mark.parametrize("module", ["sb3_egonav", "sb3_egonav.envs", "sb3_egonav.wrappers", "sb3_egonav.odometry", "sb3_egonav.cli"])
def test_light_packages_stay_light(module: str) -> None:
    """``import sb3_egonav`` and the env, wrapper and odometry packages load no heavy library."""
    import subprocess
    import sys

    code = f"import sys, {module}; print(','.join(m for m in {HEAVY!r} if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "", f"import {module} loads {out.strip()}"
