"""tools/compare_precision.py: the README's pooled, paired precision figures come from it, so its
pairing of episodes across controllers and its grid pooling must be right."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("compare_precision", REPO / "tools" / "compare_precision.py")
assert _spec is not None and _spec.loader is not None
compare = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(compare)


def _results(folder: Path, episodes: list[tuple[str, int, bool, float | None]]) -> Path:
    folder.mkdir(parents=True)
    doc = {"meta": {}, "episodes": [
        {"scenario": s, "trial": i, "episode_seed": seed,
         "result": {"success": ok, "precision_m": p, "outcome": "landed" if ok else "crash: tilted over 90 deg",
                    "peak_tilt_rad": 0.1 if ok else 2.0, "crashed": not ok}}
        for i, (s, seed, ok, p) in enumerate(episodes)]}
    (folder / "results.json").write_text(json.dumps(doc))
    return folder


def _row(out: str, scenario: str, name: str) -> list[str]:
    for line in out.splitlines():
        cols = [c.strip() for c in line.strip("|").split("|")]
        if cols[:2] == [scenario, name]:
            return cols
    raise AssertionError(f"no row for {scenario} {name} in:\n{out}")


def test_pairs_episodes_by_seed_across_folders_and_skips_failures(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """B is 2 mm worse on every common episode; the order and folders of the episodes differ, a
    failure of one controller drops that pair, and an episode only B flew is reported."""
    a = _results(tmp_path / "a", [("lmpl", 1, True, 0.010), ("lmpl", 2, True, 0.020), ("lmpl", 3, True, 0.030),
                                  ("spl", 9, True, 0.005)])
    b1 = _results(tmp_path / "b1", [("lmpl", 3, True, 0.032), ("lmpl", 1, True, 0.012)])
    b2 = _results(tmp_path / "b2", [("lmpl", 2, False, None), ("lmpl", 4, True, 0.5), ("spl", 9, True, 0.007)])
    assert compare.main([f"A={a}", f"B={b1},{b2}", "--boot", "200"]) == 0
    out = capsys.readouterr().out
    row = _row(out, "LMPL", "B")
    assert row[2] == "3/4"                                   # episode 2 failed
    assert row[4].startswith("+0.0020 (+0.0020 to +0.0020), 2 pairs, 1 episodes not in A")
    assert _row(out, "SPL", "B")[4].startswith("+0.0020")
    assert _row(out, "LMPL", "A")[2] == "3/3"


def test_grid_pools_cells_over_folders_and_leaves_out_variants_that_cannot_hover(tmp_path: Path,
                                                                                capsys: pytest.CaptureFixture[str]) -> None:
    def grid(folder: Path, episodes: list[tuple[str, str, bool, float | None, float]]) -> Path:
        folder.mkdir(parents=True)
        doc = {"meta": {"variants": {"light": {"hover_check": {"hovers": True}},
                                     "beyond": {"hover_check": {"hovers": False}}}},
               "episodes": [{"variant": v, "scenario": s, "trial": i, "episode_seed": i,
                             "result": {"success": ok, "precision_m": p, "outcome": "landed" if ok else "crash",
                                        "peak_tilt_rad": tilt, "crashed": not ok}}
                            for i, (v, s, ok, p, tilt) in enumerate(episodes)]}
        (folder / "grid.json").write_text(json.dumps(doc))
        return folder

    g1 = grid(tmp_path / "g1", [("light", "lmpl", True, 0.08, 0.2), ("beyond", "lmpl", False, None, 3.0)])
    g2 = grid(tmp_path / "g2", [("light", "lmpl", True, 0.01, 0.2), ("light", "spl", False, None, 2.0)])
    assert compare.main(["--grid", f"P={g1},{g2}"]) == 0
    cols = [c.strip() for c in capsys.readouterr().out.splitlines()[-1].strip("|").split("|")]
    assert cols[0] == "P"
    assert cols[1] == "2/3"                                  # the variant that cannot hover is left out
    assert cols[2].startswith("0%") and "light SPL" in cols[2]
    assert cols[3] == "1"                                    # the hovering variant's flip (2 rad > 90 deg)
    assert cols[4].startswith("light LMPL 0.0450 (2)")       # pooled over both folders: (0.08 + 0.01) / 2
    assert cols[5] == "0"


def test_a_missing_folder_is_named(tmp_path: Path) -> None:
    with pytest.raises(SystemExit, match="not found"):
        compare.main([f"A={tmp_path / 'nowhere'}"])
