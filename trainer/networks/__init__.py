"""Embedding networks of the paper (II.E) and the classifier on their output."""

from torch import nn

from .base import EMBEDDING_DIM
from .classifier import Classifier
from .conv1d import Conv1DNet
from .conv2d import Conv2DNet
from .facenet import FaceNet

NETWORKS: dict[str, type[nn.Module]] = {
    "conv1d": Conv1DNet,
    "conv2d": Conv2DNet,
    "facenet": FaceNet,
}

__all__ = ["EMBEDDING_DIM", "NETWORKS", "Classifier", "Conv1DNet", "Conv2DNet", "FaceNet"]
