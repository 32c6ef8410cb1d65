"""torch for `make setup`, on the project machines and elsewhere; which Pythons the lock serves.

    python scripts/setup_check.py check [--lock environment.lock] [--dry-run]
    python scripts/setup_check.py torch-index URL [--lock environment.lock] [--dry-run]
    python scripts/setup_check.py wheels --python-version 3.11 3.12 ... [--platform TAG ...]

`check` (after `pip install --no-deps -r environment.lock`): the lock pins torch==2.13.0 and is
installed without dependencies. On the project machines pip takes the local CPU wheel, whose
requirements the lock holds: nothing to do, nothing printed. On an ordinary Linux machine pip
takes PyPI's torch, a CUDA build that declares its CUDA runtime packages (cuda-toolkit[...],
nvidia-cudnn-cu13, triton, ...), which --no-deps left out: `check` warns once and installs
the requirements of torch that are not satisfied (their markers evaluated for this Python, the
lock as constraints), then imports torch in a fresh interpreter. --dry-run prints the plan only.

`torch-index URL` (before the lock; `make setup TORCH_INDEX=URL`): installs the lock's torch
without dependencies from that index, e.g. PyTorch's CPU index
https://download.pytorch.org/whl/cpu, whose 2.13.0+cpu satisfies the lock's torch==2.13.0
(a local version label matches a pin without one), so the lock then leaves it in place. A CPU
build of the pinned version already installed is kept; a CUDA build is replaced.

`wheels`: for each pin of the lock, whether the index (PIP_INDEX_URL, else PyPI) has a wheel for
CPython X.Y on a platform (default: this machine's, e.g. manylinux_2_36_x86_64 and older),
honouring each file's requires-python: what `pip install --no-deps --only-binary=:all:
--python-version X.Y -r environment.lock` would find, without downloading any wheel. Exit 1 when
some pin has no wheel (--allow-sdist: no file at all) for some version.

Runs with the venv's interpreter before herdrl is installed: standard library and packaging
only (pip's vendored copy when packaging is not installed yet); torch is never imported here.
"""
from __future__ import annotations

import argparse
import concurrent.futures
import html
import os
import re
import subprocess
import sys
import urllib.request
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path

try:
    from packaging import tags
    from packaging.markers import default_environment
    from packaging.requirements import Requirement
    from packaging.specifiers import SpecifierSet
    from packaging.utils import (
        InvalidWheelFilename,
        canonicalize_name,
        parse_wheel_filename,
    )
except ImportError:  # a fresh venv, before the lock brings packaging: pip's vendored copy
    from pip._vendor.packaging import tags  # type: ignore[no-redef]
    from pip._vendor.packaging.markers import default_environment  # type: ignore[no-redef]
    from pip._vendor.packaging.requirements import Requirement  # type: ignore[no-redef]
    from pip._vendor.packaging.specifiers import SpecifierSet  # type: ignore[no-redef]
    from pip._vendor.packaging.utils import (  # type: ignore[no-redef]
        InvalidWheelFilename,
        canonicalize_name,
        parse_wheel_filename,
    )

ROOT = Path(__file__).resolve().parents[1]
LOCK = ROOT / "environment.lock"
CPU_INDEX = "https://download.pytorch.org/whl/cpu"
PYPI_SIMPLE = "https://pypi.org/simple"

# name -> (version, requirement strings) of an installed distribution, or None
DistLookup = Callable[[str], tuple[str, list[str]] | None]


# ---------------------------------------------------------------------------------------------
# The lock


def lock_pins(path: Path = LOCK) -> dict[str, str]:
    """{canonical name: pinned version} of a `name==version` lock (comments, markers dropped)."""
    pins = {}
    for line in Path(path).read_text().splitlines():
        line = line.split("#", 1)[0].split(";", 1)[0].strip()
        if not line:
            continue
        name, sep, version = line.partition("==")
        if not sep:
            raise ValueError(f"{path}: not an exact pin: {line!r}")
        pins[canonicalize_name(name.split("[", 1)[0].strip())] = version.strip()
    return pins


def base_version(version: str) -> str:
    """'2.13.0+cpu' -> '2.13.0'."""
    return version.split("+", 1)[0]


# ---------------------------------------------------------------------------------------------
# The installed torch, read without importing it


@dataclass
class TorchInfo:
    version: str
    cuda: str | None  # torch.version.cuda: None for a CPU build
    requires: list[str] = field(default_factory=list)


def cuda_from_version_py(text: str) -> str | None:
    """torch.version.cuda as torch/version.py sets it (`cuda: Optional[str] = '13.0'` or None)."""
    match = re.search(r"^cuda\s*(?::[^=\n]*)?=\s*(.+?)\s*$", text, re.MULTILINE)
    if match is None:
        raise ValueError("torch/version.py sets no `cuda`")
    value = match.group(1)
    if value == "None":
        return None
    string = re.fullmatch(r"""(['"])(.*)\1""", value)
    if string is None:
        raise ValueError(f"torch/version.py: unexpected cuda = {value}")
    return string.group(2)


def installed_torch() -> TorchInfo | None:
    try:
        dist = metadata.distribution("torch")
    except metadata.PackageNotFoundError:
        return None
    requires = list(dist.requires or [])
    version_py = Path(str(dist.locate_file("torch/version.py")))
    if version_py.is_file():
        cuda = cuda_from_version_py(version_py.read_text())
    else:  # no version.py to read: a build that declares CUDA packages is a CUDA build
        local = dist.version.partition("+")[2]
        declared = any(canonicalize_name(Requirement(r).name).startswith(("nvidia-", "cuda-"))
                       for r in requires)
        cuda = local if local.startswith("cu") else ("unknown" if declared else None)
    return TorchInfo(dist.version, cuda, requires)


def installed_dist(name: str) -> tuple[str, list[str]] | None:
    try:
        dist = metadata.distribution(name)
    except metadata.PackageNotFoundError:
        return None
    return dist.version, list(dist.requires or [])


# ---------------------------------------------------------------------------------------------
# The decision after the lock is installed


def applicable(requires: Iterable[str], env: Mapping[str, str],
               extras: Iterable[str] = ()) -> list[Requirement]:
    """The requirements whose markers hold in `env` (for no extra, or one of `extras`)."""
    out = []
    for text in requires:
        req = Requirement(text)
        if req.marker is None or any(req.marker.evaluate({**env, "extra": extra})
                                     for extra in ("", *extras)):
            out.append(req)
    return out


def satisfied(req: Requirement, lookup: DistLookup, env: Mapping[str, str],
              _seen: set | None = None) -> bool:
    """Whether `req` is installed at a matching version, and so (transitively) is everything it
    requires, its requested extras included."""
    seen = set() if _seen is None else _seen
    key = (canonicalize_name(req.name), tuple(sorted(req.extras)))
    if key in seen:
        return True
    seen.add(key)
    found = lookup(req.name)
    if found is None:
        return False
    version, requires = found
    if req.specifier and not req.specifier.contains(version, prereleases=True):
        return False
    return all(satisfied(sub, lookup, env, seen) for sub in applicable(requires, env, req.extras))


def without_marker(req: Requirement) -> str:
    """'cuda-toolkit[cublas,cudart]==13.0.3' of a requirement whose marker held."""
    extras = f"[{','.join(sorted(req.extras))}]" if req.extras else ""
    return f"{req.name}{extras}" + (f" @ {req.url}" if req.url else str(req.specifier))


@dataclass
class Decision:
    install: list[str] = field(default_factory=list)  # requirements to pip install (with deps)
    warning: str | None = None
    error: str | None = None


def decide(torch: TorchInfo | None, pin: str | None, lookup: DistLookup,
           env: Mapping[str, str]) -> Decision:
    """What `make setup` does once the lock is installed with --no-deps."""
    if torch is None:
        return Decision(error=f"torch is not installed (the lock pins torch=={pin}): did "
                              "`pip install -r environment.lock` fail?")
    if pin is not None and base_version(torch.version) != base_version(pin):
        return Decision(error=f"torch {torch.version} is installed, the lock pins torch=={pin}: "
                              "`make clean-venv` and `make setup` again")
    install = [without_marker(req) for req in applicable(torch.requires, env)
               if not satisfied(req, lookup, env)]
    warning = None
    if torch.cuda is not None:
        warning = (f"warning: torch {torch.version} is a CUDA {torch.cuda} build (pip's choice "
                   "from PyPI on Linux); herdrl runs on the CPU. "
                   + (f"Installing the {len(install)} CUDA runtime requirement(s) it declares, "
                      "several GB: " + ", ".join(install) + ". " if install else "")
                   + "For the CPU build instead: make clean-venv && make setup "
                   f"TORCH_INDEX={CPU_INDEX}")
    return Decision(install=install, warning=warning)


def pip(*args: str) -> list[str]:
    return [sys.executable, "-m", "pip", "install", "--disable-pip-version-check", *args]


def check(lock: Path, dry_run: bool = False) -> int:
    torch = installed_torch()
    decision = decide(torch, lock_pins(lock).get("torch"), installed_dist, default_environment())
    if decision.error:
        print(f"setup_check: {decision.error}", file=sys.stderr)
        return 1
    if decision.warning:
        print(decision.warning, file=sys.stderr)
    if dry_run:
        print(f"torch {torch.version}, cuda {torch.cuda}; to install: "
              + (" ".join(decision.install) or "nothing"))
        return 0
    if decision.install:
        subprocess.run(pip("--quiet", "-c", str(lock), *decision.install), check=True)
    probe = "import torch; print(torch.__version__, torch.version.cuda)"
    result = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                            check=False)
    if result.returncode != 0:
        print(f"setup_check: `import torch` fails:\n{result.stderr.strip()[-2000:]}\n"
              f"For the CPU build: make clean-venv && make setup TORCH_INDEX={CPU_INDEX}",
              file=sys.stderr)
        return 1
    return 0


# ---------------------------------------------------------------------------------------------
# TORCH_INDEX: the lock's torch from another index, before the lock


def torch_index_action(torch: TorchInfo | None, pin: str) -> str:
    """'keep' (the pinned version, a CPU build, is installed), 'install' or 'reinstall'."""
    if torch is None:
        return "install"
    if base_version(torch.version) == base_version(pin) and torch.cuda is None:
        return "keep"
    return "reinstall"


def torch_index(url: str, lock: Path, dry_run: bool = False) -> int:
    pin = lock_pins(lock)["torch"]
    action = torch_index_action(installed_torch(), pin)
    command = pip("--quiet", "--no-deps", "--index-url", url, f"torch=={pin}",
                  *(["--force-reinstall"] if action == "reinstall" else []))
    if dry_run:
        print(f"{action}: " + ("" if action == "keep" else " ".join(command)))
        return 0
    if action == "keep":
        return 0
    print(f"setup_check: torch=={pin} from {url}")
    subprocess.run(command, check=True)
    torch = installed_torch()
    if torch is not None and torch.cuda is not None:
        print(f"setup_check: warning: {url} gave torch {torch.version}, a CUDA {torch.cuda} "
              "build", file=sys.stderr)
    return 0


# ---------------------------------------------------------------------------------------------
# Which Pythons the lock has wheels for


@dataclass
class IndexFile:
    filename: str
    requires_python: str | None = None


_ANCHOR = re.compile(r"<a\s([^>]*)>\s*([^<]*?)\s*</a>", re.IGNORECASE)
_REQUIRES_PYTHON = re.compile(r"""data-requires-python\s*=\s*["']([^"']*)["']""", re.IGNORECASE)


def parse_simple_page(text: str) -> list[IndexFile]:
    """The files of a PEP 503 simple project page (a link's text is its file's name)."""
    files = []
    for attrs, label in _ANCHOR.findall(text):
        requires = _REQUIRES_PYTHON.search(attrs) if "requires-python" in attrs else None
        files.append(IndexFile(html.unescape(label) if "&" in label else label,
                               html.unescape(requires.group(1)) if requires else None))
    return files


def fetch_files(index_url: str, name: str, timeout: float = 60) -> list[IndexFile]:
    url = f"{index_url.rstrip('/')}/{canonicalize_name(name)}/"
    request = urllib.request.Request(url, headers={"Accept": "text/html"})
    with urllib.request.urlopen(request, timeout=timeout) as response:
        return parse_simple_page(response.read().decode("utf-8", "replace"))


_LEGACY_MANYLINUX = {"manylinux2014": 17, "manylinux2010": 12, "manylinux1": 5}


def expand_platforms(platforms: Iterable[str]) -> list[str]:
    """Each platform with the older ones its wheels' users accept, as pip's --platform does:
    manylinux_2_28_x86_64 also takes manylinux_2_27 ... manylinux_2_5 (and their legacy names
    manylinux2014/2010/1), macosx_14_0_arm64 also macosx_13_0 ... and universal2."""
    out: list[str] = []
    for platform in platforms:
        many = re.fullmatch(r"manylinux_2_(\d+)_(.+)", platform)
        legacy = re.fullmatch(r"(manylinux2014|manylinux2010|manylinux1)_(.+)", platform)
        mac = re.fullmatch(r"macosx_(\d+)_(\d+)_(.+)", platform)
        if many or legacy:
            glibc, arch = ((int(many.group(1)), many.group(2)) if many
                           else (_LEGACY_MANYLINUX[legacy.group(1)], legacy.group(2)))
            for minor in range(glibc, 4, -1):
                out.append(f"manylinux_2_{minor}_{arch}")
                out += [f"{name}_{arch}" for name, value in _LEGACY_MANYLINUX.items()
                        if value == minor]
        elif mac:
            out += tags.mac_platforms((int(mac.group(1)), int(mac.group(2))), mac.group(3))
        else:
            out.append(platform)
    return list(dict.fromkeys(out))


def target_tags(python_version: tuple[int, int], platforms: Iterable[str]) -> set:
    """The wheel tags pip accepts for CPython X.Y on `platforms` (--python-version X.Y)."""
    platforms = list(platforms)
    interpreter = f"cp{python_version[0]}{python_version[1]}"
    return (set(tags.cpython_tags(python_version, abis=[interpreter], platforms=platforms))
            | set(tags.compatible_tags(python_version, interpreter, platforms)))


_SDIST_SUFFIXES = (".tar.gz", ".zip", ".tar.bz2", ".tgz", ".tar.xz", ".tar")


def file_status(files: Iterable[IndexFile], version: str, python_version: tuple[int, int],
                accepted: set) -> str:
    """'wheel', 'sdist' (only a source distribution fits) or 'none', for pin `==version`."""
    spec = SpecifierSet(f"=={version}")
    python = "{}.{}.0".format(*python_version)
    matches: dict[str, bool] = {}  # a page lists each version many times: parse each once

    def pinned(file_version: str) -> bool:
        if file_version not in matches:
            try:
                matches[file_version] = spec.contains(file_version, prereleases=True)
            except ValueError:  # not a PEP 440 version
                matches[file_version] = False
        return matches[file_version]

    def fits_python(item: IndexFile) -> bool:
        try:
            return (not item.requires_python
                    or SpecifierSet(item.requires_python).contains(python, prereleases=True))
        except ValueError:  # an unparsable requires-python: pip ignores it too
            return True

    sdist = False
    for item in files:
        if item.filename.endswith(".whl"):
            parts = item.filename[:-4].split("-")
            if len(parts) not in (5, 6) or not pinned(parts[1]) or not fits_python(item):
                continue
            try:
                file_tags = parse_wheel_filename(item.filename)[3]
            except InvalidWheelFilename:
                continue
            if file_tags & accepted:
                return "wheel"
        elif not sdist and item.filename.endswith(_SDIST_SUFFIXES):
            stem = next(item.filename[:-len(x)] for x in _SDIST_SUFFIXES
                        if item.filename.endswith(x))
            sdist = "-" in stem and pinned(stem.rsplit("-", 1)[1]) and fits_python(item)
    return "sdist" if sdist else "none"


def lock_wheels(pins: Mapping[str, str], python_versions: Iterable[tuple[int, int]],
                platforms: Iterable[str], index_url: str = PYPI_SIMPLE,
                fetch: Callable[[str, str], list[IndexFile]] = fetch_files,
                workers: int = 8) -> dict[tuple[int, int], dict[str, str]]:
    """{python version: {pin's name: 'wheel' | 'sdist' | 'none'}}; each page is fetched once."""
    platforms = expand_platforms(platforms)
    with concurrent.futures.ThreadPoolExecutor(workers) as pool:
        pages = dict(zip(pins, pool.map(lambda name: fetch(index_url, name), pins)))
    out = {}
    for python_version in python_versions:
        accepted = target_tags(python_version, platforms)
        out[python_version] = {name: file_status(pages[name], version, python_version, accepted)
                               for name, version in pins.items()}
    return out


def wheels(lock: Path, versions: list[str], platforms: list[str] | None,
           index_url: str, allow_sdist: bool) -> int:
    pins = lock_pins(lock)
    label = ", ".join(platforms or [])
    if not platforms:
        platforms = list(tags.platform_tags())
        label = f"this machine's {len(platforms)} ({', '.join(platforms[:2])}, ...)"
    parsed = [tuple(int(part) for part in v.split(".")[:2]) for v in versions]
    report = lock_wheels(pins, parsed, platforms, index_url)
    failed = False
    print(f"{lock.name}: {len(pins)} pins; index {index_url}; platform tags {label}")
    for python_version, status in report.items():
        sdist = [f"{n}=={pins[n]}" for n, s in status.items() if s == "sdist"]
        none = [f"{n}=={pins[n]}" for n, s in status.items() if s == "none"]
        failed = failed or bool(none) or (bool(sdist) and not allow_sdist)
        parts = [f"only a source distribution: {', '.join(sdist)}" if sdist else "",
                 f"no file at all: {', '.join(none)}" if none else ""]
        print("  Python {}.{}: ".format(*python_version)
              + ("; ".join(filter(None, parts)) or "a wheel for every pin"))
    return 1 if failed else 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--lock", type=Path, default=LOCK)
    sub = parser.add_subparsers(dest="command", required=True)
    p_check = sub.add_parser("check", parents=[common],
                             help="after the lock: a CUDA torch gets what it needs")
    p_check.add_argument("--dry-run", action="store_true", help="print the plan only")
    p_index = sub.add_parser("torch-index", parents=[common],
                             help="before the lock: torch from this index")
    p_index.add_argument("url")
    p_index.add_argument("--dry-run", action="store_true", help="print the pip command only")
    p_wheels = sub.add_parser("wheels", parents=[common],
                              help="which Pythons the lock has wheels for")
    p_wheels.add_argument("--python-version", nargs="+", required=True, metavar="X.Y")
    p_wheels.add_argument("--platform", action="append", metavar="TAG",
                          help="wheel platform tag, e.g. manylinux_2_28_x86_64 (older manylinux "
                               "and macOS tags follow; repeatable; default: this machine's)")
    p_wheels.add_argument("--index-url", default=os.environ.get("PIP_INDEX_URL") or PYPI_SIMPLE)
    p_wheels.add_argument("--allow-sdist", action="store_true",
                          help="a pin with only a source distribution does not fail")
    args = parser.parse_args(argv)
    if args.command == "check":
        return check(args.lock, args.dry_run)
    if args.command == "torch-index":
        return torch_index(args.url, args.lock, args.dry_run)
    return wheels(args.lock, args.python_version, args.platform, args.index_url, args.allow_sdist)


if __name__ == "__main__":
    sys.exit(main())
