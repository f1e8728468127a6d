"""benchmarks/compare_pytorch.py's plumbing with fake workers (no torch, no jax compile):
the line protocol of benchmarks/torch_worker.py, the interleaved repetitions, the ratios and
the markdown table, a configuration that fails on one side, and the Monodepth2 install
check. No timing is asserted: the fake workers report fixed seconds."""
import sys
import textwrap

import pytest

from training_fixtures import REPO

sys.path.insert(0, str(REPO / "benchmarks"))
import compare_pytorch  # noqa: E402

FAKE_WORKER = textwrap.dedent("""
    import json, sys
    sys.path.insert(0, {bench!r})
    import torch_worker

    side = sys.argv[1]
    seconds = {{"jaxdepth": {{"train_b1": 1.0, "infer_b1": 0.1}},
               "pytorch": {{"train_b1": 0.5, "infer_b1": 0.2}}}}[side]
    log = open(sys.argv[2], "a")

    def setup(msg):
        if msg["name"] == "train_b4" and side == "pytorch":
            raise MemoryError("out of memory")
        return {{"setup_s": 0.0, "warmup_s": [0.0] * msg["warmup"], "compile_s": 2.0}}

    def timed(msg):
        log.write(side + " " + msg["name"] + "\\n")
        log.flush()
        return {{"times_s": [seconds[msg["name"]]] * msg["n"]}}

    inp, out = torch_worker.protocol_streams()
    print("a library's chatter goes to stderr, not into the protocol")
    torch_worker.serve({{"hello": lambda m: {{"side": side, "threads": m.get("threads"),
                                             "env": {{}}}},
                        "setup": setup, "time": timed,
                        "peak": lambda m: {{"gflops_best": 100.0}}}}, inp, out)
""")


@pytest.fixture
def fake_workers(tmp_path):
    script = tmp_path / "fake_worker.py"
    script.write_text(FAKE_WORKER.format(bench=str(REPO / "benchmarks")))
    log = tmp_path / "calls.txt"
    workers = {side: compare_pytorch.Worker(side, [sys.executable, str(script), side, str(log)])
               for side in compare_pytorch.SIDES}
    yield workers, log
    for w in workers.values():
        w.close()
        assert w.proc.returncode is not None


def test_interleaved_ratios_and_table(fake_workers):
    workers, log = fake_workers
    result = compare_pytorch.compare(workers, ["train_b1", "train_b4", "infer_b1"], 64, 192,
                                     reps=2, steps=3, infer_calls=4, log=lambda *a: None)
    assert result["hello"]["pytorch"]["threads"] == 2
    rows = {r["config"]: r for r in result["rows"]}
    b1, infer, b4 = rows["train_b1"], rows["infer_b1"], rows["train_b4"]
    assert (b1["jaxdepth_s"], b1["pytorch_s"], b1["n"]) == (1.0, 0.5, 6)
    assert b1["ratio"] == b1["ratio_min"] == b1["ratio_max"] == 2.0
    assert infer["n"] == 8 and infer["ratio"] == pytest.approx(0.5)
    assert b1["jax_matmul_gflops"] == b1["torch_matmul_gflops"] == 100.0
    assert b1["jaxdepth_compile_s"] == 2.0
    assert "out of memory" in b4["skipped"] and "ratio" not in b4
    assert len(result["reps"]) == 2 and result["errors"] == [b4["skipped"]]
    # per repetition and configuration: jaxdepth first, then PyTorch
    assert log.read_text().split("\n")[:4] == ["jaxdepth train_b1", "pytorch train_b1",
                                               "jaxdepth infer_b1", "pytorch infer_b1"]
    table = compare_pytorch.markdown_table(result["rows"]).splitlines()
    assert b1["ratio_of_min"] == 2.0
    assert table[0].startswith("| work | PyTorch s, median (min-max) | jaxdepth s, median")
    cells = [c.strip() for c in table[2].strip("|").split("|")]
    assert cells[:6] + cells[7:] == ["Monodepth2 train step, batch 1", "0.5 (0.5)", "1 (1)",
                                     "2.00 (2.00)", "2.00", "6", "100 / 100"]
    assert any(line.startswith("| Monodepth2 train step, batch 4 | skipped: ")
               for line in table)


def test_worker_errors(fake_workers):
    workers, _ = fake_workers
    w = workers["jaxdepth"]
    with pytest.raises(compare_pytorch.WorkerError, match="unknown command 'nope'"):
        w.call("nope")
    assert w.call("peak") == {"gflops_best": 100.0}   # still serving after an error
    w.proc.kill()
    w.proc.wait()
    with pytest.raises(compare_pytorch.WorkerError, match="exited|cannot send"):
        w.call("peak")


def test_install_check(tmp_path):
    assert compare_pytorch.missing_packages({"torch": "2.13.0+cpu"}) == [
        "monodepth2==1.0.0", "torchvision==0.28.*", "pillow"]
    assert compare_pytorch.missing_packages({"torch": "2.14.1", "torchvision": "0.29.1",
                                             "pillow": "12.0", "monodepth2": "1.0.0"}) == []
    reason = compare_pytorch.ensure_monodepth2(str(tmp_path / "no-python"), install=True)
    assert reason.startswith("no PyTorch at ")
