"""Several models' reconstructions of one scene side by side: VDN's Table 1 and Fig. 4.

Each input is the `reconstruction.json` that `bin/reconstruct.py` wrote for one checkpoint
and one scene (`evaluation.reconstruct.reconstruct_scene`). The comparison reads them only,
nothing is predicted or fused again, so it is quick and needs no model:

- the table (`TABLE_COLUMNS`): the depth metrics of the fused frames (unscaled for
  ground-truth-pose models), AUSE / AURG on abs_rel, precision / recall / F-score of the
  unmasked fusion, and the same at `keep` percent of the pixels kept, least uncertain first
  (the masked fusion; a model without uncertainty has no masked row). VDN does not state the
  fraction it keeps, so `keep` is a choice, printed with the table; it must be one of the
  fractions every input with an uncertainty fused.
- the Fig. 4 curves: precision, recall and F-score against the fraction of pixels kept, one
  line per model, the fusion of the ground-truth depth dashed.
- the per-pixel check: Spearman's correlation of each model's uncertainty with |depth - gt|
  over all fused pixels, the textureless ones pooled, and per material.
"""
from __future__ import annotations

import csv
import json
import math
import os
from typing import Dict, List, Sequence, Tuple

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

DEPTH_COLUMNS = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")
TABLE_COLUMNS = (("model", "method") + DEPTH_COLUMNS + ("ause_abs_rel", "aurg_abs_rel") +
                 ("P", "R", "F", "kept", "P_masked", "R_masked", "F_masked"))


def load_summary(path: str) -> Dict:
    """The reconstruction.json at `path` (the file, or the folder holding it); ValueError
    naming the file if it is missing or not one of `reconstruct_scene`'s summaries."""
    file = os.path.join(path, "reconstruction.json") if os.path.isdir(path) else path
    if not os.path.isfile(file):
        raise ValueError(f"{file}: no such file (bin/reconstruct.py writes reconstruction.json "
                         "into its --output_dir)")
    try:
        with open(file) as fh:
            summary = json.load(fh)
    except (OSError, json.JSONDecodeError) as err:
        raise ValueError(f"{file}: not a readable JSON file ({err})") from None
    missing = [k for k in ("scene", "method", "rows", "depth_metrics") if k not in summary]
    if not isinstance(summary, dict) or missing:
        raise ValueError(f"{file}: not a reconstruction summary of bin/reconstruct.py "
                         f"(missing {', '.join(missing) or 'everything'})")
    summary["_file"] = file
    return summary


def default_label(summary) -> str:
    """A row's label without label=: its method, and VDN's point estimate when that is not the
    paper's mode ("vdn (median)")."""
    estimate = summary.get("point_estimate") or "mode"
    return summary["method"] + ("" if estimate == "mode" else f" ({estimate})")


def parse_inputs(specs: Sequence[str]) -> List[Tuple[str, str]]:
    """'label=path' or 'path' (labelled by `default_label` later) -> [(label, path)]."""
    out = []
    for spec in specs:
        label, sep, path = spec.partition("=")
        out.append((label, path) if sep else ("", spec))
    return out


def _sweep(summary) -> List[Dict]:
    return sorted((r for r in summary["rows"] if r.get("row") == "prediction"),
                  key=lambda r: r["keep_percent"])


def _row_at(summary, keep_percent: float):
    return next((r for r in _sweep(summary) if abs(r["keep_percent"] - keep_percent) < 1e-9),
                None)


def table_rows(inputs: Sequence[Tuple[str, Dict]], keep: float) -> List[Dict]:
    """One row per (label, summary) with `TABLE_COLUMNS`; ValueError if the summaries are of
    different scenes or a model with uncertainty did not fuse at `keep` percent."""
    scenes = {s["scene"] for _, s in inputs}
    if len(scenes) > 1:
        raise ValueError("the inputs are reconstructions of different scenes ("
                         + ", ".join(f"{s['_file']}: {s['scene']}" for _, s in inputs) + ")")
    rows = []
    for label, s in inputs:
        full = _row_at(s, 100.0)
        if full is None:
            raise ValueError(f"{s['_file']}: no unmasked (keep 100 %) prediction row")
        row = {"model": label or default_label(s), "method": s["method"]}
        row.update({k: s["depth_metrics"].get(k, math.nan) for k in DEPTH_COLUMNS})
        unc = s.get("uncertainty_metrics") or {}
        row["ause_abs_rel"] = unc.get("ause_abs_rel", math.nan)
        row["aurg_abs_rel"] = unc.get("aurg_abs_rel", math.nan)
        row.update(P=full["precision"], R=full["recall"], F=full["fscore"])
        masked = _row_at(s, keep) if unc else None
        if unc and masked is None:
            have = ", ".join(f"{r['keep_percent']:g}" for r in _sweep(s))
            raise ValueError(f"--keep={keep:g}: {s['_file']} fused at {have} % only")
        row["kept"] = masked["fraction_kept"] if masked else math.nan
        for k, col in (("P_masked", "precision"), ("R_masked", "recall"),
                       ("F_masked", "fscore")):
            row[k] = masked[col] if masked else math.nan
        rows.append(row)
    return rows


def gt_reference(inputs) -> Dict:
    """The fusion of the ground-truth depth (the first input's; every input fuses the same
    frames of the same scene)."""
    for _, s in inputs:
        ref = next((r for r in s["rows"] if r.get("row") == "gt depth"), None)
        if ref is not None:
            return ref
    return {}


def _fmt(v) -> str:
    if isinstance(v, str):
        return v
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.3f}"


def format_markdown(rows, inputs, keep: float) -> str:
    """The Table 1 analogue and the per-pixel check as markdown."""
    scene = inputs[0][1]["scene"]
    ref = gt_reference(inputs)
    lines = [f"# {scene}: {len(rows)} models", "",
             f"Masked columns: {keep:g} % of each model's fused pixels kept, least uncertain "
             "first ('kept': the fraction of the valid pixels). AUSE / AURG on abs_rel.", "",
             "| " + " | ".join(TABLE_COLUMNS) + " |", "|" + "---|" * len(TABLE_COLUMNS)]
    for r in rows:
        lines.append("| " + " | ".join(_fmt(r[c]) for c in TABLE_COLUMNS) + " |")
    if ref:
        lines.append("| ground-truth depth fused | - | " + " | ".join(["-"] * 9) +
                     f" | {_fmt(ref['precision'])} | {_fmt(ref['recall'])} | "
                     f"{_fmt(ref['fscore'])} | - | - | - | - |")
    lines += ["", format_pixel_table(inputs)]
    return "\n".join(lines) + "\n"


def format_pixel_table(inputs) -> str:
    """Spearman of uncertainty with |error| per model: all fused pixels, the textureless
    pooled, then each material (markdown)."""
    names: List[str] = []
    for _, s in inputs:
        for n in (s.get("pixel_check") or {}).get("materials", {}):
            if n not in names:
                names.append(n)
    names.sort(key=lambda n: (n != "textureless", n))
    cols = ["all pixels"] + names
    lines = ["Spearman's correlation of the uncertainty with |depth - gt| (per-pixel check; "
             "share of the fused pixels in brackets)", "",
             "| model | " + " | ".join(cols) + " |", "|" + "---|" * (len(cols) + 1)]
    for label, s in inputs:
        check = s.get("pixel_check") or {}
        cells = []
        for c in cols:
            r = check.get("all", {}) if c == "all pixels" else check.get("materials", {}).get(c)
            if not r or "spearman" not in r:
                cells.append("-")
            else:
                cells.append(f"{_fmt(r['spearman'])} ({r['pixel_share']:.2f})")
        lines.append(f"| {label or default_label(s)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot_curves(inputs, path: str) -> str:
    """Precision, recall and F-score against the fraction kept, a line per model with an
    uncertainty (a marker at 1.0 for those without); the ground-truth fusion's value in each
    panel's title (a line at ~0.95 would squash the models' curves)."""
    fig = Figure(figsize=(13, 3.8))
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 3)
    ref = gt_reference(inputs)
    for label, s in inputs:
        sweep = sorted(_sweep(s), key=lambda r: r["fraction_kept"])
        x = [r["fraction_kept"] for r in sweep]
        for ax, key in zip(axes, ("precision", "recall", "fscore")):
            ax.plot(x, [r[key] for r in sweep], "o-" if len(x) > 1 else "s", ms=4,
                    label=label or default_label(s))
    for ax, key, name in zip(axes, ("precision", "recall", "fscore"),
                             ("precision", "recall", "F-score")):
        if ref:
            ax.set_title(f"GT depth fused: {ref[key]:.3f}", fontsize=9)
        ax.set_xlabel("fraction of pixels kept")
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle(f"{inputs[0][1]['scene']}: reconstruction against the fraction kept")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    return path


def compare(specs: Sequence[str], output_dir: str, keep: float = 70.0) -> Dict:
    """Reads the inputs ('label=path' or 'path'), writes comparison.{md,csv} and
    comparison_curves.png into output_dir, returns {'rows', 'markdown', 'files'}."""
    if not specs:
        raise ValueError("--inputs: give at least one reconstruction.json (or its folder)")
    inputs = [(label, load_summary(path)) for label, path in parse_inputs(specs)]
    rows = table_rows(inputs, keep)
    os.makedirs(output_dir, exist_ok=True)
    md = format_markdown(rows, inputs, keep)
    files = [os.path.join(output_dir, "comparison.md"), os.path.join(output_dir,
                                                                     "comparison.csv")]
    with open(files[0], "w") as fh:
        fh.write(md)
    with open(files[1], "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=TABLE_COLUMNS)
        writer.writeheader()
        writer.writerows(rows)
    files.append(plot_curves(inputs, os.path.join(output_dir, "comparison_curves.png")))
    return {"rows": rows, "markdown": md, "files": files}
