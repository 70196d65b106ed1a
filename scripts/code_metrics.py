"""The package's shape in numbers: import cycles and private cross-package imports, imports of the renderer by the
stages that read datasets, the command line's string-key lookups, function lengths, functions annotated to return
``dict[str, Any]``, parameter counts and keyword-only options.

    .venv/bin/python scripts/code_metrics.py [ROOT] [--list]

``tests/test_layout.py`` asserts the limits (:data:`LIMITS`).  Counted as in the issue that set them: a string-key
lookup is ``d["literal"]`` or ``x.get("literal", ...)``; a function's length runs from its ``def`` line to its last
line, docstring included; serialisers named ``*_dict`` are not counted among the dict-returning functions.
"""

from __future__ import annotations

import ast
import sys
from dataclasses import dataclass, field
from pathlib import Path

#: the limits the package is held to (tests/test_layout.py)
LIMITS = {"import_cycles": 0, "private_cross_package_imports": 0, "render_imports_from_readers": 0,
          "cli_string_key_lookups": 40, "functions_over_80_lines": 0, "dict_returning_functions": 30}
#: the stages that read datasets and must not import the renderer
DATASET_READERS = ("stereo", "localise")


@dataclass
class Metrics:
    modules: int = 0
    functions: int = 0
    keyword_only: int = 0
    cycles: list[list[str]] = field(default_factory=list)
    private: list[str] = field(default_factory=list)
    render_imports: list[str] = field(default_factory=list)
    cli_lookups: int = 0
    long_functions: list[tuple[int, str]] = field(default_factory=list)
    dict_functions: list[str] = field(default_factory=list)
    many_parameters: list[tuple[int, str]] = field(default_factory=list)

    def counts(self) -> dict[str, int]:
        return {"import_cycles": len(self.cycles), "private_cross_package_imports": len(self.private),
                "render_imports_from_readers": len(self.render_imports), "cli_string_key_lookups": self.cli_lookups,
                "functions_over_80_lines": len(self.long_functions), "dict_returning_functions": len(self.dict_functions),
                "functions_with_12_or_more_parameters": len(self.many_parameters),
                "functions_with_keyword_only_options": self.keyword_only, "functions": self.functions}


def _module_name(root: Path, p: Path) -> str:
    rel = p.relative_to(root.parent).with_suffix("")
    return ".".join(rel.parts[:-1] if rel.name == "__init__" else rel.parts)


def _resolve(cur: str, is_pkg: bool, level: int, module: str | None) -> str:
    base = cur.split(".") if is_pkg else cur.split(".")[:-1]
    if level:
        base = base[: len(base) - (level - 1)] if level > 1 else base
        return ".".join(base + ([module] if module else []))
    return module or ""


def _imports(mods: dict[str, Path], m: str, tree: ast.AST, is_pkg: bool, out: Metrics
             ) -> set[str]:
    edges = set()
    for node in ast.walk(tree):
        targets: list[tuple[str, list[str]]] = []
        if isinstance(node, ast.ImportFrom):
            tgt = _resolve(m, is_pkg, node.level, node.module)
            if tgt.startswith("mirrorlab"):
                targets.append((tgt, [a.name for a in node.names]))
        elif isinstance(node, ast.Import):
            targets += [(a.name, []) for a in node.names if a.name.startswith("mirrorlab")]
        for tgt, names in targets:
            if tgt.split(".")[:2] == ["mirrorlab", "render"] and m.split(".")[1:2] and m.split(".")[1] in DATASET_READERS:
                out.render_imports.append(f"{m} imports {tgt}")
            for name in names or [""]:
                full = f"{tgt}.{name}" if name else tgt
                dest = full if full in mods else tgt
                if dest in mods and dest != m and not m.startswith(dest + "."):
                    edges.add(dest)
                if name.startswith("_") and not name.startswith("__") and tgt.split(".")[:2] != m.split(".")[:2]:
                    out.private.append(f"{m} imports {tgt}.{name}")
    return edges


def _cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected groups of more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on: set[str] = set()
    stack: list[str] = []
    out: list[list[str]] = []
    counter = 0
    for root in edges:
        if root in index:
            continue
        work = [(root, iter(sorted(edges[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on.add(root)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(edges.get(w, ())))))
                elif w in on:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    x = stack.pop()
                    on.discard(x)
                    comp.append(x)
                    if x == v:
                        break
                if len(comp) > 1:
                    out.append(sorted(comp))
    return out


def _string_key_lookups(tree: ast.AST) -> int:
    n = 0
    for node in ast.walk(tree):
        if isinstance(node, ast.Subscript) and isinstance(node.slice, ast.Constant) and isinstance(node.slice.value, str):
            n += 1
        elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "get"
              and node.args and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)):
            n += 1
    return n


def _functions(rel: str, tree: ast.AST, out: Metrics) -> None:
    for node in ast.walk(tree):
        if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            continue
        out.functions += 1
        where = f"{rel}:{node.lineno} {node.name}"
        length = node.end_lineno - node.lineno + 1
        if length > 80:
            out.long_functions.append((length, where))
        a = node.args
        n = len(a.posonlyargs) + len(a.args) + len(a.kwonlyargs) - (1 if a.args and a.args[0].arg in ("self", "cls") else 0)
        if n >= 12:
            out.many_parameters.append((n, where))
        if a.kwonlyargs:
            out.keyword_only += 1
        r = ast.unparse(node.returns).replace(" ", "") if node.returns is not None else ""
        if r in ("dict[str,Any]", "Dict[str,Any]") and not node.name.endswith("_dict"):
            out.dict_functions.append(where)


def measure(root: str | Path = ".") -> Metrics:
    root = Path(root) / "mirrorlab"
    mods = {_module_name(root, p): p for p in root.rglob("*.py")}
    out = Metrics(modules=len(mods))
    edges: dict[str, set[str]] = {}
    for m, p in mods.items():
        tree = ast.parse(p.read_text())
        edges[m] = _imports(mods, m, tree, p.name == "__init__.py", out)
        _functions(str(p.relative_to(root.parent)), tree, out)
        if m == "mirrorlab.cli":
            out.cli_lookups = _string_key_lookups(tree)
    out.cycles = _cycles(edges)
    return out


def main(argv: list[str]) -> int:
    args = [a for a in argv if not a.startswith("--")]
    m = measure(args[0] if args else Path(__file__).resolve().parents[1])
    for k, v in m.counts().items():
        limit = LIMITS.get(k)
        print(f"{k}: {v}" + ("" if limit is None else f" (limit {limit}{'' if v <= limit else ', OVER'})"))
    if "--list" in argv:
        for title, items in (("cycles", m.cycles), ("private imports", m.private), ("render imports", m.render_imports),
                             ("over 80 lines", sorted(m.long_functions, reverse=True)),
                             ("dict-returning", m.dict_functions),
                             ("12 or more parameters", sorted(m.many_parameters, reverse=True))):
            print(f"\n{title}:")
            for x in items:
                print(f"  {x}")
    return 0 if all(m.counts()[k] <= v for k, v in LIMITS.items()) else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
