"""Command line: `python -m herdrl {cases,import-authors,evaluate,train,pack-run,
    merge-results,campaign,record} ...`.

Bad input (scenario strings, numbers, case ranges, impossible placements, output paths that
cannot be written, unreadable checkpoints, --resume options that contradict the saved run) ends
with one line `herdrl: error: ...` on stderr and exit status 2, before any work and with no file
written. Ctrl-C ends with one line `herdrl: interrupted` and exit status 130; every file a
command writes is written atomically (herdrl.util.atomic), so an interrupted command leaves the
previous file or none, never part of one.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

from herdrl.policies.profiles import PROFILES
from herdrl.sim.config import HUMANS_AFTER_GOAL_CHOICES, EnvConfig, Scenario
from herdrl.sim.scenarios import _CAPACITY, PHASES, case_seed, generate_case
from herdrl.util.cores import available_cores
from herdrl.util.memory import keep_freed_memory

POLICIES = ("orca",)


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line instead of usage + message
        self.exit(2, f"herdrl: error: {message}\n")


def _integer(text: str, what: str, low: int, high: int | None = None) -> int:
    try:
        value = int(text)
    except ValueError:
        value = None
    if value is None or value < low or (high is not None and value > high):
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
    return value


def _positive(text: str) -> int:
    return _integer(text, "a positive integer", 1)


def _non_negative(text: str) -> int:
    return _integer(text, "an integer >= 0", 0)


TORCH_SEED_MAX = 2**63 - 1


def _integer_in(low: int, high: int):
    def parse(text: str) -> int:
        return _integer(text, f"an integer in {low}..{high}", low, high)
    return parse


def _torch_seed(text: str) -> int:
    return _integer(text, f"an integer in 0..{TORCH_SEED_MAX}", 0, TORCH_SEED_MAX)


SAFETY_SPACE_MAX = 10.0  # metres: the arena is 8 m across (and huge radii overflow float32)


def _safety_space(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and 0.0 <= value <= SAFETY_SPACE_MAX):
        raise argparse.ArgumentTypeError(
            f"expected a finite number >= 0 (metres, at most {SAFETY_SPACE_MAX:g}), got {text!r}")
    return value


def _poll_seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and 0.05 <= value <= 3600):
        raise argparse.ArgumentTypeError(f"expected seconds in 0.05..3600, got {text!r}")
    return value


def _scenario(text: str) -> Scenario:
    try:
        return Scenario.parse(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _arg_error(flag: str, message: str) -> ValueError:
    return ValueError(f"argument {flag}: {message}")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="python -m herdrl", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    cases = sub.add_parser("cases", help="print the start and goal of benchmark cases as JSON")
    cases.add_argument("--scenario", type=_scenario, required=True, help="e.g. 5H, 5H2O")
    cases.add_argument("--phase", choices=PHASES, default="test")
    cases.add_argument("--first", type=_non_negative, default=0)
    cases.add_argument("--count", type=_positive, default=1)

    imp = sub.add_parser("import-authors", help="convert the authors' released checkpoints")
    imp.add_argument("src", help="../shared/authors_release or a clone of the authors' repository")
    imp.add_argument("--out", default="data/checkpoints/authors")

    ev = sub.add_parser("evaluate", help="run a policy on the test cases and write results")
    who = ev.add_mutually_exclusive_group(required=True)
    who.add_argument("--policy", choices=POLICIES, help="a policy without weights")
    who.add_argument("--checkpoint", help="a herdrl checkpoint (.pt), e.g. from import-authors")
    ev.add_argument("--profile", choices=PROFILES, default=None,
                    help="observation profile (default: the checkpoint's)")
    ev.add_argument("--scenario", type=_scenario, default=None,
                    help="e.g. 5H, 5H2O (default: the checkpoint's)")
    ev.add_argument("--cases", type=_positive, default=1000, help="number of cases")
    ev.add_argument("--first", type=_non_negative, default=0, help="first case id")
    ev.add_argument("--phase", choices=("test", "val"), default="test")
    ev.add_argument("--backend", choices=("numba", "rvo2"), default="numba",
                    help="ORCA implementation for humans and other robots")
    ev.add_argument("--humans-after-goal", choices=HUMANS_AFTER_GOAL_CHOICES,
                    default=EnvConfig.humans_after_goal)
    ev.add_argument("--num-envs", type=_positive, default=64)
    ev.add_argument("--threads", type=_positive, default=None,
                    help="threads sharing out the compiled forward of LM-SARL, GAT-DRL, "
                         "LSTM-RL and ST2 (default: every core this process may use; the "
                         "results are the same whatever the count)")
    ev.add_argument("--safety-space", type=_safety_space, default=0.2,
                    help="orca policy: extra clearance the robot keeps (m)")
    ev.add_argument("--out", help="per-case CSV, e.g. results/orca.csv (the .json with config "
                                  "and summary is written beside it: results/orca.json)")
    ev.add_argument("--torch-seed", type=_torch_seed, default=0,
                    help="seeds torch (only ST2 under the authors' profile draws: its dropout)")
    ev.add_argument("--no-progress", action="store_true")

    tr = sub.add_parser(
        "train", help="train a value network with the paper's DQN schedule",
        description="Train a value network. With --resume the run in --out continues from its "
                    "last.pt with the settings it was started with: --seed, --episodes, "
                    "--num-envs, --profile, --humans-after-goal, --backward, --precision, "
                    "--val-every, --val-cases and --log-every may be left out "
                    "and, if given, must equal the saved values (a run cannot be extended: "
                    "train a longer one in another --out); --threads, --val-workers and "
                    "--checkpoint-every apply to the resumed process (they change no result "
                    "but the speed or the resume points). Without a last.pt (a run stopped "
                    "before its first checkpoint) --resume says so and starts from scratch.")
    tr.add_argument("--policy", required=True, help="method, e.g. her-drl, lm-sarl, st2")
    tr.add_argument("--scenario", type=_scenario, required=True, help="e.g. 5H, 5H2O")
    tr.add_argument("--seed", type=_non_negative, default=None, help="default 0")
    tr.add_argument("--episodes", type=_positive, default=None,
                    help="training episodes (default: 10000 single-robot, 15000 multi-robot)")
    tr.add_argument("--num-envs", type=_positive, default=None, help="default 16")
    tr.add_argument("--threads", type=_positive, default=None, help="torch threads (default 1)")
    tr.add_argument("--val-workers", type=int, choices=(0, 1), default=None,
                    help="1 (default): validate in a second process beside training (same "
                         "results); 0: in the training process")
    tr.add_argument("--backward", choices=("auto", "fused", "kernel", "compiled", "autograd"),
                    default=None,
                    help="learning step (herdrl/learn/updates.py): for HeR/HoR-DRL 'fused' (one "
                         "compiled call; what 'auto', the default, picks where torch exports "
                         "BLAS sgemm_) or 'kernel' (the same maths as torch ops, bitwise "
                         "equal); for LM-SARL / LSTM-RL / GAT-DRL / ST2 'compiled' (one compiled "
                         "call, what 'auto' picks there; ST2 under the authors' profile has "
                         "none); or torch autograd")
    tr.add_argument("--precision", choices=("float32", "bfloat16"), default=None,
                    help="matrix products of the learning step and of acting (default "
                         "float32); bfloat16 (float32 accumulation and master weights, MKL's "
                         "AMX kernel) exists for LM-SARL and ST2 only. Evaluation is always "
                         "float32")
    tr.add_argument("--profile", choices=PROFILES, default=None, help="default paper")
    tr.add_argument("--humans-after-goal", choices=HUMANS_AFTER_GOAL_CHOICES, default=None,
                    help=f"default {EnvConfig.humans_after_goal}")
    tr.add_argument("--checkpoint-every", type=_positive, default=None,
                    help="episodes between last.pt checkpoints (resume points; default 100)")
    tr.add_argument("--val-every", type=_positive, default=None,
                    help="episodes between validations (default 500; tiny runs use fewer)")
    tr.add_argument("--val-cases", type=_integer_in(1, 1000), default=None,
                    help="validation cases per validation (default 100)")
    tr.add_argument("--log-every", type=_positive, default=None,
                    help="episodes per train_log.csv row (default 100)")
    tr.add_argument("--out", default=None,
                    help="run folder (default data/runs/<scenario>/<policy>/seed<k>)")
    tr.add_argument("--resume", action="store_true",
                    help="continue the run in OUT from OUT/last.pt (see above), or from "
                         "OUT/portable.pt where there is no last.pt (see pack-run)")
    tr.add_argument("--no-progress", action="store_true")

    pk = sub.add_parser(
        "pack-run", help="a committable snapshot of an unfinished run (last.pt without its "
                         "replay buffer)",
        description="Write RUN's last.pt without its replay buffer (portable.pt: 7.2-9.0 MiB for "
                    "ST2 instead of ~165-240 MB) beside copies of its best.pt, config.json and "
                    "logs, to data/in_progress/<the run's path under data/runs> or --to. "
                    "`make campaign` copies it back into an empty run folder, and train "
                    "--resume continues from it: the buffer refills before updates resume, so "
                    "such a resume is not exact (herdrl/learn/snapshot.py).")
    pk.add_argument("run", help="the run folder, e.g. data/runs/5H2O/st2/seed0")
    pk.add_argument("--to", default=None, metavar="DIR",
                    help="the snapshot's folder (default data/in_progress/<scenario>/<method>/"
                         "seed<k> for a run in data/runs)")

    mr = sub.add_parser(
        "merge-results", help="add another checkout's cached evaluations to this one's",
        description="Copy the entries of another results cache (e.g. ../other/data/results/"
                    "cache, where a campaign ran in another checkout) that this one lacks, "
                    "and their index records; nothing is overwritten, and disagreeing "
                    "entries or checkpoint records stop it before any change "
                    "(herdrl/evaluation/cache_merge.py).")
    mr.add_argument("source", help="the other cache folder (it holds index.json)")
    mr.add_argument("--into", default=None, metavar="DIR",
                    help="the cache to merge into (default: this checkout's, "
                         "data/results/cache or HERDRL_CACHE_DIR)")
    mr.add_argument("--keep-existing", action="store_true",
                    help="on a conflict keep this cache's side and merge the rest")
    mr.add_argument("--dry-run", action="store_true", help="say what it would do")

    camp = sub.add_parser(
        "campaign", help="train and evaluate every run of a plan file (submitit jobs)",
        description="Train and evaluate the runs a plan file lists (herdrl/campaign.py; "
                    "campaign/plan.toml is the paper's campaign). Finished runs are skipped, "
                    "killed ones resume from last.pt, each finished run is evaluated into the "
                    "results cache. Jobs go through submitit: local processes (at most "
                    "--workers at a time) or a SLURM job array.")
    camp.add_argument("plan", help="the plan file (TOML), e.g. campaign/plan.toml")
    camp.add_argument("--workers", type=_positive, default=2,
                      help="jobs at a time (default 2: one per core here; SLURM: the array's "
                           "parallelism)")
    camp.add_argument("--cluster", choices=("auto", "local", "slurm", "debug"), default="auto",
                      help="submitit executor: auto (SLURM where srun exists, else local), "
                           "local processes, slurm, or debug (in this process, one by one)")
    camp.add_argument("--dry-run", action="store_true",
                      help="list the runs and where each stands; submit nothing (with "
                           "--cluster slurm: print the sbatch script too)")
    camp.add_argument("--no-eval", action="store_true", help="train only, evaluate nothing")
    camp.add_argument("--evaluate-only", action="store_true",
                      help="evaluate the finished runs that lack evaluations, here, one after "
                           "the other; train nothing")
    camp.add_argument("--table", default=None, metavar="FILE",
                      help="write a Markdown table of the runs (state, training wall time, best "
                           "validation) to FILE and exit; submits nothing")
    camp.add_argument("--readme", default=None, metavar="FILE",
                      help="with --table: also rewrite FILE's table of training wall times "
                           "(seeds as columns), between its '<!-- campaign-wall-times:begin -->' "
                           "and '<!-- campaign-wall-times:end -->' lines")
    camp.add_argument("--no-wait", action="store_true",
                      help="SLURM: submit the job array and return (run the campaign again to "
                           "watch the jobs still queued or running; they are not resubmitted)")
    camp.add_argument("--jobs-dir", default=None,
                      help="submitit's job folder: pickles and logs (default "
                           "results/campaign/<plan name>)")
    camp.add_argument("--poll", type=_poll_seconds, default=10.0,
                      help="seconds between progress checks (default 10)")
    camp.add_argument("--slurm-partition", default=None)
    camp.add_argument("--slurm-time", type=_positive, default=24 * 60,
                      help="minutes per job (default 1440); a job that runs out is requeued "
                           "and resumes from last.pt")
    camp.add_argument("--slurm-cpus", type=_positive, default=2,
                      help="CPUs per job (default 2: the trainer and its validation process)")
    camp.add_argument("--slurm-mem-gb", type=_positive, default=8, help="default 8")
    camp.add_argument("--slurm-setup", action="append", default=[], metavar="LINE",
                      help="a shell line run before each job, e.g. 'module load python'; "
                           "repeatable")
    camp.add_argument("--slurm-param", action="append", default=[], metavar="KEY=VALUE",
                      help="any other sbatch option, e.g. account=proj or qos=long; "
                           "repeatable")

    rec = sub.add_parser("record", help="record episodes as a rerun .rrd replay")
    rec.add_argument("--checkpoint", action="append", default=[],
                     help="a herdrl checkpoint; repeat to compare several on the same case")
    rec.add_argument("--policy", action="append", default=[],
                     help="a method name resolved through herdrl.policies.registry (ours, else the "
                          "authors' release), or 'orca'; repeatable")
    rec.add_argument("--scenario", type=_scenario, default=None,
                     help="e.g. 5H2O (default: the first checkpoint's)")
    rec.add_argument("--case", type=_non_negative, default=0)
    rec.add_argument("--phase", choices=("test", "val"), default="test")
    rec.add_argument("--profile", choices=PROFILES, default=None)
    rec.add_argument("--humans-after-goal", choices=HUMANS_AFTER_GOAL_CHOICES,
                     default=EnvConfig.humans_after_goal)
    rec.add_argument("--backend", choices=("numba", "rvo2"), default="numba")
    rec.add_argument("--out", required=True, help="the .rrd file to write")
    return parser


def _check_range(phase: str, first: int, count: int, first_flag: str = "--first",
                 count_flag: str = "--cases") -> None:
    """Cases first..first+count-1 exist in `phase` (test and val: 1000 cases each)."""
    capacity = _CAPACITY[phase]
    have = f"out of range: the {phase} phase has {capacity} cases (ids 0..{capacity - 1})"
    if first >= capacity:
        raise _arg_error(first_flag, f"{have}, got {first}")
    if first + count > capacity:
        raise _arg_error(count_flag, f"{have}; from {first_flag} {first} at most "
                                     f"{capacity - first} fit, got {count}")


_NAME_MAX = 255


def _path_problem(text: str, *, folder: bool = False) -> str | None:
    """Why herdrl cannot write the file (folder=True: fill the folder) `text`, or None.

    Checked before any work: the path is not a directory (a file) / not a file (a folder),
    its nearest existing ancestor is a folder, the names fit, and a probe file can be created
    (and is removed at once) in that folder, which catches permissions, read-only mounts and
    pseudo file systems such as /sys whatever os.access says to root."""
    if not text:
        return "expected a path, got ''"
    if "\0" in text:
        return "a path cannot contain a NUL character"
    path = Path(text)
    last = text.rstrip("/").rsplit("/", 1)[-1] if text.rstrip("/") else ""
    if not folder and (text.endswith("/") or last in ("", ".", "..")):
        return f"{text!r} names a folder; expected a file path"
    too_long = [n for n in path.parts if len(os.fsencode(n)) > _NAME_MAX]
    if too_long:
        return (f"file name too long ({len(os.fsencode(too_long[0]))} bytes, at most "
                f"{_NAME_MAX}): '{too_long[0][:24]}...'")
    existing = path
    try:
        if path.is_dir():
            if not folder:
                return f"{path} is a directory; expected a file path"
            start = path
        elif path.exists() or path.is_symlink():
            if folder:
                return f"{path} is a file, not a folder"
            start = path.parent
        else:
            start = path.parent if not folder else path
        existing = start
        while not existing.exists():
            if existing.is_symlink():
                return f"{existing} is a broken symbolic link"
            existing = existing.parent
        if not existing.is_dir():
            return f"{existing} is a file, not a folder"
        fd, probe = tempfile.mkstemp(prefix=".herdrl-write-check.", dir=existing)
        os.close(fd)
        os.unlink(probe)
    except OSError as err:
        return f"cannot write to {existing} ({err.strerror or err})"
    return None


def _check_out(text: str, flag: str = "--out", *, folder: bool = False) -> None:
    problem = _path_problem(text, folder=folder)
    if problem:
        raise _arg_error(flag, problem)


def _check_results_out(text: str) -> None:
    """evaluate --out: the per-case CSV, with the summary JSON beside it."""
    _check_out(text)
    path = Path(text)
    if path.suffix.lower() == ".json":
        raise _arg_error("--out", f"expected the per-case .csv path (the .json with config and "
                                  f"summary is written beside it), got {text}")
    summary = path.with_suffix(".json")
    if summary.is_dir():
        raise _arg_error("--out", f"{summary} (where the summary .json goes) is a directory")


def _placed(scenario: Scenario, phase: str, case: int, cfg: EnvConfig | None = None):
    """generate_case, a scenario that cannot be placed being an error of --scenario."""
    try:
        return generate_case(scenario, case_seed(phase, case), cfg)
    except ValueError as exc:
        raise _arg_error("--scenario", str(exc)) from None


def cmd_cases(args) -> int:
    _check_range(args.phase, args.first, args.count, "--first", "--count")
    out = []
    for c in range(args.first, args.first + args.count):
        layout, _ = _placed(args.scenario, args.phase, c)
        out.append({"case": c, "phase": args.phase, **layout.to_json()})
    json.dump({"scenario": str(args.scenario), "cases": out}, sys.stdout, indent=1)
    sys.stdout.write("\n")
    return 0


def _make_policy(args, cfg):
    """The policy to evaluate and the facts about it that go into the result file."""
    if args.policy == "orca":
        from herdrl.policies.orca_robot import OrcaRobotPolicy

        return (OrcaRobotPolicy(cfg, safety_space=args.safety_space, backend=args.backend),
                {"safety_space": args.safety_space})
    import torch

    from herdrl.policies.loader import CannotRun, load_policy

    torch.set_num_threads(1)  # fastest on the 2-core project machines
    keep_freed_memory()  # ST2's forward faulted its buffers in anew each call
    torch.manual_seed(args.torch_seed)
    try:  # --scenario None: the one it was trained on
        threads = args.threads or available_cores()
        loaded = load_policy(args.checkpoint, args.scenario, args.profile, threads=threads)
    except CannotRun:
        raise
    except (ValueError, FileNotFoundError) as exc:  # an unreadable file
        raise _arg_error("--checkpoint", str(exc)) from None
    args.scenario = loaded.scenario
    policy, meta = loaded.policy, loaded.meta
    return policy, {"checkpoint": str(args.checkpoint), "method": meta["method"],
                    "variant": meta["variant"], "profile": policy.spec.profile,
                    "checkpoint_source": meta.get("source"), "torch_seed": args.torch_seed,
                    "dropout_masks": loaded.dropout_masks, "trained_on": str(loaded.trained_on),
                    "forward_threads": threads,
                    "rebuilt_for": loaded.rebuilt_for}


def cmd_import_authors(args) -> int:
    from herdrl.policies.authors import import_authors

    _check_out(args.out, folder=True)
    for path in import_authors(args.src, args.out):
        print(path)
    return 0


def cmd_evaluate(args) -> int:
    from herdrl.evaluation.evaluate import format_summary, write_results
    from herdrl.sim.metrics import summarize
    from herdrl.sim.rollout import run_episodes

    _check_range(args.phase, args.first, args.cases)
    if args.policy == "orca" and args.scenario is None:
        raise _arg_error("--scenario", "required with --policy orca")
    if args.out is not None:
        _check_results_out(args.out)
    cfg = replace(EnvConfig(), humans_after_goal=args.humans_after_goal)
    policy, extra = _make_policy(args, cfg)
    _placed(args.scenario, args.phase, args.first, cfg)  # fail fast on placement
    case_ids = range(args.first, args.first + args.cases)
    records = run_episodes(policy, args.scenario, case_ids, phase=args.phase,
                           num_envs=args.num_envs, config=cfg, orca_backend=args.backend,
                           progress=not args.no_progress)
    if args.out:
        meta = {"policy": policy.name, "scenario": str(args.scenario), "phase": args.phase,
                "first_case": args.first, "cases": args.cases, "backend": args.backend,
                "humans_after_goal": args.humans_after_goal,
                **extra}
        summary = write_results(records, args.out, meta, cfg)
    else:
        summary = summarize(records, cfg)
    print(f"policy {policy.name}, scenario {args.scenario}, {args.phase} cases "
          f"{args.first}..{args.first + args.cases - 1}, backend {args.backend}, "
          f"humans after goal: {args.humans_after_goal}")
    print(format_summary(summary))
    return 0


def cmd_train(args) -> int:
    from herdrl.learn.train import train_cli

    if args.out is not None:
        _check_out(args.out, folder=True)
    return train_cli(args)


def cmd_campaign(args) -> int:
    from herdrl.campaign import campaign_cli

    if args.jobs_dir is not None:
        _check_out(args.jobs_dir, "--jobs-dir", folder=True)
    return campaign_cli(args)


def cmd_pack_run(args) -> int:
    from herdrl.learn.snapshot import pack_cli

    return pack_cli(args)


def cmd_merge_results(args) -> int:
    from herdrl.evaluation.cache_merge import merge_cli

    return merge_cli(args)


def cmd_record(args) -> int:
    from herdrl.repro.replays import record_cli

    _check_range(args.phase, args.case, 1, "--case", "--case")
    _check_out(args.out)
    return record_cli(args)


def main(argv=None) -> int:
    try:
        args = build_parser().parse_args(argv)
        from herdrl.util.provenance import git_revision

        git_revision()  # snapshot the code version before any long run
        handler = {"cases": cmd_cases, "evaluate": cmd_evaluate,
                   "import-authors": cmd_import_authors, "train": cmd_train,
                   "record": cmd_record, "campaign": cmd_campaign,
                   "pack-run": cmd_pack_run,
                   "merge-results": cmd_merge_results}[args.command]
        return handler(args)
    except (ValueError, FileNotFoundError) as exc:
        sys.stderr.write(f"herdrl: error: {_one_line(exc)}\n")
        return 2
    except KeyboardInterrupt as exc:  # Ctrl-C: atomic writes left no partial file
        sys.stderr.write("herdrl: interrupted" + (f" ({_one_line(exc)})" if str(exc) else "")
                         + "\n")
        return 130


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())
