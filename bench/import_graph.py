"""The project's import graph: circles between modules, packages importing each other,
imports that go up the layer order, and the largest modules.

Every import counts, including the lazy ones inside functions (grimp reads them all),
because a lazy import hides a dependency without removing it. The layer order is the
one ``pyproject.toml``'s import-linter contract enforces, top first; run it to see how
far a tree is from it (``python bench/import_graph.py --out bench/results/imports.json``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

LAYERS = ("narrowpass", "trainer", "rollout_workers", "lmpolicy", "geomjax")


def strongly_connected(nodes: list[str], edges: dict[str, set[str]]) -> list[list[str]]:
    """Tarjan's components of size > 1: each is a circle of imports."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in edges.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                out.append(sorted(component))

    sys.setrecursionlimit(10000)
    for v in nodes:
        if v not in index:
            visit(v)
    return sorted(out)


def report(packages: list[str], root: Path) -> dict:
    import grimp

    sys.path.insert(0, str(root))
    graph = grimp.build_graph(*packages, include_external_packages=False)
    modules = sorted(graph.modules)
    edges = {m: set(graph.find_modules_directly_imported_by(m)) for m in modules}
    package_of = {m: m.split(".")[0] for m in modules}
    rank = {name: i for i, name in enumerate(LAYERS)}
    upward = sorted(f"{a} -> {b}" for a in modules for b in edges[a]
                    if package_of[a] in rank and package_of[b] in rank
                    and rank[package_of[b]] < rank[package_of[a]])
    pkg_edges = {(package_of[a], package_of[b]) for a in modules for b in edges[a]
                 if package_of[a] != package_of[b]}
    mutual = sorted(f"{a} <-> {b}" for a, b in pkg_edges if (b, a) in pkg_edges and a < b)
    sizes = []
    for m in modules:
        parts = m.split(".")
        for candidate in (root.joinpath(*parts).with_suffix(".py"), root.joinpath(*parts, "__init__.py")):
            if candidate.exists():
                sizes.append((len(candidate.read_text().splitlines()), str(candidate.relative_to(root))))
                break
    sizes.sort(reverse=True)
    return {"packages": packages, "layers": list(LAYERS), "modules": len(modules),
            "import_edges": sum(len(v) for v in edges.values()),
            "circles": strongly_connected(modules, edges), "mutual_packages": mutual,
            "upward_imports": upward, "largest_modules": [{"path": p, "lines": n} for n, p in sizes[:5]],
            "package_edges": sorted(f"{a} -> {b}" for a, b in pkg_edges)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--packages", nargs="*", default=None,
                        help="top-level packages to read (default: those of LAYERS present)")
    parser.add_argument("--out", type=Path, default=None, help="write the report as JSON here")
    args = parser.parse_args()
    root = Path(__file__).resolve().parent.parent
    packages = args.packages or [p for p in LAYERS if (root / p / "__init__.py").exists()]
    result = report(packages, root)
    print(f"{result['modules']} modules, {result['import_edges']} imports")
    print(f"circles ({len(result['circles'])}):")
    for circle in result["circles"]:
        print("  " + " <-> ".join(circle))
    print(f"packages importing each other: {result['mutual_packages'] or 'none'}")
    print(f"upward imports ({len(result['upward_imports'])}):")
    for line in result["upward_imports"]:
        print("  " + line)
    print("largest modules:")
    for item in result["largest_modules"]:
        print(f"  {item['lines']:5d} {item['path']}")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
