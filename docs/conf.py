"""Sphinx configuration of the sb3_egonav documentation.

Build (offline, warnings are errors)::

    pip install -e ".[docs]"
    sphinx-build -W --keep-going -b html docs docs/_build/html
"""

from __future__ import annotations

import os
import sys

_ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), ".."))
sys.path.insert(0, _ROOT)
os.environ.setdefault("MPLBACKEND", "Agg")

import sb3_egonav  # noqa: E402

project = "sb3_egonav"
author = "sb3_egonav authors"
copyright = "2026, sb3_egonav authors"
release = sb3_egonav.__version__
version = release

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
]

source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
exclude_patterns = ["_build"]
templates_path: list[str] = []

# Markdown: heading anchors so that [text](page.md#a-heading) links resolve (and are checked).
myst_heading_anchors = 3
myst_enable_extensions = ["colon_fence"]

# The API reference: Google-style docstrings, members in source order, no private names.
napoleon_google_docstring = True
napoleon_numpy_docstring = False
napoleon_use_rtype = False
autodoc_member_order = "bysource"
autodoc_typehints = "description"
autodoc_typehints_format = "short"
autodoc_default_options = {"members": True, "show-inheritance": False}
autodoc_preserve_defaults = False

html_theme = "alabaster"
html_title = f"sb3_egonav {release}"
html_static_path: list[str] = []
html_theme_options = {
    "description": "Realistic PointNav for Stable-Baselines3",
    "fixed_sidebar": True,
}

# -- references ---------------------------------------------------------------------------------
# Nitpicky: every cross-reference must resolve, so a broken one fails the build (``-W``). The
# docs are built offline, without intersphinx inventories, so references to other libraries'
# types (numpy, torch, gymnasium, SB3, the standard library) are not checked.
nitpicky = True
_EXTERNAL = (
    "numpy", "np", "torch", "nn", "collections", "pathlib", "os", "gymnasium", "gym", "spaces",
    "stable_baselines3", "sb3_contrib", "types", "typing", "statistics", "argparse", "io",
)
nitpick_ignore_regex = [
    (r"py:.*", r"(" + "|".join(_EXTERNAL) + r")(\..*)?"),
    (r"py:.*", r"[A-Za-z ,/]*(Error|Exception|Warning)"),
    (r"py:.*", r"(Path|Any|Callable|Iterable|Iterator|Mapping|Sequence|Generator|GymEnv|VecEnv|"
               r"Schedule|BaseFeaturesExtractor)"),
]
nitpick_ignore_regex += [
    (r"py:.*", r"(.*\.)?_[A-Za-z]\w*"),  # private names
]


def _public_target(domain, target: str, objtype: str, context: str | None):
    """The documented object a reference written against a module path (or a bare name) means.

    Docstrings name objects where they are defined (``sb3_egonav.scenes.mesh.scene_from_mesh``,
    ``records.format_table`` or just ``Episode``); the reference documents them under their
    public name (``sb3_egonav.scenes.scene_from_mesh``). A reference resolves to the one
    documented object whose name ends with the longest tail of the target and whose package
    contains the target's module; a module reference to the closest documented package above it.
    """
    if objtype == "mod":
        if not target.startswith("sb3_egonav") and context:
            target = f"{context}.{target}"
        if not _exists(target):
            return None
        parts = target.split(".")
        for k in range(len(parts) - 1, 0, -1):
            name = ".".join(parts[:k])
            if name in domain.modules:
                return domain.modules[name]
        return None
    parts = target.split(".")
    absolute = target.startswith("sb3_egonav.")
    for k in range(len(parts), 0, -1):
        tail = ".".join(parts[-k:])
        head = ".".join(parts[:-k])
        entries = {}
        for name, entry in domain.objects.items():
            if entry.aliased or not (name == tail or name.endswith("." + tail)):
                continue
            package = name[: -len(tail)].rstrip(".")
            if absolute and head and not head.startswith(package):
                continue
            entries[(entry.docname, entry.node_id)] = entry
        if len(entries) == 1:
            return next(iter(entries.values()))
        if entries:
            return None
    return None


def _exists(dotted: str) -> bool:
    """Whether ``dotted`` names a module or an attribute reachable from one (imports it)."""
    import importlib

    parts = dotted.split(".")
    for k in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:k]))
        except Exception:  # not a module (or not importable): try a shorter one
            continue
        try:
            for attr in parts[k:]:
                obj = getattr(obj, attr)
        except AttributeError:
            return False
        return True
    return False


def _source_contexts(node) -> list[str]:
    """Modules a reference in a docstring may be relative to.

    A docstring reference's source reads ``<file>:docstring of <name>``: the modules above
    ``<name>`` and the module of ``<file>`` (where the object is defined when ``<name>`` is
    its public name).
    """
    path, sep, name = (node.source or "").partition(":docstring of ")
    if not sep:
        return []
    parts = name.strip().split(".")
    contexts = [".".join(parts[:k]) for k in range(len(parts), 0, -1)]
    rel = os.path.relpath(path, _ROOT)
    if rel.endswith(".py") and not rel.startswith(".."):
        mod = rel[: -len(".py")].replace(os.sep, ".")
        contexts.append(mod[: -len(".__init__")] if mod.endswith(".__init__") else mod)
    return contexts


def _resolve_public(app, env, node, contnode):
    """Resolve a reference to its public page, or accept an existing undocumented name unlinked.

    A reference fails the build only when it names nothing: an object neither documented nor
    found in the code (a renamed or removed name, a typo).
    """
    if node.get("refdomain") != "py":
        return None
    from sphinx.util.nodes import make_refnode

    target = node["reftarget"].lstrip("~.")
    domain = env.get_domain("py")
    entry = _public_target(domain, target, node.get("reftype", ""), node.get("py:module"))
    if entry is not None:
        return make_refnode(app.builder, node["refdoc"], entry.docname, entry.node_id, contnode)
    mod, cls = node.get("py:module"), node.get("py:class")
    contexts = ["", "builtins."] + [f"{c}." for c in _source_contexts(node)]
    if mod:
        contexts += [f"{mod}.{cls}." if cls else f"{mod}.", f"{mod}."]
    if any(_exists(c + target) for c in contexts):
        return contnode
    return None


def _keep_attribute_prose(app, what, name, obj, options, lines):
    """Keep napoleon from reading an attribute's first words as its type.

    Napoleon parses the first line of an attribute, data or property docstring as
    ``type: description``; this project's docstrings are prose (``One line: ...``), so a first
    line whose text before the colon is several words gets an empty RST line (``\\ ``) before it,
    which napoleon takes as the (type-less) description's start.
    """
    if what not in ("attribute", "data", "property") or not lines:
        return
    head, colon, _ = lines[0].partition(":")
    if colon and " " in head.strip() and "`" not in head:
        lines.insert(0, "\\ ")


def setup(app):
    app.connect("missing-reference", _resolve_public)
    # before napoleon (priority 500) converts the docstring
    app.connect("autodoc-process-docstring", _keep_attribute_prose, priority=400)
    return {"parallel_read_safe": True}
