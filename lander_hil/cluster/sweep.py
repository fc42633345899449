"""Training sweeps: one `lander-hil train` run per trial, scheduled as Ray tasks (`lander-hil sweep`).

A sweep file (YAML, `sweeps/example.yaml`) fixes the settings every trial shares (`base`) and
varies some of them: `grid` (every combination of the listed values) and/or `trials` (explicit
sets of overrides).  A setting is named as in `lander-hil train`:

* ``steps``, ``envs``, ``seed``, ``checkpoint_every``, ``eval_every``, ``eval_episodes``;
* ``hyper.NAME``: the algorithm's hyperparameters (`policy.train.default_hyperparameters`);
* ``reward.NAME``: the reward constants (`policy.reward.RewardParams`);
* ``env.NAME``: the env's scenarios and domain-randomisation ranges (`policy.env.EnvConfig`).

Each trial is a Ray task that calls `policy.train.train` with the trial's `TrainConfig` and writes
the usual run folder (run.json, latest.zip, checkpoints/, best.zip, learning_curve.csv) under
``OUT/trials/tNNN``; it ends with an evaluation by the same gate as `train` (`gate_score`:
success first, then precision, over `evaluate`'s episodes), and the sweep ranks the trials by
their best evaluation.  Ray reserves `cpus_per_trial` CPUs per trial (default: its `envs`).

Resuming: OUT/sweep.json records the expanded trials.  Run the same command again and finished
trials (OUT/trials/tNNN/trial.json) are kept, a trial with a checkpoint continues from its
latest.zip (`train --resume`), and the rest start.  A trial lost with its node is retried by Ray
and resumes the same way.  The trials write OUT directly, so on a cluster of several machines OUT
must be on storage every node mounts (each trial checks it sees the driver's sweep.json).
"""

from __future__ import annotations

import csv
import itertools
import json
import logging
import math
import os
import re
import shutil
import socket
import time
import uuid
import zipfile
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Callable


#: Plain training settings a sweep may set or vary (as `lander-hil train` flags), all integers.
TRAIN_KEYS = ("steps", "envs", "seed", "checkpoint_every", "eval_every", "eval_episodes")
#: Sections of dotted settings (hyper.learning_rate, reward.landed_bonus, env.mass_spread).
SECTIONS = ("hyper", "reward", "env")
TOP_KEYS = ("name", "algo", "base", "grid", "trials", "cpus_per_trial")
#: Ray retries a trial lost with its worker or node this many times (it resumes from latest.zip).
TRIAL_RETRIES = 2
#: Longest one wait for finished trials blocks (s): Ctrl-C is only seen between two waits.
WAIT_S = 0.25
#: After Ctrl-C, how long (s) the trials get to save a checkpoint before the command exits.
CANCEL_GRACE_S = 60.0
_NUMBER = re.compile(r"^[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$")


class SweepError(ValueError):
    """A sweep file or sweep folder that cannot be run; the message names the file and the key."""


@dataclass(frozen=True)
class Trial:
    """One run of the sweep: its id (folder name), what it varies, and all its settings."""

    id: str
    overrides: dict[str, Any]
    settings: dict[str, Any]


@dataclass(frozen=True)
class Sweep:
    """A validated sweep file."""

    source: str
    name: str
    algo: str
    trials: tuple[Trial, ...]
    cpus_per_trial: int | None

    def cpus_for(self, trial: Trial) -> int:
        return int(self.cpus_per_trial or trial.settings.get("envs", _default_envs(self.algo)))


def _default_envs(algo: str) -> int:
    return 1 if algo == "td3" else 4       # as `lander-hil train`


# ---------------------------------------------------------------------- the sweep file
def load_sweep(path: str | Path) -> Sweep:
    """Read and validate a sweep file; SweepError names the file, the key and what is allowed."""
    from lander_hil.config.yaml_file import YamlFileError, load_yaml_file

    from lander_hil.shipped import resolve_user_or_shipped

    path = resolve_user_or_shipped("sweeps", str(path)) or Path(path)  # a file, or a shipped sweep by name
    src = str(path)
    try:
        doc = load_yaml_file(path, "sweep file")  # UTF-8, no aliases, not empty
    except YamlFileError as exc:
        raise SweepError(str(exc)) from None
    return parse_sweep(doc, src)


def parse_sweep(doc: Any, source: str = "<sweep>") -> Sweep:
    """Validate a loaded sweep document and expand it into trials (each one's TrainConfig checked)."""
    if not isinstance(doc, dict):
        raise SweepError(f"{source}: a sweep file must be a YAML mapping with keys {', '.join(TOP_KEYS)}")
    unknown = [k for k in doc if k not in TOP_KEYS]
    if unknown:
        raise SweepError(f"{source}: {unknown[0]}: unknown key; allowed keys here: {', '.join(TOP_KEYS)}")
    from lander_hil.policy.train import ALGORITHMS

    algo = doc.get("algo", "ppo")
    if algo not in ALGORITHMS:
        raise SweepError(f"{source}: algo: {algo!r} is not allowed; allowed values: {', '.join(ALGORITHMS)}")
    name = str(doc.get("name") or Path(source).stem)
    cpus = doc.get("cpus_per_trial")
    if cpus is not None and (not isinstance(cpus, int) or isinstance(cpus, bool) or cpus < 1):
        raise SweepError(f"{source}: cpus_per_trial: must be a whole number of CPUs >= 1 (got {cpus!r})")
    base = _flatten(_mapping(doc.get("base"), f"{source}: base"), f"{source}: base")
    envs = base.get("envs", _default_envs(algo))
    for key in base:
        _check_key(key, algo, envs, f"{source}: base")
    grid = _mapping(doc.get("grid"), f"{source}: grid")
    grid = _flatten(grid, f"{source}: grid")
    for key, values in grid.items():
        _check_key(key, algo, envs, f"{source}: grid")
        if not isinstance(values, list) or not values:
            raise SweepError(f"{source}: grid.{key}: must be a non-empty list of values to try (got {values!r})")
    explicit = doc.get("trials") or []
    if not isinstance(explicit, list):
        raise SweepError(f"{source}: trials: must be a list of mappings of settings (got {type(explicit).__name__})")
    variations: list[dict[str, Any]] = []
    if grid:
        keys = list(grid)
        variations += [dict(zip(keys, combo)) for combo in itertools.product(*(grid[k] for k in keys))]
    for i, entry in enumerate(explicit):
        where = f"{source}: trials[{i}]"
        over = _flatten(_mapping(entry, where), where)
        for key in over:
            _check_key(key, algo, envs, where)
        variations.append(over)
    if not variations:
        variations = [{}]                      # no grid, no trials: one run of the base settings
    trials = []
    for i, over in enumerate(variations):
        trial = Trial(f"t{i:03d}", over, {**base, **over})
        try:
            trial_config(trial, algo, Path("unused"))
        except (ValueError, TypeError) as exc:
            raise SweepError(f"{source}: trial {trial.id} ({describe(over) or 'base'}): {exc}") from None
        trials.append(trial)
    return Sweep(source, name, algo, tuple(trials), cpus)


def _mapping(value: Any, where: str) -> dict[str, Any]:
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise SweepError(f"{where}: must be a mapping of settings (got {type(value).__name__})")
    return value


def _flatten(mapping: dict[str, Any], where: str) -> dict[str, Any]:
    """`hyper: {learning_rate: x}` and `hyper.learning_rate: x` alike -> {'hyper.learning_rate': x}."""
    out: dict[str, Any] = {}
    for key, value in mapping.items():
        key = str(key)
        if key in SECTIONS and isinstance(value, dict):
            for sub, v in value.items():
                out[f"{key}.{sub}"] = _number(v)
        else:
            out[key] = _number(value) if not isinstance(value, list) else [_number(v) for v in value]
    return out


def _number(value: Any) -> Any:
    """YAML 1.1 reads 3e-4 as text: numbers written that way are numbers here."""
    if isinstance(value, str) and _NUMBER.match(value.strip()):
        return float(value)
    return value


def _check_key(key: str, algo: str, envs: int, where: str) -> None:
    from lander_hil.policy.env import EnvConfig
    from lander_hil.policy.reward import RewardParams
    from lander_hil.policy.train import default_hyperparameters

    if "." not in key:
        if key not in TRAIN_KEYS:
            raise SweepError(f"{where}.{key}: unknown setting; allowed: {', '.join(TRAIN_KEYS)}, "
                             f"or {', '.join(s + '.NAME' for s in SECTIONS)}")
        return
    section, name = key.split(".", 1)
    known: list[str]
    if section == "hyper":
        known = sorted(default_hyperparameters(algo, int(envs) if isinstance(envs, int) else 4))
    elif section == "reward":
        known = [f.name for f in fields(RewardParams)]
    elif section == "env":
        known = [f.name for f in fields(EnvConfig) if f.name != "reward"]
    else:
        raise SweepError(f"{where}.{key}: unknown section {section!r}; allowed: {', '.join(SECTIONS)}")
    if name not in known:
        what = {"hyper": f"{algo} hyperparameter", "reward": "reward constant", "env": "env setting"}[section]
        raise SweepError(f"{where}.{key}: unknown {what}; known: {', '.join(known)}")


def describe(overrides: dict[str, Any]) -> str:
    """'seed=1, hyper.learning_rate=0.0003' (what a trial varies, for tables and errors)."""
    return ", ".join(f"{k}={v}" for k, v in overrides.items())


def trial_config(trial: Trial, algo: str, out: Path, command: str = ""):
    """The trial's TrainConfig (ValueError with the reason when a value is out of range)."""
    from lander_hil.policy.env import EnvConfig
    from lander_hil.policy.reward import RewardParams
    from lander_hil.policy.train import TrainConfig

    s = trial.settings
    train_kw: dict[str, Any] = {}
    for key in TRAIN_KEYS:
        if key in s:
            value = s[key]
            if isinstance(value, float) and value.is_integer():
                value = int(value)
            if not isinstance(value, int) or isinstance(value, bool):
                raise ValueError(f"{key} must be a whole number, got {value!r}")
            train_kw[key] = value
    section = {name: {k.split(".", 1)[1]: v for k, v in s.items() if k.startswith(name + ".")} for name in SECTIONS}
    env_kw = {k: tuple(v) if isinstance(v, list) else v for k, v in section["env"].items()}
    reward = RewardParams(**section["reward"])
    env = EnvConfig(reward=reward, **env_kw)
    train_kw.setdefault("envs", _default_envs(algo))
    return TrainConfig(algo=algo, out=out, hyper=section["hyper"], env=env, command=command,
                       evaluate_at_end=True, vec_env_start_method="spawn", progress_every_s=60.0, **train_kw)


# ---------------------------------------------------------------------- a trial (runs on a worker)
def _checkpoint_steps(path: Path) -> int:
    """num_timesteps stored in an SB3 checkpoint (its 'data' JSON), without loading the model."""
    with zipfile.ZipFile(path) as zf:
        return int(json.loads(zf.read("data"))["num_timesteps"])


def run_trial(trial: Trial, algo: str, sweep_dir: str, sweep_id: str, command: str) -> dict[str, Any]:
    """Ray task body: train (or resume) one trial into sweep_dir/trials/ID; its result row."""
    from lander_hil.policy.train import train

    root = Path(sweep_dir)
    try:
        seen_id = json.loads((root / "sweep.json").read_text())["sweep_id"]
    except (OSError, ValueError, KeyError):
        seen_id = None
    if seen_id != sweep_id:
        raise SweepError(f"node {socket.gethostname()} does not see this sweep's folder {sweep_dir}: put the sweep "
                         "folder (--out) on storage that every node of the cluster mounts")
    out = root / "trials" / trial.id
    result_file = out / "trial.json"
    if result_file.exists():
        return json.loads(result_file.read_text())
    resume = (out / "latest.zip").exists()
    if not resume and out.exists():
        shutil.rmtree(out)                      # lost before its first checkpoint: start it again
    logging.basicConfig(level=logging.INFO, format=f"%(asctime)s {trial.id} %(message)s", datefmt="%H:%M:%S")
    cfg = trial_config(trial, algo, out, command=f"{command}  # trial {trial.id}: {describe(trial.overrides)}")
    if resume:
        cfg.resume = True
    t0 = time.monotonic()
    train(cfg)
    steps = _checkpoint_steps(out / "latest.zip")
    row: dict[str, Any] = {"id": trial.id, "overrides": trial.overrides, "run_folder": str(out), "steps": steps,
                           "wall_s": round(time.monotonic() - t0, 1)}
    if steps < cfg.steps:
        return {**row, "status": "interrupted"}          # saved a checkpoint; the next run resumes it
    try:
        best = json.loads((out / "best.json").read_text())
    except (OSError, ValueError):
        best = None
    if best is None:
        return {**row, "status": "failed", "reason": "no evaluation was written (best.json missing)"}
    succ, neg_prec = best["score"]
    row.update(status="done", best_steps=best["steps"], mean_success=succ,
               mean_precision_m=None if not math.isfinite(neg_prec) else -neg_prec, per_scenario=best["eval"])
    tmp = result_file.with_suffix(".tmp")
    tmp.write_text(json.dumps(row, indent=1, default=_nan_as_none))
    os.replace(tmp, result_file)
    return row


def _nan_as_none(value: Any) -> Any:
    return None


# ---------------------------------------------------------------------- the sweep (driver)
def prepare_folder(sweep: Sweep, out: Path) -> str:
    """Create OUT/sweep.json, or check that OUT holds this same sweep; the sweep's id."""
    out.mkdir(parents=True, exist_ok=True)
    record = out / "sweep.json"
    trials = [{"id": t.id, "overrides": t.overrides, "settings": t.settings} for t in sweep.trials]
    if record.exists():
        old = json.loads(record.read_text())
        if old.get("algo") != sweep.algo or old.get("trials") != json.loads(json.dumps(trials)):
            changed = next((t["id"] for t, o in itertools.zip_longest(trials, old.get("trials", []), fillvalue={})
                            if json.loads(json.dumps(t)) != o), "the algorithm")
            raise SweepError(f"{out} holds another sweep ({old.get('source')}; {changed} differs): "
                             "resume it with the same sweep file, or choose another --out")
        return str(old["sweep_id"])
    sweep_id = uuid.uuid4().hex
    doc = {"sweep_id": sweep_id, "name": sweep.name, "source": sweep.source, "algo": sweep.algo,
           "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "trials": trials}
    tmp = record.with_suffix(".tmp")
    tmp.write_text(json.dumps(doc, indent=1))
    os.replace(tmp, record)
    return sweep_id


def finished_trials(out: Path) -> dict[str, dict[str, Any]]:
    """Results of the trials that finished in an earlier run of this sweep."""
    done = {}
    for f in sorted((out / "trials").glob("t*/trial.json")):
        try:
            row = json.loads(f.read_text())
        except (OSError, ValueError):
            continue
        if row.get("status") == "done":
            done[row["id"]] = row
    return done


def run_sweep(sweep: Sweep, out: Path, command: str,
              on_result: Callable[[dict[str, Any], bool], None] | None = None) -> list[dict[str, Any]]:
    """Run the sweep's unfinished trials on the connected Ray cluster; every trial's row, in id order.

    `on_result(row, resumed_from_disk)` is called for each trial as it is known.  Ctrl-C asks the
    running trials to save a checkpoint (waits up to CANCEL_GRACE_S), then re-raises."""
    from lander_hil.cluster import require_ray

    ray = require_ray()
    out = out.resolve()
    sweep_id = prepare_folder(sweep, out)
    rows = finished_trials(out)
    for row in rows.values():
        if on_result:
            on_result(row, True)
    remote = ray.remote(run_trial)
    pending: dict[Any, Trial] = {}
    for trial in sweep.trials:
        if trial.id in rows:
            continue
        ref = remote.options(num_cpus=sweep.cpus_for(trial), max_retries=TRIAL_RETRIES, retry_exceptions=False,
                             name=f"trial_{trial.id}").remote(trial, sweep.algo, str(out), sweep_id, command)
        pending[ref] = trial
    try:
        while pending:
            done, _ = ray.wait(list(pending), num_returns=len(pending), timeout=WAIT_S)
            for ref in done:
                trial = pending.pop(ref)
                try:
                    row = ray.get(ref)
                except ray.exceptions.RayError as exc:
                    row = {"id": trial.id, "overrides": trial.overrides, "status": "failed",
                           "reason": _one_line(exc), "run_folder": str(out / "trials" / trial.id)}
                rows[trial.id] = row
                if on_result:
                    on_result(row, False)
    except KeyboardInterrupt:
        for ref in pending:
            ray.cancel(ref)                  # KeyboardInterrupt in the trial: train() saves latest.zip
        ray.wait(list(pending), num_returns=len(pending), timeout=CANCEL_GRACE_S)
        raise
    return [rows[t.id] for t in sweep.trials if t.id in rows]


def _one_line(exc: BaseException) -> str:
    """The innermost error's last line (a trial's own exception, or why Ray lost it)."""
    cause = getattr(exc, "cause", None)
    if isinstance(cause, BaseException):
        exc = cause
    lines = [ln for ln in str(exc).strip().splitlines() if ln.strip()]
    return f"{type(exc).__name__}: {lines[-1].strip()}" if lines else type(exc).__name__


# ---------------------------------------------------------------------- the results table
def ranked(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Finished trials by the gate's score (success, then precision), then the unfinished ones."""
    def key(r: dict[str, Any]) -> tuple:
        if r.get("status") != "done":
            return (1, 0.0, 0.0, r["id"])
        prec = r.get("mean_precision_m")
        return (0, -r["mean_success"], prec if prec is not None else math.inf, r["id"])
    return sorted(rows, key=key)


def results_table(sweep: Sweep, rows: list[dict[str, Any]]) -> tuple[list[str], list[list[str]]]:
    """Header and rows of the results table (best trial first)."""
    scenarios: list[str] = []
    for r in rows:
        for s in (r.get("per_scenario") or {}):
            if s not in scenarios:
                scenarios.append(s)
    header = ["rank", "trial", "varies", "status", "steps", "best at", "mean success", "mean precision"]
    header += [f"{s.upper()} success / precision" for s in scenarios]
    body = []
    for i, r in enumerate(ranked(rows), 1):
        done = r.get("status") == "done"
        prec = r.get("mean_precision_m")
        line = [str(i) if done else "-", r["id"], describe(r.get("overrides", {})) or "(base)",
                r.get("status", "?") + ("" if done else f": {r.get('reason', 'resume to finish')}"),
                str(r.get("steps", "")), str(r.get("best_steps", "")) if done else "",
                f"{100 * r['mean_success']:.0f} %" if done else "",
                f"{prec:.4f} m" if done and prec is not None else ""]
        for s in scenarios:
            m = (r.get("per_scenario") or {}).get(s)
            if m is None:
                line.append("")
            else:
                p = m.get("precision_mean_m")
                p_text = f"{p:.4f} m" if isinstance(p, (int, float)) and math.isfinite(p) else "n/a"
                line.append(f"{100 * m['success_rate']:.0f} % / {p_text}")
        body.append(line)
    return header, body


def format_table(header: list[str], body: list[list[str]], markdown: bool = False) -> str:
    if markdown:
        lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
        return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in body])
    widths = [max(len(h), *(len(r[i]) for r in body)) if body else len(h) for i, h in enumerate(header)]
    fmt = "  ".join(f"{{:<{w}}}" for w in widths)
    return "\n".join([fmt.format(*header), fmt.format(*("-" * w for w in widths))] + [fmt.format(*r) for r in body])


def write_results(sweep: Sweep, out: Path, rows: list[dict[str, Any]]) -> str:
    """OUT/results.md, results.csv, results.json; the table as printed."""
    header, body = results_table(sweep, rows)
    text = format_table(header, body)
    md = (f"# Sweep {sweep.name}\n\n{sweep.source}, {sweep.algo}, {len(sweep.trials)} trials, ranked by the "
          "training gate (mean success over the scenarios, then mean precision) of each trial's best "
          "evaluation.\n\n" + format_table(header, body, markdown=True) + "\n")
    (out / "results.md").write_text(md, encoding="utf-8")
    with open(out / "results.csv", "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        w.writerows(body)
    (out / "results.json").write_text(json.dumps({"sweep": sweep.name, "source": sweep.source, "algo": sweep.algo,
                                                  "trials": ranked(rows)}, indent=1, default=_nan_as_none) + "\n",
                                      encoding="utf-8")
    return text

