"""MKL's kernels on this CPU with and without herdrl's vendor-check library, side by side.

    python benchmarks/mkl_on_amd.py [--methods st2 lm-sarl ...] [--scenarios 5H2O 5H] [--quick]

Runs benchmarks/step_speed.py twice, in fresh processes, with HERDRL_MKL_ON_AMD=0 and =1 (see
herdrl/util/mkl_on_amd.py), and prints both tables and the per-path ratio of the step times.
On an Intel CPU, or an AMD one without AVX-512, both runs take the same kernels (the library is
not loaded), so the ratios are ~1 and only say how much the machine varies between runs.
"""
from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
# a row of step_speed.py's table: "method scen MFLOP | path ms/upd GFLOP/s ratio x | ...", the
# method, scenario and MFLOP only on a method's first row
ROW = re.compile(r"^\s*(?:(\S+)\s+(\S+)\s+[\d.]+\s*)?\|\s*(.+?)\s{2,}([\d.]+)\s+[\d.]+"
                 r"\s+[\d.]+x")


def step_table(setting: str, extra: list[str]) -> tuple[str, dict]:
    env = {**os.environ, "HERDRL_MKL_ON_AMD": setting, "OMP_NUM_THREADS": "1",
           "OMP_WAIT_POLICY": "PASSIVE"}
    out = subprocess.run([sys.executable, str(HERE / "step_speed.py"), *extra], env=env,
                         capture_output=True, text=True, check=True).stdout
    return out, step_times(out)


def step_times(table: str) -> dict:
    """{(method, scenario, path): ms per update} of a step_speed.py table."""
    times, where = {}, None
    for line in table.splitlines():
        m = ROW.match(line)
        if m:
            where = (m.group(1), m.group(2)) if m.group(1) else where
            times[(*where, m.group(3).strip())] = float(m.group(4))
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--methods", nargs="+", default=["st2", "lm-sarl", "lstm-rl",
                                                         "gat-drl", "her-drl"])
    parser.add_argument("--scenarios", nargs="+", default=["5H2O"])
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    extra = ["--methods", *args.methods, "--scenarios", *args.scenarios]
    extra += ["--quick"] if args.quick else []
    results = {}
    for setting in ("0", "1"):
        out, times = step_table(setting, extra)
        print(f"--- HERDRL_MKL_ON_AMD={setting}\n{out}")
        results[setting] = times
    print("step time, library off / on (above 1: the library's kernels are faster)")
    for key, off in results["0"].items():
        on = results["1"].get(key)
        if on:
            print(f"  {key[0]:16s} {key[1]:5s} {key[2]:20s} {off:8.2f} / {on:8.2f} ms"
                  f" = {off / on:5.2f}x")


if __name__ == "__main__":
    main()
