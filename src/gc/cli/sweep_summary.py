"""Gather the runs of one or more Hydra multirun directories into a CSV and a markdown table.

    python -m gcrafter.cli.sweep_summary MULTIRUN_DIR [MORE_DIRS ...] [--out DIR]

Each run directory (one with ``run.json``; see :mod:`gcrafter.runs`) gives one row: its stage, the ablation
row name and switches from its resolved ``config.yaml``, its status and the final validation metrics from
``run.json``. Writes ``summary.csv`` (raw values) and ``summary.md`` (percentages, as the paper's Table 4)
into ``--out`` (default: the first directory) and prints the markdown.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path

import yaml

__all__ = ["collect_runs", "main", "to_markdown"]

METRICS = ("rel_p", "delta_p", "rel_d", "delta_d")
SWITCHES = ("representation", "use_ms", "temporal", "latent_alignment")
COLUMNS = ("run", "stage", "row", *SWITCHES, "status", "global_step", *METRICS)


def _run_dirs(root: Path) -> list[Path]:
    if (root / "run.json").is_file():
        return [root]
    return sorted(p.parent for p in root.glob("*/run.json"))


def collect_runs(dirs: list[Path]) -> list[dict]:
    """One row per run directory under ``dirs`` (a run dir itself, or a multirun dir of run dirs)."""
    rows = []
    for root in dirs:
        root = Path(root)
        if not root.is_dir():
            raise FileNotFoundError(f"sweep_summary: {root} is not a directory")
        for run in _run_dirs(root):
            try:
                info = json.loads((run / "run.json").read_text())
            except (OSError, json.JSONDecodeError) as err:
                print(f"sweep_summary: skipping {run}: unreadable run.json ({err})", file=sys.stderr)
                continue
            cfg_path = run / "config.yaml"
            cfg = yaml.safe_load(cfg_path.read_text()) if cfg_path.is_file() else {}
            model = (cfg or {}).get("model") or {}
            metrics = info.get("metrics") or {}
            row = {
                "run": str(run),
                "stage": info.get("stage", ""),
                "row": (cfg or {}).get("vae_ablation_name") or run.name,
                **{k: model.get(k, "") for k in SWITCHES},
                "status": info.get("status", ""),
                "global_step": info.get("global_step", ""),
                **{k: metrics.get(f"val/{k}", "") for k in METRICS},
            }
            rows.append(row)
    return sorted(rows, key=lambda r: (str(r["row"]), str(r["stage"])))


def _pct(value, digits: int) -> str:
    if isinstance(value, (int, float)) and math.isfinite(value):
        return f"{100 * value:.{digits}f}"
    return "-"


def _mark(value) -> str:
    return "yes" if value is True else "no" if value is False else str(value)


def to_markdown(rows: list[dict]) -> str:
    """Table 4 layout: switches, then Rel^p, delta^p, Rel^d, delta^d in percent."""
    head = "| row | stage | representation | L_ms | temporal | latent alignment | Rel^p | δ^p | Rel^d | δ^d | status |"
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in rows:
        lines.append(
            f"| {r['row']} | {r['stage']} | {r['representation']} | {_mark(r['use_ms'])} | {_mark(r['temporal'])} | "
            f"{_mark(r['latent_alignment'])} | {_pct(r['rel_p'], 2)} | {_pct(r['delta_p'], 1)} | "
            f"{_pct(r['rel_d'], 2)} | {_pct(r['delta_d'], 1)} | {r['status']} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m gcrafter.cli.sweep_summary", description=__doc__.split("\n")[0])
    parser.add_argument("dirs", nargs="+", type=Path, help="multirun (or run) directories")
    parser.add_argument("--out", type=Path, default=None, help="where summary.csv / summary.md go (default: first dir)")
    args = parser.parse_args(argv)
    rows = collect_runs(args.dirs)
    if not rows:
        print(f"sweep_summary: no run directories (with run.json) under {', '.join(map(str, args.dirs))}",
              file=sys.stderr)
        return 1
    out = args.out or args.dirs[0]
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "summary.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=COLUMNS)
        writer.writeheader()
        writer.writerows(rows)
    table = to_markdown(rows)
    (out / "summary.md").write_text(table)
    print(table, end="")
    print(f"wrote {out / 'summary.csv'} and {out / 'summary.md'} ({len(rows)} runs)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
