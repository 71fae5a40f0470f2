"""Round trips between the twin and the engine:

- trained in PyTorch (50 steps on synthetic frames), exported, imported by ``anchordist
  import safetensors`` (nothing but the file) and evaluated by ``anchordist eval``: the
  association protocol's delta1 and AbsRel are those of the twin's own evaluation, within
  1e-3;
- the committed engine-trained model exported by ``anchordist export safetensors`` and loaded
  in PyTorch gives the detections of ``anchordist detect``.
"""

import json
import os
import subprocess
import sys
import unittest

import numpy as np

import common
from anchordist_torch import data, evaluate, weights

COMMITTED = os.path.join(common.REPO, "models", "synth-car-k5-mult0.25-416x128.adw")


def setUpModule():
    global WS
    WS = common.Workspace(frames=24, seed=7)


def tearDownModule():
    WS.close()


class RoundTrip(unittest.TestCase):
    def test_a_twin_trained_model_evaluates_the_same_in_the_engine(self):
        cfg = WS.config(fmt="squared", passthrough=True)
        run = WS.path("run")
        env = dict(os.environ, PYTHONPATH=os.path.dirname(common.HERE), OMP_NUM_THREADS="1")
        result = subprocess.run(
            [sys.executable, "-m", "anchordist_torch.train", "--data", WS.data,
             "--split", os.path.join(WS.data, "ImageSets", "train.txt"), "--config", cfg,
             "--out", run, "--batch", "4", "--steps", "50", "--lr", "1e-3", "--warmup", "10",
             "--threads", "1", "--seed", "1"],
            env=env, capture_output=True, text=True, timeout=900,
        )
        self.assertEqual(result.returncode, 0, result.stderr[-3000:])
        st = os.path.join(run, "model.safetensors")
        adw = WS.path("twin.adw")
        common.run("import", "safetensors", "--weights", st, "--out", adw, "--force")
        report = json.loads(common.run("eval", "--weights", adw, "--data", WS.data, "--json",
                                       "--out", WS.path("eval")))
        engine = report["association"]
        net = weights.load(st)
        c = net.config
        val = data.KittiDataset(WS.data, c.head, c.width, c.height,
                                os.path.join(WS.data, "ImageSets", "val.txt"))
        twin = evaluate.association(net, val)
        common.record({"case": "roundtrip-twin-to-engine", "objects": engine["count"],
                       "engine_delta1": engine["delta1"], "twin_delta1": twin["delta1"],
                       "engine_abs_rel": engine["abs_rel"], "twin_abs_rel": twin["abs_rel"]})
        self.assertEqual(twin["count"], engine["count"])
        self.assertGreater(engine["count"], 10)
        self.assertLess(abs(twin["delta1"] - engine["delta1"]), 1e-3)
        self.assertLess(abs(twin["abs_rel"] - engine["abs_rel"]), 1e-3)

    def test_an_engine_trained_model_detects_the_same_in_pytorch(self):
        st = WS.path("committed.safetensors")
        common.run("export", "safetensors", "--weights", COMMITTED, "--out", st, "--force")
        net = weights.load(st)
        images = os.path.join(WS.data, "training", "image_2")
        calib = os.path.join(WS.data, "training", "calib", "000000.txt")
        lines = common.run("detect", "--weights", COMMITTED, "--dir", images, "--calib", calib,
                           "--json", "--score-threshold", "0.3").splitlines()
        p2 = data.read_p2(calib)
        camera = (p2[0], p2[5], p2[2], p2[6])
        compared, worst_box, worst_distance, worst_score = 0, 0.0, 0.0, 0.0
        for line in lines:
            doc = json.loads(line)
            mine = evaluate.detect(net, data.read_image(doc["image"]), camera, 0.3)
            theirs = doc["detections"]
            self.assertEqual(len(mine), len(theirs), doc["image"])
            # Paired by box: scores within rounding of each other may come in either order.
            unpaired = list(theirs)
            for a in mine:
                b = min(unpaired, key=lambda t: float(np.abs(np.subtract(a["bbox"], t["bbox"])).max()))
                unpaired.remove(b)
                self.assertEqual(a["class"], b["class"])
                worst_box = max(worst_box, float(np.abs(np.subtract(a["bbox"], b["bbox"])).max()))
                worst_distance = max(worst_distance, abs(a["distance"] - b["distance"]) / b["distance"])
                worst_score = max(worst_score, abs(a["score"] - b["score"]))
                compared += 1
        common.record({"case": "roundtrip-engine-to-twin", "detections": compared,
                       "max_box_px": worst_box, "max_distance_rel": worst_distance,
                       "max_score": worst_score})
        self.assertGreater(compared, 5)
        self.assertLess(worst_box, 1e-2)
        self.assertLess(worst_distance, 1e-4)
        self.assertLess(worst_score, 1e-4)


if __name__ == "__main__":
    unittest.main()
