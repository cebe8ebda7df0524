"""The import graph of the packages (docs/architecture.md): no cycles, imports one way, pure cores.

Every import counts, at the top of a module or inside a function: an import hidden in a function
is still an edge of the graph.
"""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("common", "autopilot", "sitl", "ground")
#: The pure modules: control math and contracts, no I/O, no clock (docs/architecture.md).
PURE = ("synthesis", "prediction", "kernels", "kernel_loops", "riccati_loops", "riccati_qp", "control", "rhc", "condensed", "estimator", "fan_kf", "factory",
        "admission", "config", "tick", "params", "commands", "payloads", "budget", "telemetry", "clf", "consensus",
        "oracle", "plan", "qp_layout", "qp_solvers", "hard_ticks", "sqp", "rhc_qp", "scout", "target", "mission_keeper", "damage",
        "compensator", "compensator_designs", "compensated_rhc", "gcs_lost")
#: The shared package's pure modules (its boundary: contract, transport, link, options).
COMMON_PURE = ("vehicle", "reference", "fences", "mission", "knobs", "settings", "scenario", "scenario_schema", "summary", "timebase", "defaults", "compiled")
IMPURE_IMPORTS = {"zenoh", "pymavlink", "rerun", "socket", "subprocess", "time", "threading", "select"}
#: The SITL's pure core (its shell is sitl.app, its fault injection sitl.faults).
SITL_PURE = ("plant", "plant_kernels", "plant_loops", "simulator", "sensor")


def _modules() -> dict[str, Path]:
    mods = {}
    for pkg in PACKAGES:
        for f in sorted((ROOT / pkg).glob("*.py")):
            mods[pkg if f.stem == "__init__" else f"{pkg}.{f.stem}"] = f
    return mods


def _imports(name: str, path: Path, known: set[str]) -> tuple[set[str], set[str]]:
    """``(ours, third_party_roots)`` imported anywhere in the module."""
    pkg = name.split(".")[0]
    ours, others = set(), set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = (pkg if node.level else "") + ("." + node.module if node.level and node.module else "")
            base = base if node.level else (node.module or "")
            # "from . import x" / "from autopilot import x": x may be a module of the package
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base for a in node.names]
        else:
            continue
        for t in targets:
            t = t.removeprefix("rhcflight.")  # installed as rhcflight.<package>: the folders' names here
            root = t.split(".")[0]
            if root in PACKAGES:
                while t not in known and "." in t:
                    t = t.rsplit(".", 1)[0]
                if t != name:
                    ours.add(t)
            else:
                others.add(root)
    return ours, others


def _graph():
    mods = _modules()
    known = set(mods)
    return {m: _imports(m, p, known) for m, p in mods.items()}


def test_the_import_graph_has_no_cycle():
    graph = {m: ours for m, (ours, _) in _graph().items()}
    index, low, stack, on, cycles, counter = {}, {}, [], set(), [], [0]

    def visit(v):  # Tarjan's strongly connected components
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
                cycles.append(sorted(comp))

    for v in graph:
        if v not in index:
            visit(v)
    assert cycles == [], cycles
    assert len(graph) > 30  # the walk did see the packages


def test_imports_go_one_way():
    """common <- autopilot, common <- sitl, both <- ground: the shared package imports nothing of
    the others, the SITL nothing of the autopilot (the plant never sees the controller), the
    autopilot nothing of the SITL or the ground station."""
    for m, (ours, _) in _graph().items():
        roots = {o.split(".")[0] for o in ours}
        if m.startswith("common"):
            assert roots <= {"common"}, (m, ours)
        if m.startswith("autopilot"):
            assert roots <= {"common", "autopilot"}, (m, ours)
        if m.startswith("sitl"):
            assert roots <= {"common", "sitl"}, (m, ours)


@pytest.mark.parametrize("module", [f"autopilot.{m}" for m in PURE] + [f"sitl.{m}" for m in SITL_PURE]
                         + [f"common.{m}" for m in COMMON_PURE])
def test_the_pure_modules_do_no_io_and_read_no_clock(module):
    graph = _graph()
    ours, others = graph[module]
    assert not others & IMPURE_IMPORTS, others & IMPURE_IMPORTS
    pure = ({f"autopilot.{m}" for m in PURE} | {f"sitl.{m}" for m in SITL_PURE} | {f"common.{m}" for m in COMMON_PURE}
            | {"autopilot", "sitl", "common"})
    assert not ours - pure, ours - pure


#: Private names of libraries the tests must set or read (pymavlink's message header, a NamedTuple's API).
LIBRARY_PRIVATES = {"_replace", "_header", "_asdict", "_fields"}


def test_no_test_reads_a_private_attribute():
    """Tests go through public results (issue 24): ``obj._name`` on anything but ``self``."""
    found = []
    for f in sorted((ROOT / "tests").rglob("*.py")):
        for node in ast.walk(ast.parse(f.read_text(), str(f))):
            if (isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__")
                    and node.attr not in LIBRARY_PRIVATES
                    and not (isinstance(node.value, ast.Name) and node.value.id == "self")):
                found.append(f"{f.relative_to(ROOT)}:{node.lineno}: {ast.unparse(node)}")
    assert found == [], found


#: The largest class and function, lines (issue 24: rooms a maintainer can find).
MAX_CLASS_LINES, MAX_FUNCTION_LINES = 300, 60


def test_no_class_over_300_lines_and_no_function_over_60():
    big = []
    for m, path in _modules().items():
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            n = getattr(node, "end_lineno", 0) - getattr(node, "lineno", 0) + 1
            if isinstance(node, ast.ClassDef) and n > MAX_CLASS_LINES:
                big.append(f"{m}.{node.name}: class of {n} lines")
            elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and n > MAX_FUNCTION_LINES:
                big.append(f"{m}.{node.name}: function of {n} lines")
    assert big == [], big
