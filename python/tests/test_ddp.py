"""Data-parallel training: ``torchrun --nproc_per_node 2`` (gloo on localhost) for 3 steps
gives the parameters of one process trained with the doubled batch, within 1e-5; with each
process normalising over its own frames (``--local-batch-norm``) it does not, which shows
that the test can tell. Also: ``--resume`` continues a run as if it had not stopped, and a
run folder is not started afresh without ``--force``."""

import os
import subprocess
import sys
import time
import unittest

import common
from anchordist_torch import weights

VENV_BIN = os.path.dirname(sys.executable)
STEPS = 3


def setUpModule():
    global WS, CFG
    WS = common.Workspace(frames=8, seed=5)
    CFG = WS.config(fmt="squared", passthrough=True)


def tearDownModule():
    WS.close()


def train(out, processes, batch, *extra, steps=STEPS, force=True):
    """Runs the trainer (afresh, unless resuming or told not to force); returns its wall time
    in seconds."""
    if force and "--resume" not in extra:
        extra = (*extra, "--force")
    env = dict(os.environ, PYTHONPATH=os.path.dirname(common.HERE), OMP_NUM_THREADS="1")
    # No warm-up and a rate of 3e-5: 3 steps move the parameters by about 9e-5, 9 times the
    # tolerance. Adam moves a parameter by about the rate whatever its gradient, so one whose
    # gradient is within rounding of zero may move either way in each run; a smaller rate
    # keeps that below the tolerance (python/README.md has the differences at both rates).
    args = ["-m", "anchordist_torch.train", "--data", WS.data, "--config", CFG, "--out", out,
            "--batch", str(batch), "--steps", str(steps), "--threads", "1", "--seed", "2",
            "--lr", "3e-5", "--warmup", "0", *extra]
    if processes == 1:
        command = [sys.executable, *args]
    else:
        command = [os.path.join(VENV_BIN, "torchrun"), "--standalone", "--nnodes", "1",
                   "--nproc_per_node", str(processes), *args]
    started = time.time()
    result = subprocess.run(command, env=env, capture_output=True, text=True, timeout=600)
    if result.returncode != 0:
        raise RuntimeError(f"{' '.join(command)}:\n{result.stderr[-4000:]}")
    return time.time() - started


def largest_difference(a, b):
    ta, _ = weights.read(os.path.join(a, "model.safetensors"))
    tb, _ = weights.read(os.path.join(b, "model.safetensors"))
    assert ta.keys() == tb.keys()
    return max((ta[k] - tb[k]).abs().max().item() for k in ta)


class DataParallel(unittest.TestCase):
    def test_two_processes_take_the_step_of_one_with_the_doubled_batch(self):
        one = train(WS.path("one"), 1, 4)
        two = train(WS.path("two"), 2, 2)
        diff = largest_difference(WS.path("one"), WS.path("two"))
        common.record({"case": "ddp-2-processes-3-steps", "max_parameter_difference": diff,
                       "seconds_1_process": round(one, 1), "seconds_2_processes": round(two, 1)})
        self.assertLess(diff, 1e-5)
        train(WS.path("start"), 1, 4, steps=0)
        self.assertGreater(largest_difference(WS.path("one"), WS.path("start")), 5e-5)

    def test_per_process_statistics_are_a_different_step(self):
        if not os.path.exists(WS.path("one/model.safetensors")):
            train(WS.path("one"), 1, 4)
        train(WS.path("local"), 2, 2, "--local-batch-norm")
        self.assertGreater(largest_difference(WS.path("one"), WS.path("local")), 1e-5)

    def test_resume_continues_exactly(self):
        train(WS.path("straight"), 1, 2, steps=4)
        train(WS.path("halves"), 1, 2, "--checkpoint-every", "2", steps=2)
        train(WS.path("halves"), 1, 2, "--resume", steps=4)
        self.assertEqual(largest_difference(WS.path("straight"), WS.path("halves")), 0.0)
        # A run folder holding a run is not started afresh without --force.
        with self.assertRaisesRegex(RuntimeError, "--resume or start afresh with --force"):
            train(WS.path("halves"), 1, 2, steps=1, force=False)


if __name__ == "__main__":
    unittest.main()
