"""`lander-hil train --algo td3|sac|ppo`: train the landing policy in the simulator (resumable)."""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path

from lander_hil.cli import UserError

HELP = "train the landing policy with stable-baselines3 (td3 with the paper's settings, sac, ppo)"


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--recipe", type=Path, default=None,
                        help="run a training recipe (recipes/lander.yaml): every stage, resumable, exported to "
                             "OUT/model.pt; --out (default runs/<recipe name>), --seed and --envs override it")
    parser.add_argument("--algo", choices=("td3", "sac", "ppo"), default="ppo",
                        help="td3: the paper's settings (update-bound: 20-80 steps/s on 2 cores); ppo: the default (300-650 steps/s with 4 envs)")
    parser.add_argument("--steps", type=int, default=10_000_000, help="total env steps of the run")
    parser.add_argument("--envs", type=int, default=None,
                        help="parallel env processes (default: 1 for td3 = the paper's one gradient step per "
                             "env step, 4 for sac and ppo)")
    parser.add_argument("--seed", type=int, default=None, help="random seed (default 0, or the recipe's)")
    parser.add_argument("--out", type=Path, default=None, help="run folder (default runs/<algo>)")
    parser.add_argument("--resume", action="store_true", help="continue the run in --out from latest.zip")
    parser.add_argument("--init-from", type=Path, default=None,
                        help="start this new run from a checkpoint's weights (fine-tuning, e.g. a new reward)")
    parser.add_argument("--checkpoint-every", type=int, default=200_000, help="steps between checkpoints")
    parser.add_argument("--eval-every", type=int, default=250_000, help="steps between evaluations")
    parser.add_argument("--eval-episodes", type=int, default=50, help="evaluation episodes per scenario")
    parser.add_argument("--progress-every", type=float, default=30.0, help="seconds between progress lines")
    parser.add_argument("--scenarios", default="spl,lmpl,cmpl,ctl", help="scenarios to train on, drawn uniformly per episode; repeat one to draw it more often (lmpl,lmpl,spl,cmpl,ctl)")
    parser.add_argument("--action-scale-m", type=float, default=None, help="action scale (m), default 0.5")
    parser.add_argument("--policy-rate-hz", type=float, default=None, help="policy rate (Hz), default 25")
    parser.add_argument("--no-randomise", action="store_true", help="no domain randomisation")
    from lander_hil.config.drone import DRONE_ARG_HELP

    parser.add_argument("--drone", metavar="NAME|FILE", default=None,
                        help=DRONE_ARG_HELP + "; the mass/thrust randomisation is centred on it")
    parser.add_argument("--reward", default="{}",
                        help='JSON overrides of the reward constants (policy/reward.py RewardParams), '
                             'e.g. \'{"landing_precision_scale_m": 0.02}\'')
    parser.add_argument("--hyper", default="{}",
                        help='JSON overrides of the algorithm\'s hyperparameters, e.g. \'{"learning_rate": 1e-4}\'')


def _run_recipe(args: argparse.Namespace) -> int:
    from lander_hil.policy.model_file import PolicyFileError
    from lander_hil.policy.recipe import RecipeError, StageUnfinished, load_recipe, run_recipe

    fresh = argparse.ArgumentParser()
    configure(fresh)
    defaults = vars(fresh.parse_args([]))           # the parser's own defaults: one source of truth
    free = {"recipe", "out", "seed", "envs", "func", "command"}
    clash = [k for k, v in defaults.items() if k not in free and getattr(args, k, v) != v]
    if clash:
        raise UserError(f"--recipe sets everything a run depends on; edit the recipe instead of passing "
                        f"{', '.join('--' + k.replace('_', '-') for k in clash)} (only --out, --seed and --envs "
                        "go with it; run the same command again to resume)")
    try:
        recipe = load_recipe(args.recipe, seed=args.seed)
        out = args.out or Path("runs") / str(recipe.doc.get("name") or args.recipe.stem)
        model = run_recipe(recipe, out, envs=args.envs,
                           command="lander-hil " + " ".join(shlex.quote(a) for a in sys.argv[1:]))
    except StageUnfinished as exc:
        print(str(exc), file=sys.stderr)
        return 130
    except (RecipeError, ValueError, FileExistsError, FileNotFoundError, PolicyFileError) as exc:
        raise UserError(str(exc)) from None
    print(f"policy file: {model}\nevaluate it with: lander-hil eval --controller policy --policy {model}")
    return 0


def run(args: argparse.Namespace) -> int:
    if args.recipe is not None:
        return _run_recipe(args)
    if args.seed is None:
        args.seed = 0
    from lander_hil.policy.env import EnvConfig
    from lander_hil.policy.model_file import PolicyFileError
    from lander_hil.policy.train import TrainConfig, train

    try:
        hyper = json.loads(args.hyper)
        if not isinstance(hyper, dict):
            raise ValueError("--hyper must be a JSON object")
    except ValueError as exc:
        raise UserError(f"--hyper: {exc}") from None
    import dataclasses

    from lander_hil.policy.reward import RewardParams

    try:
        reward_over = json.loads(args.reward)
        if not isinstance(reward_over, dict):
            raise ValueError("--reward must be a JSON object")
        known = {f.name for f in dataclasses.fields(RewardParams)}
        unknown = sorted(set(reward_over) - known)
        if unknown:
            raise ValueError(f"unknown reward constant(s) {unknown}; known: {sorted(known)}")
        reward = RewardParams(**reward_over)
    except (ValueError, TypeError) as exc:
        raise UserError(f"--reward: {exc}") from None
    env_kwargs: dict = {"reward": reward, "scenarios": tuple(s.strip().lower() for s in args.scenarios.split(",") if s.strip()),
                  "randomise": not args.no_randomise}
    if args.action_scale_m is not None:
        env_kwargs["action_scale_m"] = args.action_scale_m
    if args.policy_rate_hz is not None:
        env_kwargs["policy_rate_hz"] = args.policy_rate_hz
    if args.drone is not None:
        from lander_hil.config.drone import DroneConfigError, drone_reference

        try:
            env_kwargs["drone"] = drone_reference(args.drone)
        except DroneConfigError as exc:
            raise UserError(f"--drone: {exc}") from None
    try:
        env = EnvConfig(**env_kwargs)
        cfg = TrainConfig(algo=args.algo, steps=args.steps,
                          envs=args.envs if args.envs is not None else (1 if args.algo == "td3" else 4), seed=args.seed,
                          out=args.out or Path("runs") / args.algo, resume=args.resume, init_from=args.init_from,
                          checkpoint_every=args.checkpoint_every, eval_every=args.eval_every,
                          eval_episodes=args.eval_episodes, progress_every_s=args.progress_every,
                          hyper=hyper, env=env, command="lander-hil " + " ".join(shlex.quote(a) for a in sys.argv[1:]))
        path = train(cfg)
    except (ValueError, FileExistsError, FileNotFoundError, PolicyFileError) as exc:
        raise UserError(str(exc)) from None
    from lander_hil.policy.export import checkpoint_steps

    done = checkpoint_steps(path)
    if done < cfg.steps:   # stopped by Ctrl-C / kill: a script or scheduler must not read it as finished
        print(f"interrupted at {done}/{cfg.steps} steps; checkpoint: {path}\n"
              "continue with the same command and --resume", file=sys.stderr)
        return 130
    print(f"checkpoint: {path}\nexport it with: lander-hil export {path} model.pt")
    return 0
