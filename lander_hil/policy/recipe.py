"""Training recipes (`lander-hil train --recipe recipes/lander.yaml`): one file, from scratch (or a
shipped policy) to a policy file, resumable stage by stage.

A recipe names everything a run depends on: the algorithm, the seed, the number of env processes,
what the first stage starts from, the domain-randomisation ranges, the scenario weights, the
reward constants, the hyperparameters and, per stage, its step count and whatever it changes.
Each stage trains into ``OUT/NN-name`` (a `lander-hil train` run folder: run.json, checkpoints,
learning curve); a stage that reached its steps writes ``stage.json`` and is never redone; an
unfinished one is resumed from its latest.zip.  Stage k > 1 starts from stage k-1's latest
weights and reward normaliser - or, when stage k-1 has a ``select:`` block, from the checkpoint its
selection chose (policy/selection.py: its checkpoints and the policy it started from, flown on the
selection seeds and judged by a written rule; ``selection.json`` in its folder says why).  The last
stage's checkpoint (``export: best``, ``latest``, or ``selected`` when the last stage selects) is
exported to ``OUT/model.pt``, whose metadata carries the randomisation ranges and the selections.

Keys (see recipes/lander.yaml)::

    name, algo, seed, envs, init_from (null | a shipped policy by name: "ppo-s6", "shipped" | a .zip / .pt path), export (best | latest | selected)
    checkpoint_every, eval_every, eval_episodes, progress_every_s
    scenarios: {spl: 1, lmpl: 2, ...}    # draw weights (integers)
    randomisation: {...}                 # EnvConfig ranges (policy/env.py RANDOMISATION_KEYS)
    env: {...}                           # other EnvConfig settings (action_scale_m, policy_rate_hz,
                                         # action_filter_tau_s, observe_setpoint_offset, history_frames, observe_thrust,
                                         # pad_feedforward_gain_s2 / _window_s / _max_accel_mps2, physics_hz)
    reward: {...}                        # RewardParams overrides
    hyperparameters: {...}               # algorithm hyperparameter overrides
    selection: {...}                     # SelectionRule defaults (grid, seeds, trials, thresholds)
    stages: [{name, steps, freeze_actor?, start_from_actor?, scenarios?, randomisation?, env?, reward?,
              hyperparameters?, select?: {checkpoints: [steps, ...], ...}}, ...]

``start_from_actor: true`` starts a stage from the stage before's actor only, exported to a policy
file (``NN-name/start-actor.pt``), as ``init_from: ppo-s6`` starts the first: a new critic, the
stage's ``log_std_init`` and a new reward normaliser, where a stage otherwise goes on with all of
the stage before's weights (its critic, its action noise) and its reward statistics.
"""

from __future__ import annotations

import dataclasses
import json
import logging
from pathlib import Path
from typing import Any


from lander_hil.policy.env import RANDOMISATION_KEYS, EnvConfig
from lander_hil.policy.reward import RewardParams
from lander_hil.policy.selection import (FALLBACK_PREFIX, Candidate, SelectionError, SelectionRule, select_checkpoint,
                                         selection_rule)
from lander_hil.provenance import file_sha256

log = logging.getLogger("lander_hil.train")

_TOP_KEYS = {"name", "description", "algo", "seed", "envs", "init_from", "export", "checkpoint_every",
             "eval_every", "eval_episodes", "progress_every_s", "scenarios", "randomisation", "env", "reward",
             "hyperparameters", "selection", "stages"}
_STAGE_KEYS = {"name", "steps", "freeze_actor", "start_from_actor", "scenarios", "randomisation", "env", "reward",
               "hyperparameters", "select"}
_ENV_KEYS = {"action_scale_m", "policy_rate_hz", "action_filter_tau_s", "observe_setpoint_offset", "history_frames",
             "observe_thrust", "thrust_filter_tau_s",
             "pad_feedforward_gain_s2", "pad_feedforward_window_s", "pad_feedforward_max_accel_mps2", "physics_hz"}
#: File a finished stage leaves in its folder (a stage with it is not trained again).
STAGE_DONE = "stage.json"
#: The policy file a ``start_from_actor`` stage starts from (in its folder), and what it was made of.
ACTOR_START = "start-actor.pt"
ACTOR_START_SOURCE = "start-actor.json"


class RecipeError(ValueError):
    """A recipe that cannot be run (names the key)."""


class StageUnfinished(Exception):
    """A stage was stopped (Ctrl-C, kill) before its steps: rerun the command to resume it."""


@dataclasses.dataclass(frozen=True)
class Stage:
    name: str
    steps: int
    freeze_actor: bool
    env: EnvConfig
    hyper: dict[str, Any]
    #: How the stage picks the checkpoint the next stage starts from (None: its latest).
    select: SelectionRule | None = None
    #: Start from the stage before's actor only (a policy file): new critic, log_std_init, reward normaliser.
    start_from_actor: bool = False


@dataclasses.dataclass(frozen=True)
class Recipe:
    path: Path
    doc: dict[str, Any]
    stages: tuple[Stage, ...]


def _scenario_list(weights: Any, where: str) -> tuple[str, ...]:
    if not isinstance(weights, dict) or not weights:
        raise RecipeError(f"{where}: scenarios must be a mapping scenario -> integer weight")
    out: list[str] = []
    for name, w in weights.items():
        if isinstance(w, bool) or not isinstance(w, int) or w < 0:
            raise RecipeError(f"{where}: scenarios.{name}: weight must be a non-negative integer, got {w!r}")
        out += [str(name).lower()] * w
    return tuple(out)


def _mapping(doc: dict[str, Any], key: str, where: str) -> dict[str, Any]:
    v = doc.get(key) or {}
    if not isinstance(v, dict):
        raise RecipeError(f"{where}: {key} must be a mapping")
    return dict(v)


def init_from_path(init: object, where: str) -> Path | None:
    """The weights a recipe's init_from names (None: from scratch); checked when the recipe loads, so
    a misspelt starting policy is refused before hours of training are planned on it."""
    from lander_hil.policy.model_file import SHIPPED_POLICIES

    if init is None:
        return None
    if isinstance(init, str) and init in SHIPPED_POLICIES:
        return SHIPPED_POLICIES[init]
    if not isinstance(init, str) or not Path(init).is_file():
        raise RecipeError(f"{where}: init_from: {init!r} is neither a shipped policy "
                          f"({', '.join(SHIPPED_POLICIES)}) nor a checkpoint or policy file that exists "
                          "(null trains from scratch)")
    return Path(init)


def load_recipe(path: str | Path, *, seed: int | None = None) -> Recipe:
    """Read and validate a recipe (`seed` overrides its seed: the second-seed reproduction)."""
    from lander_hil.config.yaml_file import YamlFileError, load_yaml_file

    from lander_hil.shipped import resolve_user_or_shipped

    path = resolve_user_or_shipped("recipes", str(path)) or Path(path)  # a file, or a shipped recipe by name
    try:
        doc = load_yaml_file(path, "recipe")  # UTF-8, no YAML aliases, not empty
    except YamlFileError as exc:
        raise RecipeError(str(exc)) from None
    if not isinstance(doc, dict):
        raise RecipeError(f"{path}: a recipe must be a YAML mapping")
    unknown = sorted(set(doc) - _TOP_KEYS)
    if unknown:
        raise RecipeError(f"{path}: unknown key(s) {unknown}; known: {sorted(_TOP_KEYS)}")
    if seed is not None:
        doc["seed"] = seed
    init_from_path(doc.get("init_from"), str(path))
    stages_doc = doc.get("stages")
    if not isinstance(stages_doc, list) or not stages_doc:
        raise RecipeError(f"{path}: stages must be a non-empty list")
    base_rand = _mapping(doc, "randomisation", str(path))
    base_env = _mapping(doc, "env", str(path))
    for key, allowed, what in ((base_rand, set(RANDOMISATION_KEYS), "randomisation"), (base_env, _ENV_KEYS, "env")):
        bad = sorted(set(key) - allowed)
        if bad:
            raise RecipeError(f"{path}: {what}: unknown key(s) {bad}; known: {sorted(allowed)}")
    base_reward = _mapping(doc, "reward", str(path))
    base_hyper = _mapping(doc, "hyperparameters", str(path))
    base_scen = doc.get("scenarios", {"spl": 1, "lmpl": 1, "cmpl": 1, "ctl": 1})
    base_select = _mapping(doc, "selection", str(path))
    stages: list[Stage] = []
    names: set[str] = set()
    for i, st in enumerate(stages_doc):
        where = f"{path}: stages[{i}]"
        if not isinstance(st, dict):
            raise RecipeError(f"{where}: a stage must be a mapping")
        bad = sorted(set(st) - _STAGE_KEYS)
        if bad:
            raise RecipeError(f"{where}: unknown key(s) {bad}; known: {sorted(_STAGE_KEYS)}")
        name = str(st.get("name", "")).strip()
        if not name or "/" in name or name in names:
            raise RecipeError(f"{where}: name must be a unique non-empty word, got {name!r}")
        names.add(name)
        steps = st.get("steps")
        if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
            raise RecipeError(f"{where}: steps must be a positive integer, got {steps!r}")
        rand = {**base_rand, **_mapping(st, "randomisation", where)}
        bad = sorted(set(rand) - set(RANDOMISATION_KEYS))
        if bad:
            raise RecipeError(f"{where}: randomisation: unknown key(s) {bad}")
        env_doc = {**base_env, **_mapping(st, "env", where)}
        bad = sorted(set(env_doc) - _ENV_KEYS)
        if bad:
            raise RecipeError(f"{where}: env: unknown key(s) {bad}; known: {sorted(_ENV_KEYS)}")
        reward_doc = {**base_reward, **_mapping(st, "reward", where)}
        try:
            reward = RewardParams(**reward_doc)
            env = EnvConfig(**env_doc, **rand, reward=reward,
                            scenarios=_scenario_list(st.get("scenarios", base_scen), where))
        except (TypeError, ValueError) as exc:
            raise RecipeError(f"{where}: {exc}") from None
        select = None
        if st.get("select") is not None:
            try:
                select = selection_rule(base_select, _mapping(st, "select", where), where, steps)
            except SelectionError as exc:
                raise RecipeError(str(exc)) from None
            checkpoint_every = int(doc.get("checkpoint_every", 50_000))
            off = [n for n in select.checkpoints if n % checkpoint_every]
            if off:
                raise RecipeError(f"{where}: select.checkpoints {off} are not multiples of checkpoint_every "
                                  f"({checkpoint_every}): no checkpoint is saved there")
            selecting_before = [s.name for s in stages if s.select is not None]
            unknown = [n for n in select.fallback if n not in selecting_before]
            if unknown:
                raise RecipeError(f"{where}: select.fallback {unknown}: a fallback is an earlier stage with a "
                                  f"select: block ({', '.join(selecting_before) or 'there is none'})")
        start_from_actor = st.get("start_from_actor", False)
        if not isinstance(start_from_actor, bool):
            raise RecipeError(f"{where}: start_from_actor must be true or false, got {start_from_actor!r}")
        if start_from_actor and not stages:
            raise RecipeError(f"{where}: start_from_actor: the first stage starts from init_from (a policy file "
                              "already starts from its actor only)")
        stages.append(Stage(name=name, steps=steps, freeze_actor=bool(st.get("freeze_actor", False)), env=env,
                            hyper={**base_hyper, **_mapping(st, "hyperparameters", where)}, select=select,
                            start_from_actor=start_from_actor))
    export = doc.get("export", "best")
    if export not in ("best", "latest", "selected"):
        raise RecipeError(f"{path}: export must be 'best', 'latest' or 'selected', got {export!r}")
    if (export == "selected") != (stages[-1].select is not None):
        raise RecipeError(f"{path}: export: selected goes with a select: block on the last stage "
                          f"({stages[-1].name}), and such a block with export: selected")
    return Recipe(path=path, doc=doc, stages=tuple(stages))


def stage_folder(out: Path, index: int, stage: Stage) -> Path:
    return out / f"{index + 1:02d}-{stage.name}"


def run_recipe(recipe: Recipe, out: Path, *, command: str, envs: int | None = None) -> Path:
    """Train every unfinished stage in order, export the result to OUT/model.pt; return its path."""
    from lander_hil.policy.export import checkpoint_steps
    from lander_hil.policy.train import TrainConfig, train

    doc = recipe.doc
    out.mkdir(parents=True, exist_ok=True)
    (out / "recipe.yaml").write_text(recipe.path.read_text(encoding="utf-8"), encoding="utf-8")
    previous = init_from_path(doc.get("init_from"), str(recipe.path))
    normalizer: Path | None = None
    previous_run: Path | None = None     # the run.json the starting checkpoint belongs to
    previous_stage: Stage | None = None  # the stage it was trained in (its ranges go in the file)
    selection = None                     # the last selecting stage's choice
    # selecting stage -> what the next stage would start from: its choice, run.json, trained in, normaliser
    chosen_in: dict[str, tuple[Path | None, Path | None, Stage | None, Path | None]] = {}
    selections: list[str] = []          # "stage candidate" per stage that selects, for the file's notes
    workers = int(envs if envs is not None else doc.get("envs", 2))
    for i, stage in enumerate(recipe.stages):
        folder = stage_folder(out, i, stage)
        if stage.start_from_actor and previous is not None:
            previous = _actor_start(folder, previous, previous_run)
            normalizer = None
        if (folder / STAGE_DONE).exists():
            _check_started_from(folder, previous)
            log.info("stage %s: finished before, not redone", folder.name)
        else:
            resume = (folder / "latest.zip").exists()
            if resume:
                _check_started_from(folder, previous)
            cfg = TrainConfig(algo=str(doc.get("algo", "ppo")), steps=stage.steps,
                              envs=workers,
                              seed=int(doc.get("seed", 0)) + 100 * i, out=folder, resume=resume,
                              init_from=None if resume else previous, freeze_actor=stage.freeze_actor,
                              normalizer_from=None if resume else normalizer,
                              checkpoint_every=int(doc.get("checkpoint_every", 50_000)),
                              eval_every=int(doc.get("eval_every", 200_000)),
                              eval_episodes=int(doc.get("eval_episodes", 10)),
                              progress_every_s=float(doc.get("progress_every_s", 60.0)),
                              hyper=dict(stage.hyper), env=stage.env,
                              command=f"{command}  # stage {i + 1}/{len(recipe.stages)} {stage.name}")
            log.info("stage %d/%d %s: %s %d steps into %s", i + 1, len(recipe.stages), stage.name,
                     "resuming" if resume else "training", stage.steps, folder)
            train(cfg)
            done = checkpoint_steps(folder / "latest.zip")
            if done < stage.steps:
                raise StageUnfinished(f"stage {stage.name} stopped at {done}/{stage.steps} steps; "
                                        "run the same command again to resume it")
            (folder / STAGE_DONE).write_text(json.dumps({"stage": stage.name, "steps": done}, indent=2))
        if stage.select is None:
            previous, previous_run, previous_stage = folder / "latest.zip", folder / "run.json", stage
            normalizer = folder / "vecnormalize.pkl"
            continue
        # every candidate flies with this stage's pad feedforward, the starting policy too (it was
        # trained without it, or with another): the stage chooses among policies as it exports them
        feedforward = stage.env.pad_feedforward()
        fallbacks = [Candidate(FALLBACK_PREFIX + name, chosen_in[name][0], chosen_in[name][1])
                     for name in stage.select.fallback]
        try:
            selection = select_checkpoint(
                folder, stage.select, start=previous, start_run_file=previous_run, workers=workers,
                export=lambda ckpt, pt, run: _export(ckpt, pt, run, feedforward,
                                                     notes=f"selection candidate of {folder.name}"),
                flown_with={"pad_feedforward": feedforward.as_dict()} if feedforward is not None else None,
                fallbacks=fallbacks)
        except SelectionError as exc:
            raise RecipeError(str(exc)) from None
        selections.append(f"{stage.name} {selection.label}{'' if selection.passed else ' (none passed the rule)'}")
        if selection.label.startswith(FALLBACK_PREFIX):  # an earlier stage's choice: trained there
            previous, previous_run, previous_stage, normalizer = chosen_in[selection.label[len(FALLBACK_PREFIX):]]
        elif not selection.is_start:     # the starting policy kept: what the next stage starts from stays
            previous, previous_run, previous_stage = selection.checkpoint, folder / "run.json", stage
            normalizer = folder / "vecnormalize.pkl"   # the stage's last reward statistics (only kept at its end)
        chosen_in[stage.name] = (previous, previous_run, previous_stage, normalizer)
    last_stage = recipe.stages[-1]
    last = stage_folder(out, len(recipe.stages) - 1, last_stage)
    if last_stage.select is None:
        chosen = last / ("best.zip" if doc.get("export", "best") == "best" and (last / "best.zip").exists()
                         else "latest.zip")
        run_file, trained_in = last / "run.json", last_stage
    else:                                # the last selection's choice: what a next stage would start from
        assert previous is not None and selection is not None
        chosen, run_file, trained_in = previous, previous_run, previous_stage
    model = _export(chosen, out / "model.pt", run_file, last_stage.env.pad_feedforward(),
                    notes=recipe_notes(recipe, trained_in, "; ".join(selections)))
    log.info("exported %s -> %s", chosen, model)
    if selection is not None and last_stage.select is not None and not selection.passed:
        log.warning("no candidate of the last stage passed the selection rule (%s): %s is the least bad; see %s",
                    selection.reason, model, last / "selection.json")
    return model


def _export(checkpoint: Path, out: Path, run_file: Path | None, feedforward: Any, *, notes: str) -> Path:
    """A policy file of `checkpoint` (or of the recipe's starting policy file itself) with the pad
    feedforward of the stage that flies or exports it (`feedforward`: PadFeedforward or None)."""
    from lander_hil.policy.export import export_checkpoint
    from lander_hil.policy.model_file import load_policy, with_pad_feedforward

    if checkpoint.suffix == ".pt":       # the recipe's starting policy file itself, kept by every selection
        if load_policy(checkpoint).metadata.pad_feedforward == feedforward:
            out.write_bytes(checkpoint.read_bytes())
            return out
        return with_pad_feedforward(checkpoint, out, feedforward, note="pad feedforward of the recipe's stage")
    return export_checkpoint(checkpoint, out, run_file=run_file, notes=notes, pad_feedforward=feedforward)


def _actor_start(folder: Path, previous: Path, previous_run: Path | None) -> Path:
    """The policy file of `previous`'s actor a ``start_from_actor`` stage starts from: exported once
    into the stage's folder (so a resumed stage starts from the same file), and refused if the stage
    before has since chosen other weights."""
    if previous.suffix == ".pt":         # the recipe's starting policy file, kept by a selection: already one
        return previous
    start, source = folder / ACTOR_START, folder / ACTOR_START_SOURCE
    digest = file_sha256(previous)
    if start.exists() and source.exists():
        made_of = json.loads(source.read_text(encoding="utf-8"))
        if made_of.get("sha256") != digest:
            raise RecipeError(f"stage {folder.name} starts from the actor of {made_of.get('checkpoint')}, but the "
                              f"recipe now starts it from {previous} (the stage before chose another "
                              f"checkpoint); move {folder} away to train it again from there")
        return start
    folder.mkdir(parents=True, exist_ok=True)
    _export(previous, start, previous_run, None, notes=f"the actor stage {folder.name} starts from (start_from_actor)")
    source.write_text(json.dumps({"checkpoint": str(previous), "sha256": digest}, indent=2), encoding="utf-8")
    log.info("stage %s starts from the actor of %s only (%s): a new critic, action noise and reward normaliser",
             folder.name, previous, start)
    return start


def _check_started_from(folder: Path, previous: Path | None) -> None:
    """Refuse a stage folder that was started from other weights than the recipe now starts it from
    (a selection rule or candidate list that changed, a stage copied from another run): its
    checkpoints would not be what this recipe makes.  A copy of the same weights elsewhere is fine."""
    try:
        started = json.loads((folder / "run.json").read_text(encoding="utf-8")).get("init_from") or {}
    except (OSError, ValueError):
        return
    recorded = Path(started["checkpoint"]) if started.get("checkpoint") else None
    if previous is None or recorded is None or recorded.resolve() == previous.resolve():
        return
    if recorded.exists() and previous.exists() and recorded.read_bytes() == previous.read_bytes():
        return                            # a copied run folder: the same weights under another path
    if (not recorded.exists() and previous.exists() and started.get("sha256")
            and file_sha256(previous) == started["sha256"]):
        return                            # the starting file moved or was renamed: the same bytes
    raise RecipeError(f"stage {folder.name} was started from {recorded}, but the recipe now starts it from "
                      f"{previous} (the stage before chose another checkpoint); move {folder} away to train "
                      "it again from there")


def recipe_notes(recipe: Recipe, trained_in: Stage | None = None, selections: str = "") -> str:
    """What the exported file's training notes say of the recipe: its stages, which stage's
    randomisation the metadata records (the one the exported checkpoint was trained in: a stage may
    narrow or widen it), and what each selecting stage chose."""
    doc = recipe.doc
    stages = ", ".join(f"{s.name} {s.steps}" for s in recipe.stages)
    stage = trained_in or recipe.stages[-1]
    which = "the last stage's" if stage is recipe.stages[-1] else f"stage {stage.name}'s"
    notes = (f"recipe {recipe.path.name} ({doc.get('name', '')}), seed {doc.get('seed')}; stages: {stages}; "
             f"the randomisation recorded is {which} (the run folder's recipe.yaml has every stage's)")
    if selections:
        notes += f"; chosen on the selection seeds (selection.json per stage): {selections}"
    return notes

