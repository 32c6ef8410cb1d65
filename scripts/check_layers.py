"""herdrl's layers, and a check that no module imports from a layer above its own.

    python scripts/check_layers.py          # one line per subpackage: what it imports; exit 1 on
                                            # an upward import, naming file, line and module

The layers, bottom to top (a module may import its own layer and those below):
    0 herdrl (the version), herdrl.util   1 herdrl.sim       2 herdrl.models
    3 herdrl.policies                     4 herdrl.learn     5 herdrl.evaluation
    6 herdrl.repro                        7 herdrl.cli, herdrl.campaign, herdrl.__main__
Every import counts, also those inside functions. Third-party packages used only by the
reproduction (pandas, matplotlib, rerun, papermill, nbformat) may be imported only in
herdrl.repro, and submitit only in herdrl.campaign.
"""
from __future__ import annotations

import ast
import sys
from dataclasses import dataclass
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent.parent / "herdrl"
LAYERS = ("herdrl", "herdrl.util", "herdrl.sim", "herdrl.models", "herdrl.policies",
          "herdrl.learn", "herdrl.evaluation", "herdrl.repro", "herdrl.top")
RANK = {name: i for i, name in enumerate(LAYERS)}
RANK["herdrl.util"] = 0
TOP = ("herdrl.cli", "herdrl.campaign", "herdrl.__main__")
# third-party packages confined to the layers that use them
CONFINED = {"pandas": ("herdrl.repro",), "matplotlib": ("herdrl.repro",),
            "rerun": ("herdrl.repro",), "papermill": ("herdrl.repro",),
            "nbformat": ("herdrl.repro",), "submitit": ("herdrl.campaign",)}


@dataclass(frozen=True)
class Import:
    module: str  # the importing module, e.g. herdrl.sim.env
    target: str  # what it imports, e.g. herdrl.sim.orca or numpy
    file: str
    line: int


def layer_of(module: str) -> str:
    """The layer a herdrl module belongs to: its subpackage, herdrl.top for the entry points,
    herdrl for the package root itself."""
    if module == "herdrl":
        return "herdrl"
    if module in TOP or any(module.startswith(t + ".") for t in TOP):
        return "herdrl.top"
    parts = module.split(".")
    sub = ".".join(parts[:2])
    if sub not in RANK:
        raise ValueError(f"{module} is in no layer: place it in one of {', '.join(LAYERS[1:-1])} "
                         f"or list it as an entry point in TOP")
    return sub


def module_name(path: Path, package: Path = PACKAGE) -> str:
    rel = path.relative_to(package.parent).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def imports_of(path: Path, package: Path = PACKAGE) -> list[Import]:
    """Every import statement in one file (top-level and inside functions), absolute names."""
    module = module_name(path, package)
    is_pkg = path.name == "__init__.py"
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found += [Import(module, a.name, str(path), node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against this module's package
                base = module.split(".")[: len(module.split(".")) - node.level + is_pkg]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module
            # `from herdrl.sim import env` imports the module herdrl.sim.env
            for a in node.names:
                sub = f"{name}.{a.name}"
                found.append(Import(module, sub if _is_module(sub, package) else name,
                                    str(path), node.lineno))
    return found


def _is_module(name: str, package: Path) -> bool:
    if not name.startswith("herdrl."):
        return False
    rel = Path(*name.split(".")[1:])
    return (package / rel).with_suffix(".py").is_file() or (package / rel / "__init__.py").is_file()


def violations(found: list[Import]) -> list[str]:
    """One message per import of a higher layer or of a confined third-party package."""
    bad = []
    for imp in found:
        here = layer_of(imp.module)
        if imp.target == "herdrl" or imp.target.startswith("herdrl."):
            there = layer_of(imp.target)
            if RANK[there] > RANK[here]:
                bad.append(f"{imp.file}:{imp.line}: {imp.module} (layer {here}) imports "
                           f"{imp.target} from the higher layer {there}")
            continue
        top = imp.target.split(".")[0]
        allowed = CONFINED.get(top)
        if allowed and not any(imp.module == a or imp.module.startswith(a + ".") for a in allowed):
            bad.append(f"{imp.file}:{imp.line}: {imp.module} imports {top}, which only "
                       f"{', '.join(allowed)} may import")
    return bad


def all_imports(package: Path = PACKAGE) -> list[Import]:
    return [imp for path in sorted(package.rglob("*.py")) for imp in imports_of(path, package)]


def main() -> int:
    found = all_imports()
    by_layer: dict[str, set[str]] = {}
    for imp in found:
        if imp.target.startswith("herdrl"):
            there = layer_of(imp.target)
            here = layer_of(imp.module)
            if there != here:
                by_layer.setdefault(here, set()).add(there)
    for layer in LAYERS:
        uses = ", ".join(sorted(by_layer.get(layer, ()), key=RANK.get)) or "nothing else"
        print(f"{layer:18s} imports {uses}")
    bad = violations(found)
    for line in bad:
        print("UPWARD:", line)
    print(f"{len(found)} imports checked in {len({i.file for i in found})} files: "
          f"{len(bad)} upward" if bad else f"{len(found)} imports checked: none upward")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
