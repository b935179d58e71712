"""The ``cerg-gym`` command line: ``report``, ``train``, ``evaluate``, ``bench``, ``fuzz``, ``attack``, ``mismatch``,
``sweep``, ``benchmark``."""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from typing import NamedTuple

from cerg_gym.errors import ConfigError, InputError
from cerg_gym.training.distributed import add_ray_arguments
from cerg_gym.wrapper import FILTERS


class SharedCommand(NamedTuple):
    """A command whose module owns its options (``add_arguments``) and their use (``run_from_arguments``), so
    that ``cerg-gym NAME`` and ``python -m MODULE`` parse the same options."""

    module: str  # dotted name, imported only when the parser is built
    help: str


SHARED_COMMANDS = {
    "bench": SharedCommand("cerg_gym.training.timing.bench", "governor tick and env throughput figures, side by side"),
    "fuzz": SharedCommand("cerg_gym.training.campaigns.fuzz", "adversarial policies against the CERG on every task"),
    "attack": SharedCommand("cerg_gym.training.campaigns.attack",
                            "an optimizing adversary (CMA-ES over reference programs) against the CERG"),
    "mismatch": SharedCommand("cerg_gym.training.campaigns.mismatch",
                              "guarantees under a plant that differs from the model"),
    "sweep": SharedCommand("cerg_gym.training.learning.sweep",
                           "a grid of training runs (tasks x methods x seeds) on Ray, resumable"),
    "benchmark": SharedCommand("cerg_gym.training.learning.benchmark",
                               "a sweep's table (IQM and bootstrap intervals over seeds), JSON and figures"),
}


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="cerg-gym", description="Safe contact for robot arms: the CERG filter.")
    commands = parser.add_subparsers(dest="command", required=True)

    report = commands.add_parser("report", help="run the paper's experiments and write the safety report")
    report.add_argument("--quick", action="store_true", help="one episode per run and start (about 2 minutes)")
    report.add_argument("--out", default="reports", help="output directory (default: reports)")
    report.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                        help="processes running the report's episodes (default: this machine's CPUs; the same results)")
    add_ray_arguments(report)

    train = commands.add_parser("train", help="train a PPO or SAC agent on a (filtered) task")
    train.add_argument("--env", required=True, help="a registered id, e.g. cerg_gym/PandaWallSlide-v0")
    train.add_argument("--filter", choices=FILTERS, default="cerg")
    train.add_argument("--algo", choices=("ppo", "sac"), default="ppo")
    train.add_argument("--steps", type=int, default=20_000, help="total environment steps")
    train.add_argument("--seed", type=int, default=0)
    train.add_argument("--n-envs", type=int, default=1)
    train.add_argument("--vec", choices=("dummy", "subproc"), default="dummy", help="SB3 vector env kind")
    train.add_argument("--out", default="runs", help="root of the run directories")
    train.add_argument("--checkpoint-every", type=int, default=5_000, help="steps between checkpoints")
    train.add_argument("--resume", action="store_true", help="continue from the run's latest checkpoint")
    train.add_argument("--E-max", dest="E_max", type=float, default=None, help="contact energy limit [J]")
    train.add_argument("--no-progress", action="store_true", help="no progress bar")
    train.add_argument("--cost-budget", type=float, default=None,
                       help="a cost-constrained baseline: learn the reward's cost multiplier against this expected "
                            "episode cost (PPO-Lagrangian with --algo ppo; use --filter none)")
    train.add_argument("--cost-penalty", type=float, default=None,
                       help="a fixed cost multiplier: reward - penalty * cost (use --filter none)")
    train.add_argument("--torch-threads", type=int, default=None,
                       help="torch's intra-op threads (default 1: SB3's small networks run fastest on one)")

    evaluate = commands.add_parser("evaluate", help="evaluate a scripted policy or a trained model")
    evaluate.add_argument("--env", default=None, help="a registered id (a model's run directory names it too)")
    evaluate.add_argument("--filter", choices=FILTERS, default=None, help="default: cerg, or the model's")
    evaluate.add_argument("--controller", default=None, help="controller of the task, e.g. cartesian_impedance")
    evaluate.add_argument("--policy", choices=("scripted", "model"), default=None)
    evaluate.add_argument("--model", default=None, help="an SB3 .zip (implies --policy model)")
    evaluate.add_argument("--episodes", type=int, default=3)
    evaluate.add_argument("--seed", type=int, default=0)
    evaluate.add_argument("--start", choices=("nominal", "distant"), default="nominal")
    evaluate.add_argument("--E-max", dest="E_max", type=float, default=None)
    evaluate.add_argument("--out", default=None, help="write the metrics as JSON here")
    evaluate.add_argument("--video", default=None, help="write the first episode as an mp4 here (the video extra)")
    for name, command in SHARED_COMMANDS.items():
        importlib.import_module(command.module).add_arguments(commands.add_parser(name, help=command.help))
    return parser


def _model_run_config(model: str) -> dict:
    """The run's summary.json next to a model, if there is one (it names env and filter)."""
    import json
    from pathlib import Path

    for folder in (Path(model).parent, Path(model).parent.parent):
        summary = folder / "summary.json"
        if summary.exists():
            return json.loads(summary.read_text())
    return {}


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    from cerg_gym import rendering

    if rendering.BACKEND_NOTE:
        print(f"cerg-gym: {rendering.BACKEND_NOTE}", file=sys.stderr)
    try:
        return _run(args)
    except (ConfigError, InputError) as error:  # a bad option value: say which, without a traceback
        print(f"cerg-gym {args.command}: {error}", file=sys.stderr)
        return 2


def _run(args) -> int:
    if args.command == "report":
        from cerg_gym.training.report.write import write_report

        write_report(args.out, quick=args.quick, use_ray=args.ray, ray_address=args.address, workers=args.workers)
    elif args.command == "train":
        from cerg_gym.training.learning.train import train

        train(args.env, filter=args.filter, algo=args.algo, steps=args.steps, seed=args.seed, n_envs=args.n_envs,
              vec=args.vec, out=args.out, checkpoint_every=args.checkpoint_every, resume=args.resume,
              progress_bar=not args.no_progress, E_max=args.E_max, torch_threads=args.torch_threads,
              cost_budget=args.cost_budget, cost_penalty=args.cost_penalty)
    elif args.command == "evaluate":
        from cerg_gym.training.learning.evaluate import evaluate, print_summary, write_json

        policy = args.policy or ("model" if args.model else "scripted")
        run = _model_run_config(args.model) if args.model else {}
        env_id = args.env or run.get("env_id")
        if env_id is None:
            print("evaluate needs --env (or a --model inside a run directory)", file=sys.stderr)
            return 2
        env_kwargs = {"controller": args.controller} if args.controller else {}
        result = evaluate(env_id, filter=args.filter or run.get("filter", "cerg"), policy=policy, model=args.model,
                          episodes=args.episodes, seed=args.seed, start=args.start, E_max=args.E_max,
                          env_kwargs=env_kwargs, video=args.video)
        print_summary(result)
        if args.video:
            print(f"wrote {args.video}")
        if args.out:
            print(f"wrote {write_json(result, args.out).resolve()}")
    else:
        return importlib.import_module(SHARED_COMMANDS[args.command].module).run_from_arguments(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
