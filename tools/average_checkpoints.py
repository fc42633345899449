"""The element-wise mean of a training stage's checkpoints, as a checkpoint and a policy file.

A development tool (docs/robustness/session-19-rules.md, section 3): the checkpoints of one stage
share a start and a few hundred thousand steps of fine-tuning, so the mean of their weights is a
policy between them. The mean is written as a stable-baselines3 zip (the last checkpoint's
archive with the mean policy weights; its optimiser state left out, so it exports and evaluates
but does not resume training) and exported as the stage's own candidates are: with the stage's
run.json and the pad feedforward of a policy file the stage exported (`--like`).

    python tools/average_checkpoints.py runs/x/14-time-margin/checkpoints/step_{50000,100000,150000,200000}.zip \\
        --like runs/x/14-time-margin/selection/step_200000.pt --out runs/x/avg.pt

Session 19's finding: the mean flew as precisely as the most precise checkpoint and as robustly as
a middling one; not adopted.
"""

from __future__ import annotations

import argparse
import io
import sys
import zipfile
from pathlib import Path


def mean_checkpoint(checkpoints: list[Path], out_zip: Path) -> Path:
    """Write `out_zip`: the last checkpoint's archive with the element-wise mean of every floating
    tensor of the policies' state dicts (others taken from the last); all must have the same keys
    and shapes."""
    import torch

    states = []
    for c in checkpoints:
        with zipfile.ZipFile(c) as z:
            states.append(torch.load(io.BytesIO(z.read("policy.pth")), map_location="cpu"))
    keys = set(states[0])
    for c, s in zip(checkpoints, states):
        if set(s) != keys or any(s[k].shape != states[0][k].shape for k in keys):
            raise SystemExit(f"average_checkpoints: {c} is not the same network as {checkpoints[0]}")
    mean = {k: ((sum(s[k].double() for s in states) / len(states)).to(states[0][k].dtype)
                if states[0][k].is_floating_point() else states[-1][k]) for k in states[0]}
    buf = io.BytesIO()
    torch.save(mean, buf)
    with zipfile.ZipFile(checkpoints[-1]) as zin, zipfile.ZipFile(out_zip, "w", zipfile.ZIP_DEFLATED) as zout:
        for item in zin.infolist():
            if item.filename == "policy.optimizer.pth":
                continue
            zout.writestr(item, buf.getvalue() if item.filename == "policy.pth" else zin.read(item.filename))
    return out_zip


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkpoints", nargs="+", type=Path, help="checkpoints of one stage (step_N.zip)")
    p.add_argument("--like", type=Path, required=True,
                   help="a policy file the stage exported (its pad feedforward is the mean's)")
    p.add_argument("--run-file", type=Path, help="the stage's run.json (default: next to the checkpoints)")
    p.add_argument("--out", type=Path, required=True, help="the policy file to write (OUT.zip beside it)")
    args = p.parse_args(argv)
    from lander_hil.policy.export import export_checkpoint
    from lander_hil.policy.model_file import load_policy

    if len(args.checkpoints) < 2:
        p.error("give at least two checkpoints")
    missing = [str(c) for c in args.checkpoints if not c.is_file()]
    if missing:
        p.error(f"not found: {', '.join(missing)}")
    run_file = args.run_file or args.checkpoints[-1].parent.parent / "run.json"   # STAGE/checkpoints/step_N.zip
    if not run_file.is_file():
        p.error(f"no run.json at {run_file}: give the stage's with --run-file")
    zpath = mean_checkpoint(args.checkpoints, args.out.with_suffix(".zip"))
    export_checkpoint(zpath, args.out, run_file=run_file,
                      pad_feedforward=load_policy(args.like).metadata.pad_feedforward,
                      notes=f"mean of {', '.join(c.name for c in args.checkpoints)}")
    print(f"{args.out} (and {zpath}): the mean of {len(args.checkpoints)} checkpoints")
    return 0


if __name__ == "__main__":
    sys.exit(main())
