"""Embedding networks of the paper (II.E) and the classifier on their output."""

from torch import nn

from ..vocabulary import ARCHITECTURES
from .base import EMBEDDING_DIM
from .classifier import Classifier
from .conv1d import Conv1DNet
from .conv2d import Conv2DNet
from .facenet import FaceNet

# One network per name of the vocabulary, in its order.
NETWORKS: dict[str, type[nn.Module]] = dict(
    zip(ARCHITECTURES, (Conv1DNet, Conv2DNet, FaceNet), strict=True)
)

__all__ = ["EMBEDDING_DIM", "NETWORKS", "Classifier", "Conv1DNet", "Conv2DNet", "FaceNet"]
