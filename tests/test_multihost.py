"""Two processes on localhost (jax.distributed over gloo on CPU), each feeding its half of the
global batch, train exactly like one process with the whole batch."""
from __future__ import annotations

import json
import socket
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from training_fixtures import REPO, make_dataset, subprocess_env

SCRIPT = textwrap.dedent("""
    import json, sys
    sys.path.insert(0, {tests!r})
    from training_fixtures import tiny_config
    from jaxdepth.training import loop
    from jaxdepth.training.config import replace
    pid, n = int(sys.argv[1]), int(sys.argv[2])
    cfg = tiny_config({root!r}, sys.argv[3], optim=dict(max_steps=3, batch_size=2))
    if n > 1:
        cfg = replace(cfg, run=dict(num_processes=n, process_id=pid,
                                    coordinator_address="127.0.0.1:{port}"))
    summary = loop.train(cfg)
    import jax
    print("RESULT", json.dumps({{"pid": pid, "procs": jax.process_count(),
                                 "devices": jax.device_count(),
                                 "losses": [l for _, l in summary["history"]]}}))
""")


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _result(out):
    line = [l for l in out.splitlines() if l.startswith("RESULT ")]
    assert line, out[-4000:]
    return json.loads(line[-1][len("RESULT "):])


@pytest.mark.slow
def test_two_processes_match_one(tmp_path):
    root = make_dataset(tmp_path / "data")
    code = SCRIPT.format(tests=str(REPO / "tests"), root=str(root), port=_free_port())
    env = subprocess_env()
    procs = [subprocess.Popen([sys.executable, "-c", code, str(i), "2", str(tmp_path / "mh")],
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                              env=env, cwd=REPO) for i in range(2)]
    outs = [p.communicate(timeout=900)[0] for p in procs]
    multi = [_result(o) for o in outs]
    single = _result(subprocess.run([sys.executable, "-c", code, "0", "1",
                                     str(tmp_path / "single")], capture_output=True, text=True,
                                    env=env, cwd=REPO, timeout=900).stdout)
    assert [m["procs"] for m in multi] == [2, 2] and multi[0]["devices"] == 2
    assert multi[0]["losses"] == multi[1]["losses"]
    # Step 1 sees the same parameters: the loss over the two halves equals the one-process
    # loss (a process training on its half alone would be off by far more). Later steps start
    # from parameters that differ by float32 reduction order in the all-reduced gradients,
    # which Adam's normalisation and BatchNorm amplify (measured: 1.8e-4 relative at step 3).
    np.testing.assert_allclose(multi[0]["losses"][0], single["losses"][0], rtol=2e-5)
    np.testing.assert_allclose(multi[0]["losses"], single["losses"], rtol=1e-3)
