"""Check ssrloc's layering: every import arrow points down, and no project module is imported inside a function.

Layers, bottom to top:
    0  ssrloc.core                         types, geometry, errors, formats, camera, profiles, atomic outputs
    1  ssrloc.{scenes,mapping,compression,mcl}  the four stages: each imports only the core and itself
    2  ssrloc.experiments                  what combines the stages (map, compress, localize, eval, ...)
    3  ssrloc.cli                          one thin parser per command
The package root `ssrloc/__init__.py` re-exports the core's errors only.

    python tools/import_graph.py          # prints the package-level graph; exit 1 and the violations if any
"""

from __future__ import annotations

import ast
import sys
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
FOLDERS = {"ssrloc": "ssrloc", "scenes": "ssrloc.scenes", "mapping": "ssrloc.mapping",
           "compression": "ssrloc.compression", "mcl": "ssrloc.mcl"}
STAGES = ("ssrloc.scenes", "ssrloc.mapping", "ssrloc.compression", "ssrloc.mcl")


def modules(root: Path = ROOT) -> dict[str, Path]:
    """Module name -> file, for every project module."""
    out = {}
    for folder, pkg in FOLDERS.items():
        for path in sorted((root / folder).rglob("*.py")):
            rel = path.relative_to(root / folder).with_suffix("")
            parts = [p for p in rel.parts if p != "__init__"]
            out[".".join([pkg, *parts])] = path
    return out


def package_of(module: str) -> str:
    """The unit a layer is assigned to: ssrloc.core, a stage, ssrloc.experiments, ssrloc.cli or ssrloc (root)."""
    parts = module.split(".")
    return ".".join(parts[:2]) if len(parts) > 1 else "ssrloc"


def layer(package: str) -> int:
    if package == "ssrloc.core":
        return 0
    if package in STAGES:
        return 1
    if package == "ssrloc.experiments":
        return 2
    if package == "ssrloc.cli":
        return 3
    if package == "ssrloc":
        return 1  # the root re-exports the core only
    raise ValueError(f"unassigned package {package}")


def _resolve(module: str, is_pkg: bool, node: ast.ImportFrom) -> str:
    if node.level == 0:
        return node.module or ""
    base = module.split(".") if is_pkg else module.split(".")[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def imports(module: str, path: Path) -> list[tuple[str, int, bool]]:
    """(imported project module, line, inside a function?) for every import of an ssrloc module."""
    tree = ast.parse(path.read_text(), str(path))
    is_pkg = path.name == "__init__.py"
    out = []

    def visit(node, in_function: bool):
        for child in ast.iter_child_nodes(node):
            inner = in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            if isinstance(child, ast.Import):
                out.extend((a.name, child.lineno, in_function) for a in child.names if a.name.split(".")[0] == "ssrloc")
            elif isinstance(child, ast.ImportFrom):
                target = _resolve(module, is_pkg, child)
                if target.split(".")[0] == "ssrloc":
                    out.append((target, child.lineno, in_function))
            visit(child, inner)

    visit(tree, False)
    return out


def check(root: Path = ROOT) -> tuple[dict[str, set[str]], list[str]]:
    """Package-level graph and the list of violations (empty when the layering holds)."""
    mods = modules(root)
    graph: dict[str, set[str]] = defaultdict(set)
    problems = []
    for mod, path in mods.items():
        src = package_of(mod)
        for target, line, local in imports(mod, path):
            dst = package_of(target)
            where = f"{path.relative_to(root)}:{line}"
            if local:
                problems.append(f"{where}: {mod} imports {target} inside a function")
            if dst == src:
                continue
            graph[src].add(dst)
            if src == "ssrloc" and dst != "ssrloc.core":
                problems.append(f"{where}: the package root imports {target} (only the core is allowed)")
            elif src != "ssrloc" and layer(dst) >= layer(src):
                problems.append(f"{where}: {mod} ({src}, layer {layer(src)}) imports {target} "
                                f"({dst}, layer {layer(dst)}): arrows must point down")
    return dict(graph), problems


def main() -> int:
    graph, problems = check()
    for src in sorted(graph, key=lambda p: (-layer(p), p)):
        print(f"{src:<22} -> {', '.join(sorted(graph[src], key=lambda p: (-layer(p), p)))}")
    for p in problems:
        print(f"VIOLATION {p}", file=sys.stderr)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
