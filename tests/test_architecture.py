"""The layout's rules, checked on the source (docs/architecture.md): no import cycle, no
import of another module's private name, and no new unit beyond about 60 lines (functions) or
200 (classes), docstrings not counted, besides the ones the architecture note names."""

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src"
COMPILED = {"stickslip.solver._kernel"}  # the C kernel's extension module (its bridge imports it)
LONG_UNITS = {  # named in docs/architecture.md, with the reason they stay
    "campaign/runner.py:Campaign", "campaign/batches.py:run_batch",
    "identify/calibration.py:Calibration", "identify/calibration.py:summaries",
    "diagnose/diagnosis.py:write_report",
    "solver/kernel_numpy.py:_integrate", "solver/kernel_numpy.py:_integrate_decoupled",
    "solver/kernel_numpy.py:_integrate_one", "solver/kernel_numpy.py:__init__",
    "cli.py:build_parser", "comparison/report.py:build_report", "identify/least_squares.py:fit",
    "demo.py:run", "config/parse.py:_uncertainty",
    "maps/map.py:StabilityMap", "maps/map.py:_assemble", "maps/sensitivity.py:sensitivity",
    "maps/figures.py:write_map_report",
}


def _modules():
    out = {}
    for path in (SRC / "stickslip").rglob("*.py"):
        name = ".".join(path.relative_to(SRC).with_suffix("").parts)
        out[name.removesuffix(".__init__")] = path
    return out


def _imports(modules):
    """module -> modules it imports (anywhere in it), and (module, private name) pairs."""
    def owner(name):
        while name and name not in modules:
            name = name.rpartition(".")[0]
        return name

    graph, private = {m: set() for m in modules}, []
    for module, path in modules.items():
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("stickslip"):
                for alias in node.names:
                    full = f"{node.module}.{alias.name}"
                    if full in COMPILED:
                        continue
                    graph[module].add(full if full in modules else owner(node.module))
                    if alias.name.startswith("_") and alias.name != "__version__":
                        private.append((module, full))
            elif isinstance(node, ast.Import):
                graph[module].update(owner(a.name) for a in node.names if a.name.startswith("stickslip"))
        graph[module].discard(module)
    return graph, private


def _cycle(graph):
    state, stack = {}, []

    def visit(u):
        state[u] = "open"
        stack.append(u)
        for v in sorted(graph[u]):
            if state.get(v) == "open":
                return stack[stack.index(v):] + [v]
            if v not in state and (found := visit(v)):
                return found
        stack.pop()
        state[u] = "done"
        return None

    for u in sorted(graph):
        if u not in state and (found := visit(u)):
            return found
    return None


def test_no_import_cycle_and_no_private_import():
    graph, private = _imports(_modules())
    assert _cycle(graph) is None, " -> ".join(_cycle(graph))
    assert private == []


def test_the_checker_sees_a_cycle():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}}
    assert _cycle(graph) == ["a", "b", "c", "a"]


def _code_lines(node) -> int:
    """Lines of a function or class without its docstring."""
    lines = node.end_lineno - node.lineno + 1
    first = node.body[0] if node.body else None
    if isinstance(first, ast.Expr) and isinstance(getattr(first, "value", None), ast.Constant) \
            and isinstance(first.value.value, str):
        lines -= first.end_lineno - first.lineno + 1
    return lines


def test_no_new_long_unit():
    found = set()
    for path in (SRC / "stickslip").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, (ast.FunctionDef, ast.ClassDef)):
                limit = 200 if isinstance(node, ast.ClassDef) else 60
                if _code_lines(node) > limit:
                    found.add(f"{path.relative_to(SRC / 'stickslip').as_posix()}:{node.name}")
    assert found - LONG_UNITS == set(), "new long units: split them"
    assert LONG_UNITS - found == set(), "split already: remove them from LONG_UNITS"
