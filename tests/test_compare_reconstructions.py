"""bin/compare_reconstructions.py on hand-written reconstruction summaries (the JSON that
bin/reconstruct.py writes): the table's cells are the summaries' numbers, the masked columns
the row at --keep, the GT fusion the reference, and bad input is one line naming the file."""
from __future__ import annotations

import csv
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from jaxdepth.evaluation import compare_reconstruct as cr
from training_fixtures import REPO, subprocess_env

DEPTH = dict(abs_rel=0.1, sq_rel=0.05, rmse=0.3, rmse_log=0.15, a1=0.9, a2=0.97, a3=0.99)


def _summary(method, scene="scene0004_00", keeps=(100, 70, 40), unc=True, offset=0.0):
    rows = []
    for k in keeps:
        rows.append({"row": "prediction", "keep_percent": float(k), "threshold": 1.0,
                     "fraction_kept": k / 100.0 * 0.98, "rmse_2d": 0.2, "abs_rel_2d": 0.1,
                     "precision": 0.2 + offset + (100 - k) / 1000.0,
                     "recall": 0.4 + offset - (100 - k) / 500.0, "fscore": 0.3 + offset,
                     "faces": 100})
    rows.append({"row": "gt depth", "keep_percent": 100.0, "threshold": math.inf,
                 "fraction_kept": 1.0, "rmse_2d": 0.0, "abs_rel_2d": 0.0, "precision": 0.97,
                 "recall": 0.92, "fscore": 0.945, "faces": 200})
    check = {"all": {"pixel_share": 1.0, "abs_rel": 0.1, "rmse": 0.3},
             "materials": {"wall_blank": {"pixel_share": 0.4, "abs_rel": 0.2, "rmse": 0.5},
                           "textureless": {"pixel_share": 0.6, "abs_rel": 0.2, "rmse": 0.4}}}
    out = {"scene": scene, "method": method, "rows": rows,
           "depth_metrics": {k: v + offset for k, v in DEPTH.items()},
           "uncertainty_metrics": {}, "pixel_check": check}
    if unc:
        out["uncertainty_metrics"] = {"ause_abs_rel": 0.05 + offset, "aurg_abs_rel": 0.01}
        for i, r in enumerate([check["all"]] + list(check["materials"].values())):
            r.update(relative_uncertainty=1.0, spearman=0.1 * (i + 1) + offset)
    return out


def _write(tmp_path, name, summary):
    folder = tmp_path / name
    folder.mkdir()
    (folder / "reconstruction.json").write_text(json.dumps(summary))
    return str(folder)


def test_the_table_holds_each_summarys_numbers_and_the_row_at_keep(tmp_path):
    mono = _write(tmp_path, "mono", _summary("monodepth2", keeps=(100,), unc=False))
    vdn = _write(tmp_path, "vdn", _summary("vdn", offset=0.01))
    res = cr.compare([mono, f"VDN fixed={vdn}/reconstruction.json"], str(tmp_path / "out"),
                     keep=70)
    by = {r["model"]: r for r in res["rows"]}
    assert set(by) == {"monodepth2", "VDN fixed"}
    v, m = by["VDN fixed"], by["monodepth2"]
    for k, want in DEPTH.items():
        np.testing.assert_allclose([m[k], v[k]], [want, want + 0.01])
    np.testing.assert_allclose([v["P"], v["R"], v["F"]], [0.21, 0.41, 0.31])
    # keep 70: precision 0.2 + 0.01 + 0.03, recall 0.4 + 0.01 - 0.06, kept 0.7 * 0.98
    np.testing.assert_allclose([v["P_masked"], v["R_masked"], v["kept"]], [0.24, 0.35, 0.686])
    np.testing.assert_allclose([v["ause_abs_rel"], v["aurg_abs_rel"]], [0.06, 0.01])
    assert math.isnan(m["P_masked"]) and math.isnan(m["ause_abs_rel"])
    md = res["markdown"]
    assert "| ground-truth depth fused | - |" in md and "| 0.970 | 0.920 | 0.945 |" in md
    # every table row has the header's column count
    table = [ln for ln in md.splitlines() if ln.startswith("| ") and "Spearman" not in ln]
    assert len({ln.count("|") for ln in table[:4]}) == 1
    # the per-pixel table: Spearman and share per material, textureless first
    assert "| model | all pixels | textureless | wall_blank |" in md
    assert "| VDN fixed | 0.110 (1.00) | 0.310 (0.60) | 0.210 (0.40) |" in md
    assert "| monodepth2 | - | - | - |" in md
    with open(tmp_path / "out" / "comparison.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["model"] for r in rows] == ["monodepth2", "VDN fixed"]
    np.testing.assert_allclose(float(rows[1]["P_masked"]), 0.24)
    png = tmp_path / "out" / "comparison_curves.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("second, message", [
    (lambda: _summary("vdn", scene="scene0005_00"), "different scenes"),
    (lambda: _summary("vdn", keeps=(100, 50)), "--keep=70: .* fused at 50, 100 % only"),
    (lambda: {"scene": "scene0004_00"}, "not a reconstruction summary .*missing method"),
])
def test_inputs_that_do_not_compare_are_refused(tmp_path, second, message):
    a = _write(tmp_path, "a", _summary("monodepth2", unc=False))
    b = _write(tmp_path, "b", second())
    with pytest.raises(ValueError, match=message):
        cr.compare([a, b], str(tmp_path / "out"), keep=70)


def test_a_vdn_row_without_label_names_its_point_estimate_unless_the_mode(tmp_path):
    mode = _write(tmp_path, "mode", {**_summary("vdn"), "point_estimate": "mode"})
    median = _write(tmp_path, "median", {**_summary("vdn", offset=0.01),
                                         "point_estimate": "median"})
    old = _write(tmp_path, "old", _summary("vdn", offset=0.02))   # before the field existed
    res = cr.compare([mode, median, old], str(tmp_path / "out"), keep=70)
    assert [r["model"] for r in res["rows"]] == ["vdn", "vdn (median)", "vdn"]
    assert "| vdn (median) | 0.110 (1.00) |" in res["markdown"]


def test_cli_prints_the_table_and_bad_input_is_one_line(tmp_path):
    a = _write(tmp_path, "a", _summary("vdn"))
    script = str(REPO / "bin" / "compare_reconstructions.py")
    ok = subprocess.run([sys.executable, script, f"--inputs=VDN={a}",
                         f"--output_dir={tmp_path / 'out'}"], env=subprocess_env(),
                        capture_output=True, text=True, timeout=300)
    assert ok.returncode == 0, ok.stderr
    assert "| VDN | vdn | 0.100 |" in ok.stdout and "comparison_curves.png" in ok.stdout
    (tmp_path / "bad.json").write_text("{not json")
    bad = subprocess.run([sys.executable, script, f"--inputs={tmp_path / 'bad.json'}",
                          f"--output_dir={tmp_path / 'out2'}"], env=subprocess_env(),
                         capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2
    err = [ln for ln in bad.stderr.strip().splitlines() if ln.strip()]
    assert len(err) == 1 and "bad.json: not a readable JSON file" in err[0], bad.stderr
    assert "Traceback" not in bad.stderr
