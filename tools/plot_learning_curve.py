"""Learning curve of a training run (and the runs it was fine-tuned from): table and PNG.

    python tools/plot_learning_curve.py runs/ppo-s3 [--out curve.png]

Reads each run's learning_curve.csv (periodic evaluation through the eval runner) and follows
run.json's `init_from` back to the runs it started from, so the x axis is total training steps.
Prints one line per evaluation and writes a plot of success rate and mean precision per scenario.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

SCENARIOS = ("spl", "lmpl", "cmpl", "ctl")


def chain(run: Path) -> list[tuple[Path, int]]:
    """[(run folder, steps before it)] from the first run to `run`."""
    out: list[tuple[Path, int]] = []
    folder: Path | None = run
    while folder is not None:
        doc = json.loads((folder / "run.json").read_text())
        init = doc.get("init_from") or {}
        offset = int(init.get("steps", 0))
        out.append((folder, offset))
        ck = init.get("checkpoint")
        folder = Path(ck).parent if ck else None
        if folder is not None and not (folder / "run.json").exists():
            folder = folder.parent if (folder.parent / "run.json").exists() else None
    return list(reversed(out))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("--out", type=Path, default=None, help="PNG to write (default RUN/learning_curve.png)")
    args = ap.parse_args()
    rows = []
    for folder, offset in chain(args.run):
        path = folder / "learning_curve.csv"
        if not path.exists():
            continue
        with open(path, newline="") as fh:
            for r in csv.DictReader(fh):
                rows.append((folder.name, offset + int(r["steps"]), r))
    if not rows:
        print(f"no learning_curve.csv in {args.run} or the runs it came from", file=sys.stderr)
        return 1
    head = "run        total steps  " + "  ".join(f"{s:>5s} ok  prec m" for s in SCENARIOS)
    print(head)
    for name, steps, r in rows:
        cells = []
        for s in SCENARIOS:
            ok = float(r.get(f"{s}_success") or 0)
            prec = r.get(f"{s}_precision_m") or ""
            cells.append(f"{100 * ok:7.0f}% {float(prec):7.4f}" if prec else f"{100 * ok:7.0f}%    n/a ")
        print(f"{name:10s} {steps:11d}  " + "  ".join(cells))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for s in SCENARIOS:
        xs = [st for _, st, _ in rows]
        ax1.plot(xs, [100 * float(r.get(f"{s}_success") or 0) for _, _, r in rows], marker="o", label=s.upper())
        pts = [(st, float(r[f"{s}_precision_m"])) for _, st, r in rows if r.get(f"{s}_precision_m")]
        ax2.plot([p[0] for p in pts], [p[1] for p in pts], marker="o", label=s.upper())
    for _, offset in chain(args.run)[1:]:
        for ax in (ax1, ax2):
            ax.axvline(offset, color="grey", lw=0.8, ls="--")
    ax1.set_ylabel("success (%)")
    ax2.set_ylabel("mean precision (m)")
    ax2.set_xlabel("training steps (dashed: start of a fine-tune)")
    ax1.legend(ncol=4)
    ax1.grid(alpha=0.3)
    ax2.grid(alpha=0.3)
    out = args.out or args.run / "learning_curve.png"
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    print(f"plot: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
