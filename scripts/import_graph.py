"""Print the import graph between the layers, and every import cycle, from the code itself.

Usage: ``python scripts/import_graph.py [PACKAGE ...]`` (default: the four dzarm layers).
Every import counts, including those inside functions. Cycles are searched among modules
(strongly connected components of the module graph). Uses grimp (installed with
import-linter).
"""

from __future__ import annotations

import sys
from itertools import permutations

import grimp

LAYERS = ("dzarm.envs", "dzarm.controllers", "dzarm.eval", "dzarm.train")


def module_cycles(graph: grimp.ImportGraph) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan's algorithm)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(module: str) -> None:
        index[module] = low[module] = len(index)
        stack.append(module)
        on_stack.add(module)
        for other in sorted(graph.find_modules_directly_imported_by(module)):
            if other not in index:
                visit(other)
                low[module] = min(low[module], low[other])
            elif other in on_stack:
                low[module] = min(low[module], index[other])
        if low[module] == index[module]:
            component = []
            while True:
                top = stack.pop()
                on_stack.discard(top)
                component.append(top)
                if top == module:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    sys.setrecursionlimit(10_000)
    for module in sorted(graph.modules):
        if module not in index:
            visit(module)
    return found


def main() -> None:
    packages = tuple(sys.argv[1:]) or LAYERS
    graph = grimp.build_graph(*packages)
    for a, b in permutations(packages, 2):
        chains = graph.find_shortest_chains(importer=a, imported=b)
        if chains:
            direct = sorted(f"{c[0]} -> {c[1]}" for c in chains if len(c) == 2)
            print(f"{a} -> {b}: {', '.join(direct)}")
    cycles = module_cycles(graph)
    print(f"module cycles: {len(cycles)}")
    for component in cycles:
        print("  " + " <-> ".join(component))


if __name__ == "__main__":
    main()
