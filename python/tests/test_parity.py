"""Parity of the twin with the engine on a fixed batch of synthetic frames: the input, the raw
head outputs, every loss term, the loss gradient and every parameter's gradient, at width 1/8,
with and without passthrough, for the three distance formats, with class scores and with the
2D-anchor assignment; and checks that a change on one side (a loss weight, the reorg order,
the resize filter, an anchor) is caught."""

import copy
import json
import unittest

import numpy as np
import torch

import common
from anchordist_torch import data, loss, network

CASES = [
    # (name, cfg options); `anchordist config` adds distance log-variances unless told not to.
    ("normal", dict(fmt="normal", uncertainty=False)),
    ("log", dict(fmt="log", uncertainty=False)),
    ("squared", dict(fmt="squared", uncertainty=False)),
    ("normal-passthrough", dict(fmt="normal", passthrough=True, uncertainty=False)),
    ("log-passthrough", dict(fmt="log", passthrough=True, uncertainty=False)),
    ("squared-passthrough", dict(fmt="squared", passthrough=True, uncertainty=False)),
    ("normal-uncertainty", dict(fmt="normal")),
    ("log-passthrough-uncertainty", dict(fmt="log", passthrough=True)),
    ("squared-uncertainty", dict(fmt="squared")),
    ("log-classes-uncertainty", dict(fmt="log", classes="Car,Pedestrian", passthrough=True)),
    ("normal-box-mean", dict(fmt="normal", variant="box-mean", uncertainty=False)),
]


def setUpModule():
    global WS
    torch.set_num_threads(1)
    WS = common.Workspace()


def tearDownModule():
    WS.close()


class Parity(unittest.TestCase):
    def test_every_case_matches_the_engine(self):
        for seed, (name, options) in enumerate(CASES):
            with self.subTest(case=name):
                net = common.random_model(WS.config(**options), seed)
                dump = common.rust_dump(WS, net, name)
                errors = common.compare(net, dump, WS)
                common.report(name, errors)
                self.assertGreater(errors["assigned"], 0, "the batch assigns no object")
                self.assertEqual(common.within(errors), [], f"{name}: {errors}")


    def test_a_camera_of_twice_the_focal_length(self):
        # Targets scaled by reference_focal / (fy / height), about 0.5 here.
        ws = common.Workspace(seed=4, focal_scale=2.0)
        try:
            net = common.random_model(ws.config(fmt="log", passthrough=True), 20)
            errors = common.compare(net, common.rust_dump(ws, net, "focal2"), ws)
            common.report("log-passthrough-uncertainty-focal2", errors)
            self.assertGreater(errors["assigned"], 0)
            self.assertEqual(common.within(errors), [], errors)
        finally:
            ws.close()


    def test_photometric_augmentation_applies_the_engines_changes_alike(self):
        # Seed 16 gives the 4 frames every change: saturation, brightness, blur and inversion.
        net = common.random_model(WS.config(fmt="log", uncertainty=False), 30)
        tensors, meta = common.rust_dump(WS, net, "augmented", augment_seed=16)
        changes = json.loads(meta["augmentations"])
        for kind in ("saturation", "brightness", "blur_sigma", "invert"):
            self.assertTrue(any(c[kind] not in (None, False) for c in changes), kind)
        ds = data.KittiDataset(WS.data, net.config.head, net.config.width, net.config.height)
        frames = json.loads(meta["frames"])
        mine = np.stack([ds.sample(ds.frames.index(f), changes=c).image
                         for f, c in zip(frames, changes)])
        plain = np.stack([ds.sample(ds.frames.index(f)).image for f in frames])
        diff = float(np.abs(mine - tensors["images"].numpy()).max())
        common.record({"case": "photometric-augmentation", "max_pixel_difference": diff})
        self.assertLess(diff, 1e-5)
        self.assertGreater(float(np.abs(plain - tensors["images"].numpy()).max()), 0.1)


    def test_flips_and_zooms_move_pixels_labels_and_camera_alike(self):
        # Every frame zoomed (by up to 2x either way, the horizon kept), about half mirrored.
        net = common.random_model(WS.config(fmt="log", uncertainty=False), 31)
        tensors, meta = common.rust_dump(WS, net, "flip-zoom", augment_seed=5,
                                         augment_args=("--flip", "0.5", "--zoom", "2", "--zoom-p", "1"))
        changes = json.loads(meta["augmentations"])
        self.assertTrue(all(c["zoom"] is not None for c in changes), changes)
        self.assertTrue(any(c["flip"] for c in changes) and not all(c["flip"] for c in changes), changes)
        self.assertTrue(any(c["zoom"][0] > 1 for c in changes) and any(c["zoom"][0] < 1 for c in changes))
        ds = data.KittiDataset(WS.data, net.config.head, net.config.width, net.config.height)
        frames = json.loads(meta["frames"])
        samples = [ds.sample(ds.frames.index(f), changes=c) for f, c in zip(frames, changes)]
        diff = float(np.abs(np.stack([s.image for s in samples]) - tensors["images"].numpy()).max())
        truth = json.loads(meta["truth"])
        box_diff, count = 0.0, 0
        for sample, engine in zip(samples, truth):
            mine = sample.truth
            self.assertEqual(len(mine.objects), len(engine["objects"]), sample.frame)
            self.assertEqual(len(mine.ignore), len(engine["ignore"]), sample.frame)
            for o, e in zip(mine.objects, engine["objects"]):
                box_diff = max(box_diff, *(abs(a - b) for a, b in zip(o.bbox, e["bbox"])))
                self.assertAlmostEqual(o.distance, e["distance"], delta=1e-4 * e["distance"])
                count += 1
            for o, e in zip(mine.ignore, engine["ignore"]):
                box_diff = max(box_diff, *(abs(a - b) for a, b in zip(o, e)))
        common.record({"case": "flip-zoom-augmentation", "max_pixel_difference": diff,
                       "max_box_difference": box_diff, "objects": count})
        self.assertGreater(count, 0)
        self.assertLess(diff, 1e-5)
        self.assertLess(box_diff, 1e-5)


class ChangesAreCaught(unittest.TestCase):
    """Each change on the twin's side alone must break parity."""

    @classmethod
    def setUpClass(cls):
        cls.cfg = WS.config(fmt="squared", passthrough=True)
        cls.net = common.random_model(cls.cfg, 11)
        cls.state = copy.deepcopy(cls.net.state_dict())
        cls.dump = common.rust_dump(WS, cls.net, "negative")

    def errors(self, net=None, **kwargs):
        net = net or self.net
        net.load_state_dict(self.state)
        return common.compare(net, self.dump, WS, **kwargs)

    def test_unchanged_matches(self):
        self.assertEqual(common.within(self.errors()), [])

    def test_a_loss_weight(self):
        weights = loss.LossWeights(distance=5.05)
        self.assertIn("terms", common.within(self.errors(loss_weights=weights)))

    def test_the_reorg_order(self):
        net = common.random_model(self.cfg, 11)
        for layer in net.layers:
            if isinstance(layer, network.Reorg):
                layer.kind = "space_to_depth"
        bad = common.within(self.errors(net=net))
        self.assertIn("output", bad)
        self.assertIn("gradients", bad)

    def test_the_resize_filter(self):
        original = data.resize

        def bilinear(image, width, height):
            x = torch.from_numpy(image.astype(np.float32) / 255.0).permute(2, 0, 1)[None]
            y = torch.nn.functional.interpolate(x, size=(height, width), mode="bilinear",
                                                align_corners=False, antialias=True)
            return y[0].clamp(0, 1).numpy()

        data.resize = bilinear
        try:
            bad = common.within(self.errors())
        finally:
            data.resize = original
        self.assertIn("images", bad)
        self.assertIn("output", bad)

    def test_an_anchor(self):
        net = common.random_model(self.cfg, 11)
        head = copy.deepcopy(net.config.head)
        head.anchor_distances[1] *= 1.02
        net.config.head = head
        bad = common.within(self.errors(net=net))
        self.assertTrue({"terms", "output_grad"} & set(bad), bad)


if __name__ == "__main__":
    unittest.main()
