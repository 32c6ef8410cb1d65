"""Run the paper's notebooks: `python -m herdrl.reproduce table1 table2 ablation ...`.

Each name is a notebook `notebooks/<name>.ipynb`; papermill executes it with the current
Python interpreter (a kernel spec pointing at sys.executable is made for the run, so no
Jupyter kernel needs installing) into `paper_figures/notebooks/<name>.ipynb`, and nbconvert
exports it to `<name>.html` beside it. The notebooks write their own outputs (tables, figures)
under `paper_figures/`; an exploration notebook (`SCRATCH`: explore) writes them and its
executed copy to its `out_dir` instead (default `explore_out/`, git-ignored).
`--param key=value` (repeatable) overrides a notebook parameter; the value is read as JSON
when it parses (20, 0.5, true, null, ["a"]) and as a string otherwise.

    python -m herdrl.reproduce table1 table2 ablation
    python -m herdrl.reproduce table1 --param cases=20 --param out_dir=/tmp/t --out /tmp/t/nb
"""
from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
NOTEBOOKS_DIR = ROOT / "notebooks"
OUT_DIR = ROOT / "paper_figures" / "notebooks"
KERNEL_NAME = "herdrl-reproduce"
# notebooks that explore rather than regenerate: name -> their out_dir default (git-ignored);
# their executed copy goes there too (or to the out_dir passed), never to paper_figures/
SCRATCH = {"explore": "explore_out"}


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
    saved = {k: os.environ.get(k) for k in ("JUPYTER_PATH", "PYTHONPATH")}
    os.environ["JUPYTER_PATH"] = os.pathsep.join(filter(None, [str(tmp), saved["JUPYTER_PATH"]]))
    # the kernel imports this checkout even where herdrl is not installed
    os.environ["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), saved["PYTHONPATH"]]))
    try:
        yield KERNEL_NAME
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        shutil.rmtree(tmp, ignore_errors=True)


def default_out(name: str, parameters: dict | None = None) -> Path:
    """Where the executed copy of notebook `name` goes when --out is not given."""
    if name not in SCRATCH:
        return OUT_DIR
    out = Path(str((parameters or {}).get("out_dir", SCRATCH[name])))
    return out if out.is_absolute() else ROOT / out


def export_html(notebook: Path) -> Path:
    from nbconvert import HTMLExporter

    body, _ = HTMLExporter().from_filename(str(notebook))
    out = notebook.with_suffix(".html")
    out.write_text(body, encoding="utf-8")
    return out


def run_notebook(name: str, parameters: dict | None = None, out_dir: Path = OUT_DIR,
                 kernel_name: str = KERNEL_NAME, html: bool = True, log_output: bool = False,
                 notebooks_dir: Path = NOTEBOOKS_DIR) -> dict:
    """Execute notebooks/<name>.ipynb into out_dir/<name>.ipynb (+ .html); returns
    {"notebook", "html", "seconds"}. Raises papermill's PapermillExecutionError on a failing
    cell (the partly executed notebook is still written)."""
    import papermill

    source = Path(notebooks_dir) / f"{name}.ipynb"
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    target = out_dir / f"{name}.ipynb"
    start = time.perf_counter()
    papermill.execute_notebook(str(source), str(target), parameters=dict(parameters or {}),
                               kernel_name=kernel_name, cwd=str(ROOT), progress_bar=False,
                               log_output=log_output)
    result = {"notebook": target, "html": export_html(target) if html else None}
    result["seconds"] = time.perf_counter() - start
    return result


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m herdrl.reproduce",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", help="notebooks to run (see --list)")
    parser.add_argument("--param", action="append", default=[], metavar="KEY=VALUE",
                        help="notebook parameter, repeatable (JSON value or string)")
    parser.add_argument("--out", default=None,
                        help="folder for the executed notebooks and their HTML (default "
                             "paper_figures/notebooks; explore: its out_dir)")
    parser.add_argument("--no-html", action="store_true", help="skip the HTML export")
    parser.add_argument("--log-output", action="store_true",
                        help="stream the notebooks' cell output while they run")
    parser.add_argument("--list", action="store_true", help="list the known notebooks")
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    known = known_notebooks()
    if args.list:
        print("\n".join(known))
        return 0
    if not args.names:
        sys.stderr.write(f"herdrl.reproduce: error: name at least one notebook; known: "
                         f"{', '.join(known) or '(none)'}\n")
        return 2
    unknown = [n for n in args.names if n not in known]
    if unknown:
        sys.stderr.write(f"herdrl.reproduce: error: unknown notebook(s) {', '.join(unknown)}; "
                         f"known: {', '.join(known) or '(none)'} (in {NOTEBOOKS_DIR})\n")
        return 2
    try:
        params = dict(parse_param(p) for p in args.param)
    except ValueError as err:
        sys.stderr.write(f"herdrl.reproduce: error: {err}\n")
        return 2
    os.environ.setdefault("OMP_NUM_THREADS", "1")  # fastest torch setting on small machines
    failed, total = [], time.perf_counter()
    with interpreter_kernel() as kernel:
        for i, name in enumerate(args.names, 1):
            print(f"[{i}/{len(args.names)}] {name}: running notebooks/{name}.ipynb"
                  + (f" with {params}" if params else ""), flush=True)
            out = Path(args.out) if args.out else default_out(name, params)
            try:
                res = run_notebook(name, params, out, kernel, html=not args.no_html,
                                   log_output=args.log_output)
            except Exception as err:  # noqa: BLE001 (a failing cell: report it, go on)
                failed.append(name)
                first = str(err).strip().splitlines()
                print(f"[{i}/{len(args.names)}] {name}: FAILED ({type(err).__name__}: "
                      f"{first[-1] if first else ''}); partial notebook in "
                      f"{out / (name + '.ipynb')}", flush=True)
                continue
            outputs = ", ".join(str(p) for p in (res["notebook"], res["html"]) if p)
            print(f"[{i}/{len(args.names)}] {name}: done in {res['seconds']:.1f} s -> "
                  f"{outputs}", flush=True)
    print(f"{len(args.names) - len(failed)}/{len(args.names)} notebooks in "
          f"{time.perf_counter() - total:.1f} s" + (f"; failed: {', '.join(failed)}"
                                                     if failed else ""), flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
