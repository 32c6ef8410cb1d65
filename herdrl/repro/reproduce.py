"""Run the paper's notebooks: `python -m herdrl.repro.reproduce table1 table2 ablation ...`.

Each name is a notebook `notebooks/<name>.ipynb`; papermill executes it with the current
Python interpreter (a kernel spec pointing at sys.executable is made for the run, so no
Jupyter kernel needs installing) and nbconvert exports it to HTML beside the executed copy.

With its default parameters a notebook regenerates the committed results: its outputs go to
`paper_figures/`, the executed notebook and its HTML to `paper_figures/notebooks/`, new
evaluations to the committed cache `data/results/cache/`. A run with any other parameter
value (`compute`, `compute_st2` and `write_cache` aside: they only say whether missing results are
computed or stored) explores instead and touches none of them: the notebook's outputs and its
executed copy go to its `out_dir` (default `results/explore/<name>/`, git-ignored), new
evaluations to the git-ignored `results/cache/`, the committed cache still being read (set
HERDRL_CACHE_DIR to choose the cache yourself), and a notebook with a `write_cache`
parameter (the figures' committed rollouts and curves) runs with write_cache=false unless
it is passed. The exploration notebook (`SCRATCH`: explore) always explores;
its out_dir defaults to `explore_out/`.

`--param key=value` (repeatable) sets a parameter of the notebooks that declare it (an
unknown name is an error); the value is read as JSON when it parses (20, 0.5, true, null,
["a"]) and as a string otherwise, and must have the type of the parameter's default (a
string parameter also takes a list of strings; a list parameter a single item). The executed
notebooks are normalised so that a rerun gives the same bytes: no timestamps or durations,
the source notebook's cell ids, consecutive stream outputs merged, the repository's path
written as relative paths.

`--as-fresh-clone` hides the imported authors' checkpoints and the runs git does not track
(the committed tables are built so, so that a fresh clone rebuilds them byte for byte).

    python -m herdrl.repro.reproduce table1 table2 ablation
    python -m herdrl.repro.reproduce table1 --param cases=20 --param out_dir=/tmp/t1
"""
from __future__ import annotations

import argparse
import ast
import contextlib
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from herdrl.util.paths import ROOT  # noqa: E402  (the project root)

NOTEBOOKS_DIR = ROOT / "notebooks"
PAPER_FIGURES = ROOT / "paper_figures"
OUT_DIR = PAPER_FIGURES / "notebooks"
EXPLORE_DIR = ROOT / "results" / "explore"  # exploratory runs' outputs (git-ignored)
KERNEL_NAME = "herdrl-reproduce"
# notebooks that explore rather than regenerate: name -> their out_dir default (git-ignored);
# their executed copy goes there too (or to the out_dir passed), never to paper_figures/
SCRATCH = {"explore": "explore_out"}
# parameters that decide whether missing evaluations are computed (or cached), not what a
# table or figure shows: a run differing from the defaults only in them still regenerates the
# committed results
NEUTRAL = ("compute", "compute_st2", "write_cache")
# an exploratory run of a notebook that keeps its own committed cache (figure rollouts, the
# authors' curves) gets write_cache=False unless it passes write_cache itself
NO_CACHE_WRITES = {"write_cache": False}
OUT_PARAM = "out_dir"  # every notebook's output folder, relative to the repository root
PAPERMILL_TIMES = ("start_time", "end_time", "duration")


class UsageError(ValueError):
    """A bad command line: one line, exit 2, before anything runs."""


def known_notebooks(directory: Path = NOTEBOOKS_DIR) -> list[str]:
    return sorted(p.stem for p in Path(directory).glob("*.ipynb"))


def parse_param(text: str) -> tuple[str, object]:
    """'key=value' -> (key, value): JSON when it parses, else the string."""
    key, sep, value = text.partition("=")
    if not sep or not key.strip().isidentifier():
        raise ValueError(f"--param expects key=value with a Python name as key, got {text!r}")
    try:
        return key.strip(), json.loads(value)
    except ValueError:
        return key.strip(), value


# -- parameters: what each notebook declares, and whether a run keeps its defaults ----------

_NO_DEFAULT = object()  # a default that is not a literal (cannot be compared or type-checked)


def notebook_parameters(name: str, notebooks_dir: Path = NOTEBOOKS_DIR) -> dict[str, object]:
    """{parameter: default value} of the notebook's `parameters` cell (papermill's reading
    of it); a default that is not a Python literal is _NO_DEFAULT."""
    import papermill

    found = papermill.inspect_notebook(str(Path(notebooks_dir) / f"{name}.ipynb"))
    out = {}
    for key, info in found.items():
        try:
            out[key] = ast.literal_eval(info["default"])
        except (ValueError, SyntaxError, TypeError):
            out[key] = _NO_DEFAULT
    return out


_KINDS = {bool: "true or false", int: "an integer", float: "a number", str: "a string",
          list: "a JSON list", dict: "a JSON object"}
_ITEMS = {bool: "booleans", int: "integers", float: "numbers", str: "strings"}


def _fits(value, default) -> bool:
    if isinstance(default, bool) or isinstance(value, bool):
        return isinstance(value, bool) and isinstance(default, bool)
    if isinstance(default, float):
        return isinstance(value, int | float)
    return isinstance(value, type(default))


def check_value(notebook: str, key: str, value, raw: str, default):
    """`value` as the notebook's parameter `key` takes it, or UsageError: the type of the
    default (None: anything; a string: also a list of strings, the text as typed when it
    parsed as a number; a list: also one item of its elements' type, as a one-item list)."""
    if default is _NO_DEFAULT or default is None:
        return value
    if isinstance(default, str) and not isinstance(value, str | list | type(None)):
        value = raw  # e.g. scenario=5 -> "5"
    if isinstance(default, list) and default and not isinstance(value, list) \
            and value is not None and _fits(value, default[0]):
        value = [value]
    ok = _fits(value, default)
    if isinstance(default, str) and key != OUT_PARAM and isinstance(value, list):
        ok = all(isinstance(v, str) for v in value)
    elif ok and isinstance(default, list) and default:
        ok = all(_fits(v, default[0]) for v in value)
    if not ok:
        kind = _KINDS.get(type(default), type(default).__name__)
        if isinstance(default, list) and default:
            kind += f" of {_ITEMS.get(type(default[0]), type(default[0]).__name__)}"
        raise UsageError(f"notebook {notebook}: parameter {key} expects {kind} like its "
                         f"default {json.dumps(default)}, got {raw!r}")
    return value


def notebook_params(names: list[str], params: dict, raw: dict,
                    notebooks_dir: Path = NOTEBOOKS_DIR) -> dict[str, tuple[dict, dict]]:
    """{name: (the parameters passed to it, its defaults)}: each notebook gets the parameters
    it declares, type-checked against its defaults. UsageError for a parameter no named
    notebook declares or a value of the wrong type."""
    out, declared = {}, {}
    for name in names:
        defaults = notebook_parameters(name, notebooks_dir)
        declared[name] = defaults
        mine = {k: check_value(name, k, v, raw.get(k, json.dumps(v)), defaults[k])
                for k, v in params.items() if k in defaults}
        out[name] = (mine, defaults)
    unknown = [k for k in params if not any(k in d for d in declared.values())]
    if unknown:
        where = "; ".join(f"{n}: {', '.join(d) or '(none)'}" for n, d in declared.items())
        raise UsageError(f"unknown parameter {', '.join(unknown)} (the notebooks' "
                         f"parameters: {where})")
    return out


def exploring(name: str, given: dict, defaults: dict) -> list[str]:
    """The parameters (key=value) that make this run exploratory; empty for a run that
    regenerates the committed results (SCRATCH notebooks: always non-empty)."""
    differ = [f"{k}={json.dumps(v)}" for k, v in given.items()
              if k not in NEUTRAL and (defaults.get(k, _NO_DEFAULT) is _NO_DEFAULT
                                       or v != defaults[k])]
    if name in SCRATCH and not differ:
        differ = [f"{name} explores"]
    return differ


def _under_root(path) -> Path:
    path = Path(str(path))
    return path if path.is_absolute() else ROOT / path


def default_out(name: str, parameters: dict | None = None) -> Path:
    """Where the executed copy of notebook `name` goes when --out is not given: beside the
    outputs (its out_dir), or paper_figures/notebooks/ for outputs in paper_figures/."""
    parameters = parameters or {}
    if OUT_PARAM in parameters:
        out = _under_root(parameters[OUT_PARAM])
    else:
        out = _under_root(SCRATCH.get(name, PAPER_FIGURES))
    return OUT_DIR if out.resolve() == PAPER_FIGURES.resolve() else out


@contextlib.contextmanager
def _environ(updates: dict[str, str]):
    saved = {k: os.environ.get(k) for k in updates}
    os.environ.update(updates)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def cache_environment(explore: bool, scratch: bool) -> dict[str, str]:
    """The results-cache variables of a run: an exploratory one writes to the git-ignored
    results/cache/ and reads the committed cache after it (a SCRATCH notebook only reads:
    the committed cache, then results/cache/). Nothing where HERDRL_CACHE_DIR is set."""
    from herdrl.evaluation import results_cache as rc

    if not explore or os.environ.get("HERDRL_CACHE_DIR"):
        return {}
    more = os.environ.get("HERDRL_CACHE_READ", "")
    if scratch:
        return {"HERDRL_CACHE_READ": os.pathsep.join(filter(None, [str(rc.LOCAL_CACHE_DIR),
                                                                   more]))}
    return {"HERDRL_CACHE_DIR": str(rc.LOCAL_CACHE_DIR),
            "HERDRL_CACHE_READ": os.pathsep.join(filter(None, [str(rc.DEFAULT_CACHE_DIR),
                                                               more]))}


@contextlib.contextmanager
def fresh_clone():
    """The results cache and the tables as a fresh clone sees them: no authors' checkpoints
    (HERDRL_AUTHORS_DIR: an empty folder), no ../shared (HERDRL_SHARED: a missing folder) and
    only the git-tracked files of data/runs/ (HERDRL_RUNS_DIR: a temporary copy), for the
    duration of the block."""
    try:
        listed = subprocess.run(["git", "ls-files", "-z", "data/runs"], cwd=ROOT, check=True,
                                capture_output=True).stdout.decode().split("\0")
    except (OSError, subprocess.CalledProcessError) as err:
        raise UsageError(f"--as-fresh-clone needs a git checkout ({err})") from None
    tmp = Path(tempfile.mkdtemp(prefix="herdrl-fresh-clone-"))
    try:
        (tmp / "authors").mkdir()
        runs = tmp / "data" / "runs"  # keeps data/runs/ in the paths the cache records
        runs.mkdir(parents=True)
        for name in filter(None, listed):
            target = runs / Path(name).relative_to("data/runs")
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / name, target)
        with _environ({"HERDRL_AUTHORS_DIR": str(tmp / "authors"),
                       "HERDRL_RUNS_DIR": str(runs),
                       "HERDRL_SHARED": str(tmp / "no-shared")}):  # nor the release's files
            yield
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


@contextlib.contextmanager
def interpreter_kernel():
    """A temporary Jupyter kernel spec that runs ipykernel with this very interpreter; yields
    its name. (A user-level 'python3' kernel spec may point at another Python.)"""
    tmp = Path(tempfile.mkdtemp(prefix="herdrl-kernel-"))
    spec = tmp / "kernels" / KERNEL_NAME
    spec.mkdir(parents=True)
    (spec / "kernel.json").write_text(json.dumps({
        "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
        "display_name": f"herdrl ({sys.executable})", "language": "python"}))
    def prepend(name: str, first: Path) -> str:
        return os.pathsep.join(filter(None, [str(first), os.environ.get(name)]))

    # the kernel imports this checkout even where herdrl is not installed
    try:
        with _environ({"JUPYTER_PATH": prepend("JUPYTER_PATH", tmp),
                       "PYTHONPATH": prepend("PYTHONPATH", ROOT)}):
            yield KERNEL_NAME
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


# -- executed notebooks that a rerun reproduces byte for byte -------------------------------

def _root_pattern(root: Path) -> re.Pattern:
    forms = sorted({str(root), str(root.resolve())}, key=len, reverse=True)
    return re.compile("(?:" + "|".join(re.escape(f) for f in forms) + r")(/|(?![\w.+-]))")


def relative_text(text: str, root: Path = ROOT) -> str:
    """`text` with the repository's absolute path written relative to it."""
    return _root_pattern(root).sub(lambda m: "" if m.group(1) == "/" else ".", text)


def _relative_output(output, root: Path):
    if "text" in output and isinstance(output["text"], str):
        output["text"] = relative_text(output["text"], root)
    if "traceback" in output:
        output["traceback"] = [relative_text(line, root) for line in output["traceback"]]
    for mime, value in output.get("data", {}).items():
        if mime.startswith("text/") and isinstance(value, str):
            output["data"][mime] = relative_text(value, root)
    return output


def _merged_streams(outputs: list) -> list:
    merged = []
    for output in outputs:
        last = merged[-1] if merged else None
        if output.get("output_type") == "stream" and last is not None \
                and last.get("output_type") == "stream" and last.get("name") == output.get("name"):
            last["text"] += output["text"]
        else:
            merged.append(output)
    return merged


def normalise_notebook(path: Path, source: Path, root: Path = ROOT) -> None:
    """Rewrite the executed notebook `path` (made from `source`) without what changes from
    run to run: papermill's and Jupyter's timestamps and durations, the kernel spec of the run
    (the source's is kept), random cell ids (the source's are kept; the injected parameters
    cell is 'injected-parameters'), stream outputs split where the kernel flushed (merged),
    the repository's absolute path (written relative to it) and the paths of the run."""
    import nbformat

    from herdrl.util.paths import portable_path

    nb = nbformat.read(str(path), as_version=4)
    src = nbformat.read(str(source), as_version=4)
    if "kernelspec" in src.metadata:
        nb.metadata["kernelspec"] = src.metadata["kernelspec"]
    pm = nb.metadata.get("papermill")
    if pm is not None:
        for key in PAPERMILL_TIMES:
            pm.pop(key, None)
        pm["input_path"] = portable_path(Path(source).resolve(), root=root)
        pm["output_path"] = portable_path(Path(path).resolve(), root=root)
    source_ids = [c.get("id") for c in src.cells]
    used, k = set(), 0
    for cell in nb.cells:
        tags = cell.get("metadata", {}).get("tags", [])
        if "injected-parameters" in tags:
            cid = "injected-parameters"
        else:
            cid = source_ids[k] if k < len(source_ids) and source_ids[k] else f"cell-{k}"
            k += 1
        while cid in used:
            cid += "-1"
        used.add(cid)
        cell["id"] = cid
        cell.metadata.pop("execution", None)
        for key in PAPERMILL_TIMES:
            cell.metadata.get("papermill", {}).pop(key, None)
        if cell.cell_type == "code":
            cell.outputs = [_relative_output(o, root) for o in _merged_streams(cell.outputs)]
    tmp = path.with_name(f".{path.name}.tmp")
    nbformat.write(nb, str(tmp))
    os.replace(tmp, path)


def export_html(notebook: Path) -> Path:
    from nbconvert import HTMLExporter

    body, _ = HTMLExporter().from_filename(str(notebook))
    out = notebook.with_suffix(".html")
    tmp = out.with_name(f".{out.name}.tmp")
    tmp.write_text(body, encoding="utf-8")
    os.replace(tmp, out)
    return out


def run_notebook(name: str, parameters: dict | None = None, out_dir: Path = OUT_DIR,
                 kernel_name: str = KERNEL_NAME, html: bool = True, log_output: bool = False,
                 notebooks_dir: Path = NOTEBOOKS_DIR, env: dict | None = None) -> dict:
    """Execute notebooks/<name>.ipynb into out_dir/<name>.ipynb (normalised, + .html) with
    the environment variables `env` set for its kernel; returns {"notebook", "html",
    "seconds"}. Raises papermill's PapermillExecutionError on a failing cell (the partly
    executed notebook is still written)."""
    import papermill

    source = Path(notebooks_dir) / f"{name}.ipynb"
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    target = out_dir / f"{name}.ipynb"
    start = time.perf_counter()
    # matplotlib dates its PDFs from SOURCE_DATE_EPOCH: fixed, a rerun writes the same bytes
    env = {"SOURCE_DATE_EPOCH": os.environ.get("SOURCE_DATE_EPOCH", "0"), **(env or {})}
    try:
        with _environ(env):
            papermill.execute_notebook(str(source), str(target),
                                       parameters=dict(parameters or {}),
                                       kernel_name=kernel_name, cwd=str(ROOT),
                                       progress_bar=False, log_output=log_output)
    finally:
        if target.is_file():
            normalise_notebook(target, source)
    result = {"notebook": target, "html": export_html(target) if html else None}
    result["seconds"] = time.perf_counter() - start
    return result


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m herdrl.repro.reproduce",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", help="notebooks to run (see --list)")
    parser.add_argument("--param", action="append", default=[], metavar="KEY=VALUE",
                        help="notebook parameter, repeatable (JSON value or string)")
    parser.add_argument("--out", default=None,
                        help="folder for the executed notebooks and their HTML (default "
                             "paper_figures/notebooks; exploratory runs: their out_dir)")
    parser.add_argument("--no-html", action="store_true", help="skip the HTML export")
    parser.add_argument("--log-output", action="store_true",
                        help="stream the notebooks' cell output while they run")
    parser.add_argument("--as-fresh-clone", action="store_true",
                        help="run as a fresh clone would: no authors' checkpoints, only the "
                             "git-tracked runs (what the committed tables are built with)")
    parser.add_argument("--list", action="store_true", help="list the known notebooks")
    return parser


def _shown(path: Path) -> str:
    from herdrl.util.paths import portable_path

    path = Path(path)
    return portable_path(path) if path.is_relative_to(ROOT) else str(path)


def plan(names: list[str], raw_params: list[str], out: str | None) -> list[dict]:
    """One dict per notebook: name, params (as passed to papermill), out (executed notebook
    folder), env (the kernel's cache variables), explore (why it is exploratory, or [])."""
    params, raw = {}, {}
    for text in raw_params:
        key, value = parse_param(text)
        params[key], raw[key] = value, text.partition("=")[2]
    runs = []
    for name, (given, defaults) in notebook_params(names, params, raw).items():
        why = exploring(name, given, defaults)
        given = dict(given)
        if why and name not in SCRATCH and OUT_PARAM not in given and OUT_PARAM in defaults:
            given[OUT_PARAM] = _shown(EXPLORE_DIR / name)
        if why:
            given.update({k: v for k, v in NO_CACHE_WRITES.items()
                          if k in defaults and k not in given})
        runs.append({"name": name, "params": given, "explore": why,
                     "out": Path(out) if out else default_out(name, given),
                     "env": cache_environment(bool(why), name in SCRATCH)})
    return runs


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    known = known_notebooks()
    if args.list:
        print("\n".join(known))
        return 0
    if not args.names:
        sys.stderr.write(f"herdrl.repro.reproduce: error: name at least one notebook; known: "
                         f"{', '.join(known) or '(none)'}\n")
        return 2
    unknown = [n for n in args.names if n not in known]
    if unknown:
        sys.stderr.write(f"herdrl.repro.reproduce: error: unknown notebook(s) {', '.join(unknown)}; "
                         f"known: {', '.join(known) or '(none)'} (in {NOTEBOOKS_DIR})\n")
        return 2
    try:
        runs = plan(args.names, args.param, args.out)
    except ValueError as err:  # UsageError, or a --param without '='
        sys.stderr.write(f"herdrl.repro.reproduce: error: {err}\n")
        return 2
    os.environ.setdefault("OMP_NUM_THREADS", "1")  # fastest torch setting on small machines
    failed, total, n = [], time.perf_counter(), len(runs)
    with contextlib.ExitStack() as stack:
        if args.as_fresh_clone:
            try:
                stack.enter_context(fresh_clone())
            except UsageError as err:
                sys.stderr.write(f"herdrl.repro.reproduce: error: {err}\n")
                return 2
        kernel = stack.enter_context(interpreter_kernel())
        for i, run in enumerate(runs, 1):
            name, out = run["name"], run["out"]
            print(f"[{i}/{n}] {name}: running notebooks/{name}.ipynb"
                  + (f" with {run['params']}" if run["params"] else ""), flush=True)
            if run["explore"] and name not in SCRATCH:
                cache = run["env"].get("HERDRL_CACHE_DIR") or os.environ.get(
                    "HERDRL_CACHE_DIR", "")
                print(f"[{i}/{n}] {name}: exploratory ({', '.join(run['explore'])} is not the "
                      f"default): outputs in "
                      f"{_shown(_under_root(run['params'].get(OUT_PARAM, out)))}"
                      + (f", new evaluations cached in {_shown(Path(cache))}" if cache else ""),
                      flush=True)
            try:
                res = run_notebook(name, run["params"], out, kernel, html=not args.no_html,
                                   log_output=args.log_output, env=run["env"])
            except Exception as err:  # noqa: BLE001 (a failing cell: report it, go on)
                failed.append(name)
                first = str(err).strip().splitlines()
                print(f"[{i}/{n}] {name}: FAILED ({type(err).__name__}: "
                      f"{first[-1] if first else ''}); partial notebook in "
                      f"{out / (name + '.ipynb')}", flush=True)
                continue
            outputs = ", ".join(_shown(p) for p in (res["notebook"], res["html"]) if p)
            print(f"[{i}/{n}] {name}: done in {res['seconds']:.1f} s -> {outputs}", flush=True)
    print(f"{n - len(failed)}/{n} notebooks in {time.perf_counter() - total:.1f} s"
          + (f"; failed: {', '.join(failed)}" if failed else ""), flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
