"""Command line: `python -m herdrl {cases,import-authors,evaluate,train,record} ...`.

Bad input (scenario strings, case ranges, impossible placements) ends with one line
`herdrl: error: ...` on stderr and exit status 2.
"""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace

from herdrl.config import HUMANS_AFTER_GOAL_CHOICES, EnvConfig, Scenario
from herdrl.scenarios import PHASES, case_seed, generate_case

PROFILES = ("authors", "paper")

POLICIES = ("orca",)


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line instead of usage + message
        self.exit(2, f"herdrl: error: {message}\n")


def _positive(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def _non_negative(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return value


def _scenario(text: str) -> Scenario:
    try:
        return Scenario.parse(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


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
    ev.add_argument("--safety-space", type=float, default=0.2,
                    help="orca policy: extra clearance the robot keeps (m)")
    ev.add_argument("--out", help="per-case CSV (a .json with config and summary is written "
                                  "beside it)")
    ev.add_argument("--torch-seed", type=int, default=0,
                    help="seeds torch (only ST2 under the authors' profile draws: its dropout)")
    ev.add_argument("--no-progress", action="store_true")

    tr = sub.add_parser("train", help="train a value network with the paper's DQN schedule")
    tr.add_argument("--policy", required=True, help="method, e.g. her-drl, lm-sarl, st2")
    tr.add_argument("--scenario", type=_scenario, required=True, help="e.g. 5H, 5H2O")
    tr.add_argument("--seed", type=_non_negative, default=0)
    tr.add_argument("--episodes", type=_positive, default=None,
                    help="training episodes (default: 10000 single-robot, 15000 multi-robot)")
    tr.add_argument("--num-envs", type=_positive, default=16)
    tr.add_argument("--threads", type=_positive, default=1, help="torch threads")
    tr.add_argument("--val-workers", type=int, choices=(0, 1), default=1,
                    help="1: validate in a second process beside training (same results); "
                         "0: in the training process")
    tr.add_argument("--backward", choices=("auto", "fused", "kernel", "autograd"),
                    default="auto",
                    help="learning step (herdrl/updates.py): for HeR/HoR-DRL 'fused' (one "
                         "compiled call; what 'auto' picks where torch exports BLAS sgemm_) or "
                         "'kernel' (the same maths as torch ops, bitwise equal); or torch "
                         "autograd")
    tr.add_argument("--profile", choices=PROFILES, default="paper")
    tr.add_argument("--humans-after-goal", choices=HUMANS_AFTER_GOAL_CHOICES,
                    default=EnvConfig.humans_after_goal)
    tr.add_argument("--checkpoint-every", type=_positive, default=100,
                    help="episodes between last.pt checkpoints (resume points)")
    tr.add_argument("--out", default=None,
                    help="run folder (default data/runs/<scenario>/<policy>/seed<k>)")
    tr.add_argument("--resume", action="store_true", help="continue from OUT/last.pt")
    tr.add_argument("--no-progress", action="store_true")

    rec = sub.add_parser("record", help="record episodes as a rerun .rrd replay")
    rec.add_argument("--checkpoint", action="append", default=[],
                     help="a herdrl checkpoint; repeat to compare several on the same case")
    rec.add_argument("--policy", action="append", default=[],
                     help="a method name resolved through herdrl.registry (ours, else the "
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


def _check_range(phase: str, first: int, count: int) -> None:
    case_seed(phase, first)
    case_seed(phase, first + count - 1)


def cmd_cases(args) -> int:
    _check_range(args.phase, args.first, args.count)
    out = []
    for c in range(args.first, args.first + args.count):
        layout, _ = generate_case(args.scenario, case_seed(args.phase, c))
        out.append({"case": c, "phase": args.phase, **layout.to_json()})
    json.dump({"scenario": str(args.scenario), "cases": out}, sys.stdout, indent=1)
    sys.stdout.write("\n")
    return 0


def _make_policy(args, cfg):
    """The policy to evaluate and the facts about it that go into the result file."""
    if args.policy == "orca":
        from herdrl.orca_robot import OrcaRobotPolicy

        if args.scenario is None:
            raise ValueError("--policy orca needs --scenario")
        return (OrcaRobotPolicy(cfg, safety_space=args.safety_space, backend=args.backend),
                {"safety_space": args.safety_space})
    import torch

    from herdrl.agent import policy_from_checkpoint

    torch.set_num_threads(1)  # fastest on the 2-core project machines
    torch.manual_seed(args.torch_seed)
    policy, meta = policy_from_checkpoint(args.checkpoint, args.profile)
    trained = Scenario(meta["humans"], meta["other_robots"])
    args.scenario = args.scenario or trained
    if meta["method"] in ("her-drl", "her-drl-nocate", "hor-drl", "hor-drl-nocate") and \
            meta["variant"] == "multi" and args.scenario != trained:
        raise ValueError(f"{meta['method']} splits its input rows by position into "
                         f"{trained.humans} humans and {trained.other_robots} other robots; "
                         f"it cannot run scenario '{args.scenario}'")
    if (meta["variant"] == "multi") != args.scenario.multi_robot:
        raise ValueError(f"checkpoint {args.checkpoint} is a {meta['variant']}-robot model; "
                         f"scenario '{args.scenario}' is not")
    return policy, {"checkpoint": str(args.checkpoint), "method": meta["method"],
                    "variant": meta["variant"], "profile": policy.spec.profile,
                    "checkpoint_source": meta.get("source"), "torch_seed": args.torch_seed}


def cmd_import_authors(args) -> int:
    from herdrl.authors import import_authors

    for path in import_authors(args.src, args.out):
        print(path)
    return 0


def cmd_evaluate(args) -> int:
    from herdrl.evaluate import format_summary, run_episodes, summarize, write_results

    _check_range(args.phase, args.first, args.cases)
    cfg = replace(EnvConfig(), humans_after_goal=args.humans_after_goal)
    policy, extra = _make_policy(args, cfg)
    generate_case(args.scenario, case_seed(args.phase, args.first), cfg)  # fail fast on placement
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
    from herdrl.train import train_cli

    return train_cli(args)


def cmd_record(args) -> int:
    from herdrl.record import record_cli

    return record_cli(args)


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    from herdrl.evaluate import git_revision

    git_revision()  # snapshot the code version before any long run
    handler = {"cases": cmd_cases, "evaluate": cmd_evaluate,
               "import-authors": cmd_import_authors, "train": cmd_train,
               "record": cmd_record}[args.command]
    try:
        return handler(args)
    except (ValueError, FileNotFoundError) as exc:
        sys.stderr.write(f"herdrl: error: {exc}\n")
        return 2
