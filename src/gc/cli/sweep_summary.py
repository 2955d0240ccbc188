"""Gather the runs of one or more Hydra multirun directories into a CSV and a markdown table.

    python -m gcrafter.cli.sweep_summary MULTIRUN_DIR [MORE_DIRS ...] [--out DIR]

Each run directory (one with ``run.json``; see :mod:`gcrafter.runs`) gives one row: its stage, the ablation
row name and switches from its resolved ``config.yaml``, its status and the final validation metrics from
``run.json``. Writes ``summary.csv`` (raw values) and ``summary.md`` (percentages: VAE rows as the paper's
Table 4, UNet rows as Table 5 and, when a sweep has a run without the point-map VAE, Table 3) into ``--out`` (default: the first directory) and prints the markdown.

UNet rows: ``variant``, ``prior`` (the prior's name; ``synthetic`` is simulated) and ``latent alignment``
(``no`` when the point-map VAE came from ``model.vae_from``, the VAE trained without L_identity; a stage-2
run inherits it from the stage-1 run it was initialised from). ``latent_space`` is ``disparity`` for Table 3's
"w/o point-map VAE" runs (``model.latent_space=disparity``, Rel^d and delta^d only); Table 3 sets them against the
full-configuration UNet runs (latent alignment and a prior).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path

import yaml

from gcrafter.cli.checks import check_input, check_output_dir, report

__all__ = ["collect_runs", "main", "to_markdown"]

METRICS = ("rel_p", "delta_p", "rel_d", "delta_d")
SWITCHES = ("representation", "use_ms", "temporal", "latent_alignment")
UNET_SWITCHES = ("variant", "prior", "latent_space")
COLUMNS = ("run", "stage", "row", *SWITCHES, *UNET_SWITCHES, "status", "global_step", *METRICS)


def _run_dirs(root: Path) -> list[Path]:
    if (root / "run.json").is_file():
        return [root]
    return sorted(p.parent for p in root.glob("*/run.json"))


def _config(run: Path) -> dict:
    path = run / "config.yaml"
    return (yaml.safe_load(path.read_text()) or {}) if path.is_file() else {}


def _prior_name(model: dict) -> str:
    prior = model.get("prior")
    if isinstance(prior, dict):
        return str(prior.get("name") or prior.get("_target_", ""))
    return "none" if prior is None and "prior" in model else str(prior or "")


def _read_info(run: Path) -> dict | None:
    """``run.json`` of a run directory, or None when there is none (or it is unreadable)."""
    try:
        return json.loads((run / "run.json").read_text())
    except (OSError, json.JSONDecodeError):
        return None


def _unet_alignment(model: dict, info: dict, depth: int = 0) -> bool:
    """False when this run's (or, for stage 2, its stage-1 predecessor's) VAE came from ``model.vae_from``."""
    if model.get("vae_from"):
        return False
    init = info.get("init_from")
    if depth < 3 and init:  # a run dir or its export/: the predecessor's own config says
        for parent in (Path(init), Path(init).parent):
            parent_info = _read_info(parent)
            if parent_info is not None and str(parent_info.get("stage", "")).startswith("unet"):
                return _unet_alignment(_config(parent).get("model") or {}, parent_info, depth + 1)
    return True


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
            cfg = _config(run)
            model = cfg.get("model") or {}
            metrics = info.get("metrics") or {}
            stage = str(info.get("stage", ""))
            row = {
                "run": str(run),
                "stage": stage,
                "row": cfg.get("vae_ablation_name") or cfg.get("unet_ablation_name") or run.name,
                **{k: model.get(k, "") for k in SWITCHES},
                **{k: "" for k in UNET_SWITCHES},
                "status": info.get("status", ""),
                "global_step": info.get("global_step", ""),
                **{k: metrics.get(f"val/{k}", "") for k in METRICS},
            }
            if stage.startswith("unet"):
                row.update(variant=model.get("variant", ""), prior=_prior_name(model),
                           latent_space=model.get("latent_space") or "point_map",
                           latent_alignment=_unet_alignment(model, info))
            rows.append(row)
    return sorted(rows, key=lambda r: (str(r["row"]), str(r["stage"])))


def _pct(value, digits: int) -> str:
    if isinstance(value, (int, float)) and math.isfinite(value):
        return f"{100 * value:.{digits}f}"
    return "-"


def _mark(value) -> str:
    return "yes" if value is True else "no" if value is False else str(value)


def _metric_cells(r: dict) -> str:
    return f"{_pct(r['rel_p'], 2)} | {_pct(r['delta_p'], 1)} | {_pct(r['rel_d'], 2)} | {_pct(r['delta_d'], 1)}"


def _table(head: str, lines: list[str]) -> list[str]:
    return [head, "|" + "---|" * (head.count("|") - 1), *lines]


def _table3(unet: list[dict]) -> list[str]:
    """Table 3: the runs without a point-map VAE against the full-configuration runs, Rel^d and delta^d."""
    rows = [r for r in unet if r["latent_space"] == "disparity"]
    rows += [r for r in unet if r["latent_space"] != "disparity" and r["latent_alignment"] is True
             and r["prior"] not in ("none", "")]
    return _table("| row | stage | variant | point-map VAE | Rel^d | δ^d | status |", [
        f"| {r['row']} | {r['stage']} | {r['variant']} | {_mark(r['latent_space'] != 'disparity')} | "
        f"{_pct(r['rel_d'], 2)} | {_pct(r['delta_d'], 1)} | {r['status']} |" for r in rows])


def to_markdown(rows: list[dict]) -> str:
    """VAE rows in the Table 4 layout (switches), UNet rows in the Table 5 layout (variant, prior, latent
    alignment); then Rel^p, delta^p, Rel^d, delta^d in percent. One table per kind present; with runs without a
    point-map VAE also the Table 3 layout (point-map VAE yes/no; Rel^d, delta^d)."""
    vae = [r for r in rows if not str(r["stage"]).startswith("unet")]
    unet_all = [r for r in rows if str(r["stage"]).startswith("unet")]
    unet = [r for r in unet_all if r["latent_space"] != "disparity"]
    out: list[str] = []
    if vae:
        out += _table("| row | stage | representation | L_ms | temporal | latent alignment | Rel^p | δ^p | Rel^d | δ^d | status |", [
            f"| {r['row']} | {r['stage']} | {r['representation']} | {_mark(r['use_ms'])} | {_mark(r['temporal'])} | "
            f"{_mark(r['latent_alignment'])} | {_metric_cells(r)} | {r['status']} |" for r in vae])
    if unet:
        if out:
            out.append("")
        out += _table("| row | stage | variant | prior | latent alignment | Rel^p | δ^p | Rel^d | δ^d | status |", [
            f"| {r['row']} | {r['stage']} | {r['variant']} | {r['prior']} | {_mark(r['latent_alignment'])} | "
            f"{_metric_cells(r)} | {r['status']} |" for r in unet])
    if any(r["latent_space"] == "disparity" for r in unet_all):
        if out:
            out.append("")
        out += _table3(unet_all)
    return "\n".join(out) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m gcrafter.cli.sweep_summary", description=__doc__.split("\n")[0])
    parser.add_argument("dirs", nargs="+", type=Path, help="multirun (or run) directories")
    parser.add_argument("--out", type=Path, default=None, help="where summary.csv / summary.md go (default: first dir)")
    args = parser.parse_args(argv)
    try:
        for d in args.dirs:
            check_input(d, "DIRS", "dir")
        check_output_dir(args.out or args.dirs[0])
    except ValueError as e:
        return report("gcrafter-sweep-summary", e)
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
