"""Aggregate episode results into the paper's Tables I-III; render them for the terminal and Markdown.

Table I: landing success rate per scenario.  Table II: landing precision (touchdown distance to
the pad centre, successful landings only) mean and STD.  Table III: velocity correlation between
drone and pad (see evaluation/judge.py for its exact definition) mean / median / STD / min / max
over the episodes where it is defined.  Also the mean time to land and peak tilt.
"""

from __future__ import annotations

import math
from collections import Counter
from typing import Any, Sequence

from lander_hil.evaluation.judge import summarise

__all__ = ["summarise_scenario", "worst_landings", "format_tables", "markdown_report"]

#: Failed episodes per scenario that results.md lists (and eval plots); the rest are counted.
WORST_FAILURES = 3
#: Least precise successful landings per scenario that results.md lists (and eval plots).
WORST_LANDED = 1


def summarise_scenario(episodes: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Per-scenario figures from the workers' episode dicts."""
    res = [e["result"] for e in episodes]
    ok = [r for r in res if r["success"]]
    failures = Counter(r["outcome"].split(":")[0] for r in res if not r["success"])
    return {
        "trials": len(res),
        "successes": len(ok),
        "success_rate": len(ok) / len(res) if res else math.nan,
        "precision_m": summarise([r["precision_m"] for r in ok]),
        "velocity_correlation": summarise([r["velocity_correlation"] for r in res
                                           if r["velocity_correlation"] is not None]),
        "time_to_land_s": summarise([r["time_to_land_s"] for r in ok]),
        "peak_tilt_deg": summarise([math.degrees(r["peak_tilt_rad"]) for r in res]),
        # every episode that reached the pad, landed or not: hard arrivals are how landings fail
        "touchdown_speed_mps": summarise([r["touchdown_speed_mps"] for r in res
                                          if r.get("touchdown_speed_mps") is not None]),
        "failures": dict(failures.most_common()),
    }


def worst_landings(episodes: Sequence[dict[str, Any]], failures: int = WORST_FAILURES,
                   landed: int = WORST_LANDED) -> list[dict[str, Any]]:
    """The episodes of one scenario worth looking at first: the first `failures` failed ones (by
    trial), then the `landed` least precise landings.  A mean or a p95 says how far the tail
    reaches; these say which trials to look at (and eval plots them)."""
    failed = sorted((e for e in episodes if not e["result"]["success"]), key=lambda e: e["trial"])[:failures]
    ok = sorted((e for e in episodes if e["result"]["success"]),
                key=lambda e: (-e["result"]["precision_m"], e["trial"]))[:landed]
    return failed + ok


def _plural(n: Any, word: str) -> str:
    """'1 worker', '2 workers'."""
    return f"{n} {word}{'' if n == 1 else 's'}"


def _f(v: float | None, fmt: str = "{:.4f}") -> str:
    return "n/a" if v is None or (isinstance(v, float) and not math.isfinite(v)) else fmt.format(v)


def _rows(summary: dict[str, dict[str, Any]], label: str) -> tuple[list[list[str]], list[list[str]], list[list[str]]]:
    names = list(summary)
    t1 = [["Test case", label]] + [[n.upper(), f"{100 * summary[n]['success_rate']:.0f}% "
                                    f"({summary[n]['successes']}/{summary[n]['trials']})"] for n in names]
    t2 = [["Test case", "Mean", "STD", "Median", "p95", "Time to land", "Peak tilt", "Touchdown speed"]]
    for n in names:
        s = summary[n]
        p = s["precision_m"]
        t2.append([n.upper(), _f(p["mean"], "{:.4f} m"), _f(p["std"], "{:.4f} m"), _f(p.get("median"), "{:.4f} m"),
                   _f(p.get("p95"), "{:.4f} m"),
                   _f(s["time_to_land_s"]["mean"], "{:.2f} s"), _f(s["peak_tilt_deg"]["mean"], "{:.1f} deg"),
                   _f(s.get("touchdown_speed_mps", {}).get("mean"), "{:.2f} m/s")])
    t3 = [["Correlation"] + [n.upper() for n in names]]
    for stat in ("mean", "median", "std", "min", "max"):
        t3.append([stat.capitalize() if stat != "std" else "STD"]
                  + [_f(summary[n]["velocity_correlation"][stat]) for n in names])
    return t1, t2, t3


def _text_table(rows: list[list[str]]) -> str:
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    line = "+" + "+".join("-" * (w + 2) for w in widths) + "+"
    out = [line]
    for k, r in enumerate(rows):
        out.append("| " + " | ".join(c.ljust(w) for c, w in zip(r, widths)) + " |")
        if k == 0:
            out.append(line)
    out.append(line)
    return "\n".join(out)


def _md_table(rows: list[list[str]]) -> str:
    out = ["| " + " | ".join(rows[0]) + " |", "|" + "|".join("---" for _ in rows[0]) + "|"]
    out += ["| " + " | ".join(r) + " |" for r in rows[1:]]
    return "\n".join(out)


def format_tables(summary: dict[str, dict[str, Any]], controller_label: str) -> str:
    """The paper's Tables I-III as plain-text tables for the terminal."""
    t1, t2, t3 = _rows(summary, controller_label)
    return "\n\n".join([
        "Table I: landing success rate\n" + _text_table(t1),
        "Table II: landing precision (touchdown distance to the pad centre, successful landings; touchdown "
        "speed: every episode that reached the pad, downwards relative to it)\n"
        + _text_table(t2),
        "Table III: correlation of drone and pad horizontal velocity (n/a: static pad)\n" + _text_table(t3),
    ])


def markdown_report(summary: dict[str, dict[str, Any]], controller_label: str, meta: dict[str, Any]) -> str:
    t1, t2, t3 = _rows(summary, controller_label)
    lines = [f"# Evaluation: {controller_label}", "",
             f"`{meta.get('command', '')}`", "",
             f"{meta.get('trials')} trials per scenario, seed {meta.get('seed')}, "
             f"{_plural(meta.get('workers'), 'worker')}, wall time {meta.get('wall_s', 0):.1f} s.", "",
             "Each episode starts with the drone airborne at the scenario's start point (no takeoff): "
             "time to land counts from there, unlike a dry run's, which takes off from the floor.", "",
             "## Table I: landing success rate", "", _md_table(t1), "",
             "## Table II: landing precision", "",
             "Horizontal distance between the drone's centre and the pad centre at the motor cut, "
             "successful landings only (p95: 95th percentile); touchdown speed: the mean downward speed "
             "relative to the pad on reaching it, every episode that did.", "", _md_table(t2), "",
             "## Table III: velocity correlation", "",
             "Pearson correlation of drone and pad horizontal velocity (x and y pooled) from the start "
             "to the motor cut; n/a where the pad does not move.", "", _md_table(t3), "",
             "## Failures", ""]
    for n, s in summary.items():
        fails = ", ".join(f"{k} ({v})" for k, v in s["failures"].items()) or "none"
        handovers = s.get("assurance_handovers")
        lines.append(f"- {n.upper()}: {fails}" + (f"; runtime-assurance hand-overs to the tracker in {handovers} of "
                                                   f"{s['trials']} episodes" if handovers else ""))
    if any(s.get("worst") for s in summary.values()):
        lines += ["", "## Worst landings", "",
                  f"Per scenario the first {WORST_FAILURES} failed episodes and the least precise landing: "
                  "the trials to look at first (same --seed, same episode).", ""]
        for n, s in summary.items():
            for w in s.get("worst", []):
                plot = f" ({w['plot']})" if w.get("plot") else ""
                lines.append(f"- {n.upper()} trial {w['trial']} (episode seed {w['episode_seed']}): {w['outcome']}{plot}")
    return "\n".join(lines) + "\n"
