"""herdrl's subpackages form layers: no module imports from a layer above its own
(scripts/check_layers.py prints the whole picture)."""
import importlib.util
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
_spec = importlib.util.spec_from_file_location("check_layers", ROOT / "scripts" / "check_layers.py")
layers = importlib.util.module_from_spec(_spec)
sys.modules["check_layers"] = layers
_spec.loader.exec_module(layers)


def test_no_module_imports_upward():
    found = layers.all_imports()
    assert len(found) > 300  # the walk saw the package (lazy imports included)
    assert layers.violations(found) == []


def test_every_module_lies_in_a_layer():
    for path in layers.PACKAGE.rglob("*.py"):
        layers.layer_of(layers.module_name(path))  # raises for a module outside every layer


def _package(tmp_path, files):
    pkg = tmp_path / "herdrl"
    for name, text in files.items():
        path = pkg / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    for sub in {p.parent for p in pkg.rglob("*.py")} | {pkg}:
        (sub / "__init__.py").touch()
    return pkg


def test_an_upward_import_is_reported_with_file_and_line(tmp_path):
    pkg = _package(tmp_path, {
        "sim/env.py": "import numpy\n\ndef f():\n    from herdrl.learn import train\n",
        "learn/train.py": "from herdrl.sim.env import f\n",
        "sim/reward.py": "from ..evaluation import results_cache\n",
        "evaluation/results_cache.py": "",
    })
    bad = layers.violations(layers.all_imports(pkg))
    assert len(bad) == 2
    assert any("env.py:4: herdrl.sim.env (layer herdrl.sim) imports herdrl.learn.train" in b
               for b in bad)
    assert any("reward.py:1:" in b and "herdrl.evaluation.results_cache" in b for b in bad)


def test_reproduction_only_packages_stay_in_repro(tmp_path):
    pkg = _package(tmp_path, {"sim/env.py": "import matplotlib.pyplot as plt\n",
                              "repro/tables.py": "import pandas\n"})
    bad = layers.violations(layers.all_imports(pkg))
    assert bad == [f"{pkg}/sim/env.py:1: herdrl.sim.env imports matplotlib, which only "
                   "herdrl.repro may import"]


def test_a_module_outside_the_layers_is_an_error():
    with pytest.raises(ValueError, match="herdrl.misc is in no layer"):
        layers.layer_of("herdrl.misc")


def test_every_third_party_import_is_declared_in_pyproject():
    """What herdrl imports (outside the standard library) is a dependency or an extra of
    pyproject.toml, under the name of the distribution that provides it."""
    import re
    import tomllib
    from importlib.metadata import packages_distributions

    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    declared = {re.split(r"[<>=!~\[ ;]", d, maxsplit=1)[0].lower()
                for d in project["dependencies"]
                + [d for extra in project["optional-dependencies"].values() for d in extra]}
    providers = packages_distributions()
    missing = set()
    for imp in layers.all_imports():
        top = imp.target.split(".")[0]
        if top == "herdrl" or top in sys.stdlib_module_names:
            continue
        dists = {d.lower() for d in providers.get(top, [top])}
        if not dists & declared:
            missing.add(f"{top} (from {imp.module}; provided by {', '.join(sorted(dists))})")
    assert not missing, "imported but not declared in pyproject.toml: " + "; ".join(sorted(missing))
