"""Two processes on localhost (jax.distributed over gloo on CPU), each feeding its half of the
global batch, train exactly like one process with the whole batch; a peer that dies makes the
other fail instead of hang; a busy coordinator port is refused.

The processes write to log files, not pipes (a full pipe would block a process inside a
collective and its peer with it), and the harness kills both on its own deadline and shows
both logs. Run twice, the first test used to hang in the second run: the persistent
compilation cache (JAX_COMPILATION_CACHE_DIR, which subprocess_env sets) is written by process
0 only, under a key that holds the process index, so the second run paired process 0's cached
train step with process 1's fresh compile, and their all-reduces never matched (XLA's CPU
collective timeout is 30 min). Multi-process runs now switch the cache off, compile each
step ahead of time and meet at a barrier before running it (`loop.compile_together`: gloo
gives up after 30 s on a peer late to the first collective), and time out collectives."""
from __future__ import annotations

import json
import os
import random
import signal
import socket
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from training_fixtures import REPO, make_dataset, subprocess_env

SCRIPT = textwrap.dedent("""
    import json, os, sys, time
    sys.path.insert(0, {tests!r})
    from training_fixtures import tiny_config
    from jaxdepth.training import loop, step as step_lib
    from jaxdepth.config import replace
    pid, n, fault = int(sys.argv[1]), int(sys.argv[2]), sys.argv[4]
    cfg = tiny_config({root!r}, sys.argv[3], optim=dict(max_steps=3, batch_size=2))
    if n > 1:
        cfg = replace(cfg, run=dict(num_processes=n, process_id=pid,
                                    coordinator_address="127.0.0.1:{port}"))
    if fault:  # process 1 vanishes ("die") or stalls ("stall") before its second step
        loop.HEARTBEAT_TIMEOUT_S = loop.SHUTDOWN_TIMEOUT_S = 10
        put, calls = step_lib.put_batch, []
        def put_faulty(*args):  # called once per step, right before it
            calls.append(1)
            if pid == 1 and len(calls) == 2:
                if fault == "die":
                    os._exit(3)
                time.sleep(100)
            return put(*args)
        step_lib.put_batch = put_faulty
    summary = loop.train(cfg)
    import jax
    print("RESULT", json.dumps({{"pid": pid, "procs": jax.process_count(),
                                 "devices": jax.device_count(),
                                 "losses": [l for _, l in summary["history"]]}}), flush=True)
""")


def _free_port():
    """A port outside the ephemeral range (which every outgoing connection draws from), free
    now: the coordination service binds it a few seconds later."""
    for _ in range(100):
        port = random.randint(20000, 32000)
        with socket.socket() as s:
            try:
                s.bind(("", port))
            except OSError:
                continue
            return port
    raise RuntimeError("no free port in 20000-32000")


def _result(out):
    line = [l for l in out.splitlines() if l.startswith("RESULT ")]
    assert line, out[-4000:]
    return json.loads(line[-1][len("RESULT "):])


def run_processes(tmp_path, root, n, name, fault="", timeout=420, **env):
    """Starts n processes of SCRIPT; -> [(returncode, log text)]. Kills them all (their
    process groups) at the deadline and fails with both logs' tails."""
    code = SCRIPT.format(tests=str(REPO / "tests"), root=str(root), port=_free_port())
    logs = [tmp_path / f"{name}_{i}.log" for i in range(n)]
    procs = []
    for i, log in enumerate(logs):
        with open(log, "w") as f:
            procs.append(subprocess.Popen(
                [sys.executable, "-c", code, str(i), str(n), str(tmp_path / name), fault],
                stdout=f, stderr=subprocess.STDOUT, env=subprocess_env(**env), cwd=REPO,
                start_new_session=True))
    deadline = time.monotonic() + timeout
    try:
        while any(p.poll() is None for p in procs) and time.monotonic() < deadline:
            time.sleep(0.5)
    finally:
        hung = [i for i, p in enumerate(procs) if p.poll() is None]
        for p in procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
    texts = [log.read_text() for log in logs]
    if hung:
        pytest.fail(f"processes {hung} still running after {timeout} s (killed):\n" + "\n".join(
            f"--- process {i} (rc {p.returncode}):\n{t[-3000:]}"
            for i, (p, t) in enumerate(zip(procs, texts))))
    return [(p.returncode, t) for p, t in zip(procs, texts)]


@pytest.mark.slow
def test_two_processes_match_one(tmp_path):
    root = make_dataset(tmp_path / "data")
    t0 = time.monotonic()
    multi = [_result(out) for _, out in run_processes(tmp_path, root, 2, "mh")]
    single = _result(run_processes(tmp_path, root, 1, "single")[0][1])
    print(f"two processes + one: {time.monotonic() - t0:.1f} s")
    assert [m["procs"] for m in multi] == [2, 2] and multi[0]["devices"] == 2
    assert multi[0]["losses"] == multi[1]["losses"]
    # Step 1 sees the same parameters: the loss over the two halves equals the one-process
    # loss (a process training on its half alone would be off by far more). Later steps start
    # from parameters that differ by float32 reduction order in the all-reduced gradients,
    # which Adam's normalisation and BatchNorm amplify (measured: 1.8e-4 relative at step 3).
    np.testing.assert_allclose(multi[0]["losses"][0], single["losses"][0], rtol=2e-5)
    np.testing.assert_allclose(multi[0]["losses"], single["losses"], rtol=1e-3)


@pytest.mark.slow
def test_a_lost_peer_is_an_error_not_a_hang(tmp_path):
    root = make_dataset(tmp_path / "data")
    t0 = time.monotonic()
    (rc0, out0), (rc1, _) = run_processes(tmp_path, root, 2, "die", fault="die", timeout=300)
    print(f"process 0 ended {time.monotonic() - t0:.1f} s after the start, rc {rc0}")
    assert rc1 == 3
    assert rc0 != 0 and "RESULT" not in out0, out0[-3000:]


@pytest.mark.slow
def test_a_stalled_peer_times_out(tmp_path):
    """Process 1 sleeps 100 s before its second step: process 0's all-reduce gives up after
    the collective timeout (45 s here, set the way a user would) instead of waiting for it."""
    root = make_dataset(tmp_path / "data")
    t0 = time.monotonic()
    (rc0, out0), (rc1, out1) = run_processes(
        tmp_path, root, 2, "stall", fault="stall", timeout=400,
        XLA_FLAGS="--xla_cpu_collective_timeout_seconds=45")
    print(f"both ended {time.monotonic() - t0:.1f} s after the start, rc {rc0}, {rc1}")
    assert rc0 != 0 and "RESULT" not in out0, out0[-3000:]
    assert "Timed out" in out0, out0[-3000:]
    assert rc1 != 0 and "RESULT" not in out1, out1[-3000:]


def test_busy_coordinator_port_is_refused():
    from jaxdepth.config import ConfigError
    from jaxdepth.training.loop import check_coordinator_port

    with socket.socket() as s:
        s.bind(("", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(ConfigError, match=f"--coordinator_address=127.0.0.1:{port}: port "
                                              f"{port} is in use"):
            check_coordinator_port(f"127.0.0.1:{port}")
    check_coordinator_port(f"127.0.0.1:{port}")   # free again
    with pytest.raises(ConfigError, match="expected HOST:PORT"):
        check_coordinator_port("localhost")
