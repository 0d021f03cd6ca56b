"""Code style: ruff-clean, short transport functions, no import cycles."""

import ast
import io
import shutil
import subprocess
import tokenize
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_ruff_clean():
    ruff = shutil.which("ruff")
    if ruff is None:
        pytest.skip("ruff is not installed (pip install -e '.[test]')")
    result = subprocess.run(
        [ruff, "check", "otsil", "tests", "benchmarks"], cwd=ROOT, capture_output=True, text=True
    )
    assert result.returncode == 0, result.stdout + result.stderr


# --- structure of the transport sub-package, and no import cycles (issue 16) ---

PACKAGE = ROOT / "otsil"
TRANSPORT = PACKAGE / "ot"
MAX_CODE_LINES = 60
MAX_PRIVATE_POSITIONAL = 6


def _docstring_lines(tree) -> set[int]:
    """Line numbers of every docstring (module, class, function) in a module."""
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
                if isinstance(body[0].value.value, str):
                    out.update(range(body[0].lineno, body[0].end_lineno + 1))
    return out


def _code_lines(source: str) -> set[int]:
    """Lines holding a token of code (not a comment, blank or continuation-only line)."""
    skip = {tokenize.COMMENT, tokenize.NL, tokenize.NEWLINE, tokenize.INDENT, tokenize.DEDENT}
    skip |= {tokenize.ENCODING, tokenize.ENDMARKER}
    lines = set()
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type not in skip:
            lines.update(range(tok.start[0], tok.end[0] + 1))
    return lines


def _functions(path: Path):
    source = path.read_text()
    tree = ast.parse(source)
    code = _code_lines(source) - _docstring_lines(tree)
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            body = set(range(node.body[0].lineno, node.end_lineno + 1))
            yield node, len(body & code)


def _transport_modules():
    paths = sorted(TRANSPORT.glob("*.py"))
    assert len(paths) >= 5, "the transport sub-package otsil/ot is missing"
    return paths


def test_transport_functions_are_short():
    long = [
        f"{path.name}:{node.name} has {n} lines of code"
        for path in _transport_modules()
        for node, n in _functions(path)
        if n > MAX_CODE_LINES
    ]
    assert not long, long


def test_transport_private_helpers_take_few_positional_arguments():
    wide = []
    for path in _transport_modules():
        for node, _ in _functions(path):
            n = len(node.args.posonlyargs) + len(node.args.args)
            if node.name.startswith("_") and not node.name.startswith("__"):
                if n > MAX_PRIVATE_POSITIONAL:
                    wide.append(f"{path.name}:{node.name} takes {n} positional arguments")
    assert not wide, wide


def test_the_style_checks_can_fail(tmp_path):
    """The two checks above on a module that breaks both rules."""
    body = "\n".join(f"    x{k} = {k}  # a comment" for k in range(MAX_CODE_LINES + 1))
    path = tmp_path / "bad.py"
    path.write_text(f'def _f(a, b, c, d, e, f, g):\n    """Doc."""\n{body}\n')
    ((node, n),) = list(_functions(path))
    assert n == MAX_CODE_LINES + 1 and len(node.args.args) == 7


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def _imports(path: Path, modules: set[str]) -> set[str]:
    """otsil modules imported at module level (not inside functions) by ``path``."""
    tree = ast.parse(path.read_text())
    name = _module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = set()
    for node in tree.body:
        stmts = [node]
        if isinstance(node, ast.If | ast.Try):  # guarded imports at module level
            stmts = list(ast.walk(node))
        for stmt in stmts:
            if isinstance(stmt, ast.Import):
                out.update(a.name for a in stmt.names)
            elif isinstance(stmt, ast.ImportFrom):
                base = stmt.module or ""
                if stmt.level:
                    base = ".".join(package.split(".")[: len(package.split(".")) - stmt.level + 1])
                    base = f"{base}.{stmt.module}" if stmt.module else base
                out.add(base)
                out.update(f"{base}.{a.name}" for a in stmt.names)
    # a name imported from a package is its submodule when there is one
    return {m for m in out if m in modules and m != name}


def _graph():
    paths = [p for p in PACKAGE.rglob("*.py") if "__pycache__" not in p.parts]
    modules = {_module_name(p) for p in paths}
    return {_module_name(p): _imports(p, modules) for p in paths}


def _cycle(graph):
    """One import cycle as a list of modules, or None (depth-first search)."""
    state, stack = {}, []

    def visit(node):
        state[node] = "open"
        stack.append(node)
        for dep in sorted(graph.get(node, ())):
            # a package's __init__ importing its own submodules is not a cycle back
            if dep.startswith(node + "."):
                continue
            if state.get(dep) == "open":
                return stack[stack.index(dep) :] + [dep]
            if dep not in state:
                found = visit(dep)
                if found:
                    return found
        stack.pop()
        state[node] = "done"
        return None

    for node in sorted(graph):
        if node not in state:
            found = visit(node)
            if found:
                return found
    return None


def test_no_import_cycle_among_otsil_modules():
    graph = _graph()
    assert "otsil.ot.api" in graph["otsil.ot"]
    assert _cycle(graph) is None, " -> ".join(_cycle(graph))


def test_the_cycle_check_finds_a_cycle():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) is None
