"""Import circles and upward imports in the depth_pose package.

Reads every ``import`` of every module of the package with ``ast`` (also those inside
functions, which Python runs late and so hides a circle until then) and reports:

- circles: strongly connected components of more than one module in the graph
  "module A imports module B" (a module importing itself is not counted);
- upward imports: a module importing one of a higher layer.

Layers, low to high (a module may import its own layer and the ones below):

0. ``core`` and its subpackages (no bpy; inside core only the no-circle rule holds);
1. ``blend`` (Blender scene code), ``props``, ``prefs``;
2. ``operators`` and ``panels``;
3. the package's top level: ``__init__``, ``__main__``, ``cli``.

    python scripts/check_imports.py [PACKAGE_DIR]   # exit 1 on a circle or an upward import

``check(root)`` returns the same findings for tests.
"""
from __future__ import annotations

import ast
import sys
from dataclasses import dataclass
from pathlib import Path

#: (layer, top-level names in it), low to high; a name not listed is reported unknown.
LAYERS: tuple[tuple[int, frozenset[str]], ...] = (
    (0, frozenset({"core"})),
    (1, frozenset({"blend", "props", "prefs"})),
    (2, frozenset({"operators", "panels"})),
    (3, frozenset({"__init__", "__main__", "cli"})),
)
#: Folders of the source tree that are not part of the installed package.
NOT_PACKAGE = frozenset({"tests", "bench", "scripts", "docs", "dist", "example"})


@dataclass(frozen=True)
class Findings:
    """modules: dotted names (relative to the package, "" = its __init__); edges:
    (importer, imported) pairs; circles: sorted module lists; upward: (importer,
    imported, importer's layer, imported's layer); unknown: modules in no layer."""

    modules: tuple[str, ...]
    edges: frozenset[tuple[str, str]]
    circles: tuple[tuple[str, ...], ...]
    upward: tuple[tuple[str, str, int, int], ...]
    unknown: tuple[str, ...]

    def circles_within(self, prefix: str) -> list[tuple[str, ...]]:
        """The circles whose modules all sit under ``prefix`` (e.g. "core")."""
        return [c for c in self.circles if all(_under(m, prefix) for m in c)]


def _under(module: str, prefix: str) -> bool:
    return module == prefix or module.startswith(prefix + ".")


def module_name(root: Path, path: Path) -> str:
    """The dotted name of a source file relative to the package root ("" = __init__)."""
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def package_modules(root: Path) -> dict[str, Path]:
    """Dotted name -> file of every module of the package under ``root``."""
    out = {}
    for path in sorted(root.rglob("*.py")):
        rel = path.relative_to(root).parts
        if rel[0] in NOT_PACKAGE or any(p.startswith(".") for p in rel):
            continue
        out[module_name(root, path)] = path
    return out


def _is_package(modules: dict[str, Path], name: str) -> bool:
    return name in modules and modules[name].name == "__init__.py"


def _resolve(modules: dict[str, Path], name: str) -> str | None:
    """The longest known module that ``name`` (dotted, package-relative) lies in."""
    parts = name.split(".") if name else []
    while parts:
        candidate = ".".join(parts)
        if candidate in modules:
            return candidate
        parts.pop()
    return "" if "" in modules else None


def imports_of(modules: dict[str, Path], name: str, package: str) -> set[str]:
    """Package modules that module ``name`` imports (anywhere in its body).

    package: the package's own top-level name (absolute imports of it count too)."""
    tree = ast.parse(modules[name].read_text(encoding="utf-8"), str(modules[name]))
    here = name.split(".") if name else []
    if not _is_package(modules, name):
        here = here[:-1]                                  # a module's package
    found: set[str] = set()
    for node in ast.walk(tree):
        targets: list[str] = []
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name == package or alias.name.startswith(package + "."):
                    targets.append(alias.name[len(package) + 1:])
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = here[:len(here) - (node.level - 1)] if node.level > 1 else list(here)
                if node.level - 1 > len(here):
                    continue                              # above the package: not ours
                base = ".".join(base + ([node.module] if node.module else []))
            elif node.module and (node.module == package or node.module.startswith(package + ".")):
                base = node.module[len(package) + 1:]
            else:
                continue
            # "from . import x" / "from .core import stages": x may be a module
            for alias in node.names:
                sub = f"{base}.{alias.name}" if base else alias.name
                targets.append(sub if sub in modules else base)
        for target in targets:
            resolved = _resolve(modules, target)
            if resolved is not None and resolved != name:
                found.add(resolved)
    return found


def layer_of(module: str) -> int | None:
    top = module.split(".")[0] if module else "__init__"
    for layer, names in LAYERS:
        if top in names:
            return layer
    return None


def strongly_connected(nodes, edges) -> list[list[str]]:
    """Tarjan's strongly connected components of a directed graph (iterative)."""
    succ: dict[str, list[str]] = {n: [] for n in nodes}
    for a, b in edges:
        succ[a].append(b)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []
    counter = 0
    for start in nodes:
        if start in index:
            continue
        work = [(start, iter(succ[start]))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on_stack.add(start)
        while work:
            node, it = work[-1]
            advanced = False
            for nxt in it:
                if nxt not in index:
                    index[nxt] = low[nxt] = counter
                    counter += 1
                    stack.append(nxt)
                    on_stack.add(nxt)
                    work.append((nxt, iter(succ[nxt])))
                    advanced = True
                    break
                if nxt in on_stack:
                    low[node] = min(low[node], index[nxt])
            if advanced:
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                out.append(sorted(component))
    return out


def check(root: Path, package: str | None = None) -> Findings:
    """The import findings of the package whose source tree is ``root``."""
    root = Path(root).resolve()
    package = package or root.name
    modules = package_modules(root)
    edges = {(m, t) for m in modules for t in imports_of(modules, m, package)}
    circles = tuple(sorted(tuple(c) for c in strongly_connected(list(modules), edges)
                           if len(c) > 1))
    upward, unknown = [], set()
    for a, b in sorted(edges):
        la, lb = layer_of(a), layer_of(b)
        for m, lm in ((a, la), (b, lb)):
            if lm is None:
                unknown.add(m)
        if la is not None and lb is not None and lb > la:
            upward.append((a, b, la, lb))
    return Findings(tuple(sorted(modules)), frozenset(edges), circles, tuple(upward),
                    tuple(sorted(unknown)))


def levels(findings: Findings, prefix: str = "core") -> dict[str, int]:
    """Each module under ``prefix`` -> its level: 0 imports no other module there, n
    imports only modules of lower levels (the longest import chain below it). The
    modules of a circle share one level."""
    mods = [m for m in findings.modules if _under(m, prefix)]
    comp = {}
    for c in strongly_connected(mods, [(a, b) for a, b in findings.edges
                                       if a in mods and b in mods]):
        for m in c:
            comp[m] = tuple(c)
    below: dict[tuple, set] = {c: set() for c in comp.values()}
    for a, b in findings.edges:
        if a in comp and b in comp and comp[a] != comp[b]:
            below[comp[a]].add(comp[b])
    level: dict[tuple, int] = {}

    def of(c):
        if c not in level:
            level[c] = 1 + max((of(d) for d in below[c]), default=-1)
        return level[c]
    return {m: of(c) for m, c in comp.items()}


def _label(module: str) -> str:
    return module or "__init__"


def format_report(findings: Findings) -> str:
    lines = [f"{len(findings.modules)} modules, {len(findings.edges)} imports between them"]
    lines.append(f"circles: {len(findings.circles)}")
    for c in findings.circles:
        lines.append("  " + " <-> ".join(_label(m) for m in c))
    lines.append(f"upward imports: {len(findings.upward)}")
    for a, b, la, lb in findings.upward:
        lines.append(f"  {_label(a)} (layer {la}) imports {_label(b)} (layer {lb})")
    by_level: dict[int, list[str]] = {}
    for m, lv in levels(findings).items():
        by_level.setdefault(lv, []).append(m.removeprefix("core."))
    lines.append("core, by level (each imports only lower levels):")
    for lv in sorted(by_level):
        lines.append(f"  {lv}: " + " ".join(sorted(by_level[lv])))
    if findings.unknown:
        lines.append("modules in no layer (add them to LAYERS): "
                     + ", ".join(_label(m) for m in findings.unknown))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    root = Path(argv[0]) if argv else Path(__file__).resolve().parents[1]
    findings = check(root, package="depth_pose")
    print(format_report(findings))
    return 1 if findings.circles or findings.upward or findings.unknown else 0


if __name__ == "__main__":
    raise SystemExit(main())
