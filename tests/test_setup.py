"""scripts/setup_check.py, which `make setup` runs around `pip install --no-deps -r
environment.lock`: a CPU torch needs nothing, PyPI's CUDA torch gets the runtime packages it
declares (markers and extras honoured, the lock's packages counted as installed), TORCH_INDEX
takes torch from another index first; and which Pythons the lock has wheels for (offline on fake
index pages, and once against PyPI for Python 3.12, skipped when PyPI is unreachable)."""
from __future__ import annotations

import importlib.util
import os
import shutil
import subprocess
import sys
import urllib.error
import urllib.request
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "setup_check.py"


def _load():
    spec = importlib.util.spec_from_file_location("setup_check", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules["setup_check"] = module
    spec.loader.exec_module(module)
    return module


sc = _load()

# torch 2.13.0's requirements: the local CPU wheel's, and PyPI's cp312 manylinux_2_28_x86_64
# wheel's (its METADATA as published).
CPU_REQUIRES = [
    "filelock", "typing-extensions>=4.10.0", "setuptools>=77.0.3", "sympy>=1.13.3",
    "networkx>=2.5.1", "jinja2", "fsspec>=0.8.5",
    'optree>=0.13.0; extra == "optree"', 'opt-einsum>=3.3; extra == "opt-einsum"',
    'pyyaml; extra == "pyyaml"',
]
TOOLKIT = ("cuda-toolkit[cublas,cudart,cufft,cufile,cupti,curand,cusolver,cusparse,nvjitlink,"
           "nvrtc,nvtx]==13.0.3")
CUDA_REQUIRES = CPU_REQUIRES[:7] + [
    TOOLKIT + '; platform_system == "Linux"',
    'cuda-bindings<14,>=13.0.3; platform_system == "Linux" and python_version < "3.15"',
    'nvidia-cudnn-cu13==9.20.0.48; platform_system == "Linux"',
    'nvidia-cusparselt-cu13==0.8.1; platform_system == "Linux"',
    'nvidia-nccl-cu13==2.29.7; platform_system == "Linux"',
    'nvidia-nvshmem-cu13==3.4.5; platform_system == "Linux"',
    'triton==3.7.1; platform_system == "Linux" and python_version < "3.15"',
] + CPU_REQUIRES[7:]
CUDA_RUNTIME = [
    TOOLKIT, "cuda-bindings<14,>=13.0.3", "nvidia-cudnn-cu13==9.20.0.48",
    "nvidia-cusparselt-cu13==0.8.1", "nvidia-nccl-cu13==2.29.7", "nvidia-nvshmem-cu13==3.4.5",
    "triton==3.7.1",
]
LINUX_312 = {"platform_system": "Linux", "python_version": "3.12", "sys_platform": "linux",
             "platform_machine": "x86_64", "python_full_version": "3.12.4", "os_name": "posix"}
# what the lock installs of torch's own requirements (versions from environment.lock)
LOCKED = {"filelock": ("4.4.2", []), "typing-extensions": ("4.16.0", []),
          "setuptools": ("84.2.1", []), "sympy": ("1.14.0", ["mpmath<1.4,>=1.1.0"]),
          "mpmath": ("1.3.0", []), "networkx": ("3.6.1", ['numpy>=1.25; extra == "default"']),
          "jinja2": ("3.1.6", ["MarkupSafe>=2.0"]), "markupsafe": ("3.0.4", []),
          "fsspec": ("2026.9.0", [])}
CUDA_TOOLKIT = ("13.0.3.0", ['nvidia-cublas==13.*; extra == "cublas"',
                             'nvidia-cuda-runtime==13.*; extra == "cudart"'])


def lookup(dists):
    table = {sc.canonicalize_name(name): value for name, value in dists.items()}
    return lambda name: table.get(sc.canonicalize_name(name))


# --- the decision after `pip install --no-deps -r environment.lock` ----------------------------

def test_cpu_build_needs_nothing():
    torch = sc.TorchInfo("2.13.0+cpu", None, CPU_REQUIRES)
    decision = sc.decide(torch, "2.13.0", lookup(LOCKED), LINUX_312)
    assert decision == sc.Decision(install=[], warning=None, error=None)


def test_cpu_build_gets_a_missing_requirement_transitively():
    dists = {**LOCKED}
    del dists["mpmath"]  # sympy is installed, what it needs is not
    decision = sc.decide(sc.TorchInfo("2.13.0+cpu", None, CPU_REQUIRES), "2.13.0",
                         lookup(dists), LINUX_312)
    assert decision.install == ["sympy>=1.13.3"] and decision.warning is None
    dists["filelock"] = ("3.0.0", [])  # too old for nothing: filelock has no specifier
    dists["typing-extensions"] = ("4.9.0", [])  # too old for >=4.10.0
    decision = sc.decide(sc.TorchInfo("2.13.0", None, CPU_REQUIRES), "2.13.0", lookup(dists),
                         LINUX_312)
    assert decision.install == ["typing-extensions>=4.10.0", "sympy>=1.13.3"]


def test_cuda_build_warns_and_installs_its_declared_runtime():
    torch = sc.TorchInfo("2.13.0", "13.0", CUDA_REQUIRES)
    decision = sc.decide(torch, "2.13.0", lookup(LOCKED), LINUX_312)
    assert decision.error is None
    assert decision.install == CUDA_RUNTIME  # torch's own order, markers dropped, extras kept
    assert "CUDA 13.0 build" in decision.warning
    assert "TORCH_INDEX=https://download.pytorch.org/whl/cpu" in decision.warning
    assert "nvidia-nccl-cu13==2.29.7" in decision.warning


def test_cuda_requirements_follow_their_markers():
    torch = sc.TorchInfo("2.13.0", "13.0", CUDA_REQUIRES)
    windows = {**LINUX_312, "platform_system": "Windows", "sys_platform": "win32"}
    assert sc.decide(torch, "2.13.0", lookup(LOCKED), windows).install == []
    py315 = {**LINUX_312, "python_version": "3.15", "python_full_version": "3.15.0"}
    install = sc.decide(torch, "2.13.0", lookup(LOCKED), py315).install
    assert install == [r for r in CUDA_RUNTIME if not r.startswith(("triton", "cuda-bindings"))]


def test_cuda_runtime_already_installed_and_extras_checked():
    torch = sc.TorchInfo("2.13.0", "13.0", CUDA_REQUIRES)
    complete = {**LOCKED, "cuda-toolkit": CUDA_TOOLKIT, "nvidia-cublas": ("13.1.1.3", []),
                "nvidia-cuda-runtime": ("13.0.96", []), "cuda-bindings": ("13.5.1", []),
                "nvidia-cudnn-cu13": ("9.20.0.48", []), "nvidia-cusparselt-cu13": ("0.8.1", []),
                "nvidia-nccl-cu13": ("2.29.7", []), "nvidia-nvshmem-cu13": ("3.4.5", []),
                "triton": ("3.7.1", [])}
    decision = sc.decide(torch, "2.13.0", lookup(complete), LINUX_312)
    assert decision.install == [] and "CUDA 13.0 build" in decision.warning
    assert "Installing" not in decision.warning
    partial = {**complete}
    del partial["nvidia-cublas"]  # cuda-toolkit is there, its [cublas] extra's package is not
    partial["triton"] = ("3.6.0", [])  # the wrong version
    decision = sc.decide(torch, "2.13.0", lookup(partial), LINUX_312)
    assert decision.install == [CUDA_RUNTIME[0], "triton==3.7.1"]


def test_missing_or_other_torch_is_an_error():
    assert "torch is not installed" in sc.decide(None, "2.13.0", lookup(LOCKED), LINUX_312).error
    other = sc.decide(sc.TorchInfo("2.12.1+cpu", None, CPU_REQUIRES), "2.13.0", lookup(LOCKED),
                      LINUX_312)
    assert "torch 2.12.1+cpu is installed, the lock pins torch==2.13.0" in other.error
    assert other.install == []
    # a local version label (+cpu, +cu130) is the pinned version, as pip counts it
    labelled = sc.decide(sc.TorchInfo("2.13.0+cu130", "13.0", CPU_REQUIRES), "2.13.0",
                         lookup(LOCKED), LINUX_312)
    assert labelled.error is None


def test_cpu_index_version_satisfies_the_lock_pin():
    # why TORCH_INDEX works: the CPU index's 2.13.0+cpu satisfies the lock's torch==2.13.0
    assert sc.SpecifierSet("==2.13.0").contains("2.13.0+cpu")
    assert not sc.SpecifierSet("==2.13.0+cpu").contains("2.13.0")
    assert not sc.SpecifierSet("==2.13.0").contains("2.13.1+cpu")


def test_cuda_read_from_version_py():
    cpu = ("from typing import Optional\n__version__ = '2.13.0+cpu'\ndebug = False\n"
           "cuda: Optional[str] = None\ngit_version = 'cf30'\nhip: Optional[str] = None\n")
    assert sc.cuda_from_version_py(cpu) is None
    assert sc.cuda_from_version_py(cpu.replace("cuda: Optional[str] = None",
                                               "cuda: Optional[str] = '13.0'")) == "13.0"
    assert sc.cuda_from_version_py('cuda = "12.8"\nhip = None\n') == "12.8"
    with pytest.raises(ValueError):
        sc.cuda_from_version_py("hip = None\n")


def test_torch_index_action():
    assert sc.torch_index_action(None, "2.13.0") == "install"
    assert sc.torch_index_action(sc.TorchInfo("2.13.0+cpu", None), "2.13.0") == "keep"
    assert sc.torch_index_action(sc.TorchInfo("2.13.0", "13.0"), "2.13.0") == "reinstall"
    assert sc.torch_index_action(sc.TorchInfo("2.12.1+cpu", None), "2.13.0") == "reinstall"


def test_lock_pins(tmp_path):
    lock = tmp_path / "lock"
    lock.write_text("# header\nTyping_Extensions==4.16.0\n\ntorch==2.13.0  # cpu\n"
                    'pywin32==311; sys_platform == "win32"\n')
    assert sc.lock_pins(lock) == {"typing-extensions": "4.16.0", "torch": "2.13.0",
                                  "pywin32": "311"}
    lock.write_text("numpy>=2.0\n")
    with pytest.raises(ValueError, match="not an exact pin"):
        sc.lock_pins(lock)
    assert sc.lock_pins(ROOT / "environment.lock")["torch"] == "2.13.0"


# --- the command line, as `make setup` runs it ----------------------------------------------

def _run(*args, env_extra=None):
    env = {**os.environ, **(env_extra or {})}
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True,
                          env=env, timeout=120, check=False)


def test_check_on_this_environment_has_nothing_to_install():
    # holds wherever `make setup` finished: a CPU torch, or a CUDA one with its runtime installed
    result = _run("check", "--dry-run")
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith("torch 2.13.0") and "to install: nothing" in result.stdout


def _fake_torch(site: Path, version: str, cuda: str | None, requires: list[str]) -> dict:
    (site / "torch").mkdir(parents=True)
    (site / "torch" / "version.py").write_text(
        f"__version__ = '{version}'\ncuda: Optional[str] = {cuda and repr(cuda)}\n")
    info = site / f"torch-{version}.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.4\nName: torch\n"
                                   f"Version: {version}\n"
                                   + "".join(f"Requires-Dist: {r}\n" for r in requires))
    return {"PYTHONPATH": str(site)}  # found before the venv's own torch


@pytest.mark.skipif(not sys.platform.startswith("linux") or sys.version_info >= (3, 15),
                    reason="the CUDA requirements' markers hold on Linux, Python < 3.15")
def test_check_on_a_fake_cuda_torch(tmp_path):
    env = _fake_torch(tmp_path, "2.13.0", "13.0", CUDA_REQUIRES)
    result = _run("check", "--dry-run", env_extra=env)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == ("torch 2.13.0, cuda 13.0; to install: "
                                     + " ".join(CUDA_RUNTIME))
    assert result.stderr.startswith("warning: torch 2.13.0 is a CUDA 13.0 build")
    # --- and TORCH_INDEX would replace it
    result = _run("torch-index", "https://example.invalid/whl/cpu", "--dry-run", env_extra=env)
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith("reinstall: ")
    assert result.stdout.rstrip().endswith("--no-deps --index-url https://example.invalid/whl/cpu "
                                           "torch==2.13.0 --force-reinstall")


def test_check_refuses_another_torch_version(tmp_path):
    env = _fake_torch(tmp_path, "2.12.1+cpu", None, CPU_REQUIRES)
    result = _run("check", "--dry-run", env_extra=env)
    assert result.returncode == 1
    assert "torch 2.12.1+cpu is installed, the lock pins torch==2.13.0" in result.stderr


@pytest.mark.skipif(shutil.which("make") is None, reason="needs make")
def test_make_setup_runs_the_check_and_takes_torch_index():
    def recipe(*args):
        out = subprocess.run(["make", "-n", "-B", ".venv/.installed", *args], cwd=ROOT,
                             capture_output=True, text=True, timeout=60, check=False)
        assert out.returncode == 0, out.stderr
        return out.stdout.splitlines()
    plain = recipe()
    assert not any("torch-index" in line for line in plain)
    assert any(line.endswith("scripts/setup_check.py check") for line in plain)
    indexed = recipe("TORCH_INDEX=https://download.pytorch.org/whl/cpu")
    first = next(i for i, line in enumerate(indexed) if "torch-index" in line)
    lock = next(i for i, line in enumerate(indexed) if "-r environment.lock" in line)
    assert indexed[first].endswith("torch-index https://download.pytorch.org/whl/cpu")
    assert first < lock


# --- which Pythons the lock has wheels for --------------------------------------------------

PAGE = """<!DOCTYPE html><html><body><h1>Links for demo</h1>
<a href="https://files.example/demo-1.0-cp311-cp311-manylinux_2_17_x86_64.manylinux2014_x86_64.whl#sha256=00" data-requires-python="&gt;=3.11">demo-1.0-cp311-cp311-manylinux_2_17_x86_64.manylinux2014_x86_64.whl</a><br/>
<a href="https://files.example/demo-1.0-cp312-cp312-macosx_11_0_arm64.whl#sha256=01" data-requires-python="&gt;=3.11">demo-1.0-cp312-cp312-macosx_11_0_arm64.whl</a><br/>
<a href="https://files.example/demo-1.0-py3-none-any.whl#sha256=02" data-requires-python="&gt;=3.13">demo-1.0-py3-none-any.whl</a><br/>
<a href="https://files.example/demo-1.0.tar.gz#sha256=03" data-requires-python="&gt;=3.11">demo-1.0.tar.gz</a><br/>
<a href="https://files.example/demo-2.0-cp312-cp312-manylinux_2_28_x86_64.whl#sha256=04">demo-2.0-cp312-cp312-manylinux_2_28_x86_64.whl</a><br/>
</body></html>"""
X86 = sc.expand_platforms(["manylinux_2_28_x86_64"])


def test_parse_simple_page():
    files = sc.parse_simple_page(PAGE)
    assert [f.filename for f in files][:2] == [
        "demo-1.0-cp311-cp311-manylinux_2_17_x86_64.manylinux2014_x86_64.whl",
        "demo-1.0-cp312-cp312-macosx_11_0_arm64.whl"]
    assert files[0].requires_python == ">=3.11" and files[-1].requires_python is None


def test_file_status():
    files = sc.parse_simple_page(PAGE)

    def status(version, python, platforms=X86):
        return sc.file_status(files, version, python, sc.target_tags(python, platforms))
    assert status("1.0", (3, 11)) == "wheel"  # the cp311 manylinux2014 wheel
    assert status("1.0", (3, 12)) == "sdist"  # cp312 only for macOS; py3 needs 3.13
    assert status("1.0", (3, 13)) == "wheel"  # the py3-none-any wheel
    assert status("1.0", (3, 10)) == "none"   # every file requires 3.11
    assert status("1.0", (3, 12), sc.expand_platforms(["macosx_14_0_arm64"])) == "wheel"
    assert status("2.0", (3, 12)) == "wheel"
    assert status("2.0", (3, 12), sc.expand_platforms(["manylinux_2_17_x86_64"])) == "none"
    assert status("3.0", (3, 12)) == "none"
    local = [sc.IndexFile("torch-2.13.0+cpu-cp312-cp312-manylinux_2_28_x86_64.whl")]
    assert sc.file_status(local, "2.13.0", (3, 12), sc.target_tags((3, 12), X86)) == "wheel"


def test_expand_platforms():
    x86 = sc.expand_platforms(["manylinux_2_28_x86_64"])
    assert x86[0] == "manylinux_2_28_x86_64" and x86[-1] == "manylinux1_x86_64"
    assert {"manylinux_2_17_x86_64", "manylinux2014_x86_64", "manylinux2010_x86_64"} <= set(x86)
    assert "manylinux_2_29_x86_64" not in x86
    assert sc.expand_platforms(["manylinux2014_aarch64"])[:2] == ["manylinux_2_17_aarch64",
                                                                  "manylinux2014_aarch64"]
    assert "macosx_11_0_arm64" in sc.expand_platforms(["macosx_14_0_arm64"])
    assert sc.expand_platforms(["win_amd64"]) == ["win_amd64"]


def test_lock_wheels_offline():
    pages = {"demo": sc.parse_simple_page(PAGE)}
    report = sc.lock_wheels({"demo": "1.0"}, [(3, 10), (3, 11), (3, 12)],
                            ["manylinux_2_28_x86_64"], fetch=lambda index, name: pages[name])
    assert report == {(3, 10): {"demo": "none"}, (3, 11): {"demo": "wheel"},
                      (3, 12): {"demo": "sdist"}}


def _pypi_reachable() -> str | None:
    try:
        urllib.request.urlopen(f"{sc.PYPI_SIMPLE}/pip/", timeout=10).close()
    except (urllib.error.URLError, OSError) as exc:
        return f"PyPI unreachable ({exc})"
    return None


def test_lock_resolves_for_python_312_on_pypi():
    """The lock's --no-deps install for CPython 3.12 on Linux x86_64: a wheel for every pin
    (torch's is PyPI's CUDA build there); 3.10 is refused (contourpy, numpy need 3.11).
    About 40 MB of index pages, ~10 s."""
    reason = _pypi_reachable()
    if reason:
        pytest.skip(reason)
    pins = sc.lock_pins(ROOT / "environment.lock")
    report = sc.lock_wheels(pins, [(3, 12), (3, 10)], ["manylinux_2_28_x86_64"])
    assert {n: s for n, s in report[(3, 12)].items() if s != "wheel"} == {}
    assert report[(3, 10)]["contourpy"] == "none" and report[(3, 10)]["numpy"] == "none"
