"""Every shipped flagfile parses and validates, and the synthetic variants keep the synthetic
demo's data, networks and budget (so their runs compare with it directly)."""
from __future__ import annotations

import json
import subprocess
import sys

from training_fixtures import REPO, subprocess_env

CODE = """
import json, sys
from jaxdepth.config import flags as F
from jaxdepth.config import validate
F.define_train_flags()
out = {}
for p in sys.argv[1:]:
    F.FLAGS.unparse_flags()
    F.FLAGS(['t', '--flagfile', p])
    c = validate(F.config_from_flags())
    out[p.split('/')[-1]] = json.loads(c.to_json())
print(json.dumps(out))
"""


def test_all_flagfiles_parse_and_synthetic_variants_share_the_demo_budget():
    files = sorted((REPO / "configs").rglob("*.flags"))
    res = subprocess.run([sys.executable, "-c", CODE] + [str(f.relative_to(REPO)) for f in files],
                         capture_output=True, text=True, cwd=REPO, env=subprocess_env())
    assert res.returncode == 0, res.stderr[-3000:]
    cfgs = json.loads(res.stdout.strip().splitlines()[-1])
    assert len(cfgs) == len(files)
    demo = cfgs["synthetic.flags"]
    same = [("data", "data_path"), ("data", "height"), ("data", "width"),
            ("model", "pose_num_layers"), ("loss", "automask_warmup_epochs"),
            ("optim", "num_epochs"), ("optim", "scheduler_step_size"),
            ("optim", "learning_rate"), ("optim", "batch_size")]
    for name in ("synthetic_velocity.flags", "synthetic_g2s.flags", "synthetic_multiframe.flags",
                 "synthetic_planes.flags", "synthetic_vdn.flags"):
        for group, field in same:
            if field == "learning_rate" and name in ("synthetic_vdn.flags",
                                                     "synthetic_velocity.flags"):
                continue   # the documented exceptions, checked below
            assert cfgs[name][group][field] == demo[group][field], (name, field)
    velocity = cfgs["synthetic_velocity.flags"]["scale"]
    assert velocity["velocity_weight"] == 0.1
    # The heavier start that makes the translation metric early (the config's comment).
    assert velocity["velocity_warmup_epochs"] == 4 and velocity["velocity_warmup_weight"] == 1.0
    assert cfgs["synthetic_velocity.flags"]["optim"]["learning_rate"] == 1e-4
    # The VampPrior trains only at the paper's 1e-4 here; the fixed prior keeps the demo's.
    assert cfgs["synthetic_vdn.flags"]["optim"]["learning_rate"] == 1e-4
    assert (cfgs["synthetic_vdn_fixed_prior.flags"]["optim"]["learning_rate"]
            == demo["optim"]["learning_rate"])
    # The bounded VampPrior trains at the demo's rate; the paper's VampPrior keeps weight 0.
    bounded = cfgs["synthetic_vdn_bounded_prior.flags"]
    assert bounded["optim"]["learning_rate"] == demo["optim"]["learning_rate"]
    assert bounded["vdn"]["prior"] == "vamp" and bounded["vdn"]["prior_fixed_weight"] == 0.1
    assert cfgs["synthetic_vdn.flags"]["vdn"]["prior_fixed_weight"] == 0.0
    assert cfgs["synthetic_g2s.flags"]["scale"]["gps_weight_schedule"] == "g2s_epoch"
    assert cfgs["kitti_g2s.flags"]["scale"]["gps_weight_schedule"] == "g2s_epoch"
    assert cfgs["synthetic_multiframe.flags"]["multiframe"]["freeze_teacher_epoch"] == 20
    assert cfgs["synthetic_planes.flags"]["loss"]["method"] == "planes"
    for name in ("synthetic_velocity.flags", "synthetic_g2s.flags", "synthetic_planes.flags"):
        assert cfgs[name]["run"]["run_dir"] == "runs/" + name[:-len(".flags")]
