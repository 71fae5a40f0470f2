"""anchordist_torch: a PyTorch twin of the anchordist engine (``../README.md``, "Training at
scale"): the network of a model's ``.cfg`` with the engine's tensor names, the
anchor-distance head and its decoding, the loss term by term, the KITTI-layout data pipeline,
data-parallel training with ``torch.distributed`` and safetensors exchange with the engine.
Parity with the engine is checked by ``python/tests`` against ``anchordist debug dump``."""

from .cfg import HeadConfig, ModelConfig, parse as parse_cfg
from .loss import GroundTruth, ImageTruth, LossWeights, head_loss
from .network import Network, initialise
from .weights import export, load

__all__ = [
    "HeadConfig", "ModelConfig", "parse_cfg", "GroundTruth", "ImageTruth", "LossWeights",
    "head_loss", "Network", "initialise", "export", "load",
]
