"""Sphinx configuration: the API reference from the docstrings, and the project's pages.

Build (warnings are errors in CI): ``python -m sphinx -W -b html docs docs/_build``.

Pages generated at build time into ``docs/_generated/`` (not committed):
the README with its links pointed into the site, ``benchmarks/RESULTS.md``,
one page per notebook (its markdown cells as text, its code cells as code;
not executed here, the tests execute them), and one API page per public
module, found by walking the package so that modules that move need no edit.
"""

from __future__ import annotations

import importlib
import pkgutil
import re
import sys
from pathlib import Path

DOCS = Path(__file__).resolve().parent
ROOT = DOCS.parent
GENERATED = DOCS / "_generated"
sys.path.insert(0, str(ROOT))

import otsil  # noqa: E402

project = "otsil"
author = "the otsil developers"
copyright = "the otsil developers, MIT licence"
release = version = otsil.__version__

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.mathjax",
    "numpydoc",
    "myst_parser",
]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
exclude_patterns = ["_build", "README.md"]
myst_enable_extensions = ["dollarmath", "amsmath"]
myst_heading_anchors = 4
autodoc_typehints = "none"  # numpydoc sections carry the types
autodoc_member_order = "bysource"
autodoc_default_options = {"members": True, "show-inheritance": True}
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
html_theme = "alabaster"
html_static_path: list[str] = []

#: Modules left out of the API reference: the command line, private helpers,
#: the experiment scripts (documented by ``otsil experiment`` and results.md).
SKIP = re.compile(r"^otsil\.(cli|__main__|demo|experiments)(\.|$)|\._")


def _public_modules() -> list[str]:
    names = []
    for info in pkgutil.walk_packages(otsil.__path__, "otsil."):
        if not SKIP.search(info.name):
            names.append(info.name)
    return sorted(names)


def _write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    if not path.exists() or path.read_text(encoding="utf-8") != text:
        path.write_text(text, encoding="utf-8")  # unchanged files keep Sphinx's cache valid


def _api_pages() -> None:
    modules = _public_modules()
    lines = ["API reference", "=============", "", ".. toctree::", "   :maxdepth: 1", ""]
    lines += [f"   {m}" for m in modules]
    _write(GENERATED / "api" / "index.rst", "\n".join(lines) + "\n")
    for m in modules:
        importlib.import_module(m)  # fail here, clearly, if a module does not import
        title = f"``{m}``"
        _write(
            GENERATED / "api" / f"{m}.rst",
            f"{title}\n{'=' * len(title)}\n\n.. automodule:: {m}\n",
        )


def _notebook_pages() -> list[str]:
    """Each jupytext notebook as a page: markdown cells as text, code cells as code blocks."""
    import jupytext

    names = []
    for path in sorted((ROOT / "notebooks").glob("[0-9][0-9]_*.py")):
        nb = jupytext.read(path)
        parts = []
        for cell in nb.cells:
            if cell.cell_type == "markdown":
                parts.append(cell.source)
            elif cell.source.strip():
                parts.append(f"```python\n{cell.source}\n```")
        parts.append(
            f"*Source: `notebooks/{path.name}`, a jupytext notebook; run it with "
            f"`python notebooks/{path.name}` or open it in Jupyter.*"
        )
        _write(GENERATED / "notebooks" / f"{path.stem}.md", "\n\n".join(parts) + "\n")
        names.append(path.stem)
    lines = ["# Notebooks", "", "```{toctree}", ":maxdepth: 1", "", *names, "```", ""]
    _write(GENERATED / "notebooks" / "index.md", "\n".join(lines))
    return names


def _link(target: str, notebooks: list[str]) -> str | None:
    """Where a README link goes inside the site (from ``_generated/``), or None for text."""
    if re.match(r"^[a-z]+://|^#", target):
        return target
    if target.startswith("docs/"):
        return "../" + target[len("docs/") :]
    if target == "benchmarks/RESULTS.md":
        return "benchmarks.md"
    if target.rstrip("/") in ("notebooks", "notebooks/README.md"):
        return "notebooks/index.md"
    stem = Path(target).stem
    if target.startswith("notebooks/") and stem in notebooks:
        return f"notebooks/{stem}.md"
    return None


def _readme_page(notebooks: list[str]) -> None:
    def fix(match: re.Match) -> str:
        bang, text, target = match.group(1), match.group(2), match.group(3)
        where = _link(target, notebooks)
        if where is None:  # a repository file with no page: name it
            return f"{text} (`{target}` in the repository)"
        return f"{bang}[{text}]({where})"

    text = (ROOT / "README.md").read_text(encoding="utf-8")
    text = re.sub(r"(!?)\[([^\]]*)\]\(([^)\s]+)\)", fix, text)
    _write(GENERATED / "readme.md", text)
    _write(GENERATED / "benchmarks.md", (ROOT / "benchmarks" / "RESULTS.md").read_text("utf-8"))


_BARS = re.compile(r"\|([^|`\n]+)\|")
_LITERAL = re.compile(r"(``.*?``|`[^`]*`)")


def _escape_bars(app, what, name, obj, options, lines) -> None:
    """Read ``|x − y|`` in docstrings as absolute values, not reST substitutions.

    The docstrings write norms in plain text for ``help()``; reST would take
    them for substitution references. Literal spans are left alone.
    """
    for k, line in enumerate(lines):
        parts = _LITERAL.split(line)
        for i in range(0, len(parts), 2):  # even parts are outside literals
            parts[i] = _BARS.sub(r"\\|\1\\|", parts[i])
        lines[k] = "".join(parts)


def setup(app) -> None:
    app.connect("autodoc-process-docstring", _escape_bars, priority=400)


notebook_names = _notebook_pages()
_readme_page(notebook_names)
_api_pages()
