"""Training objectives: three deep-metric-learning losses and the cross-entropy baseline."""

from .base import Objective
from .cross_entropy import CrossEntropyObjective
from .magnet import MagnetObjective
from .pairwise import PairwiseObjective
from .triplet import TripletObjective

LOSSES = ("triplet", "pairwise", "magnet", "ce")


def make_objective(
    name: str, n_classes: int, seed: int = 0, margin: float = 1.0, squared: bool = False
) -> Objective:
    if name == "triplet":
        return TripletObjective(margin=margin, squared=squared)
    if name == "pairwise":
        return PairwiseObjective()
    if name == "magnet":
        return MagnetObjective(n_classes, seed=seed)
    if name == "ce":
        return CrossEntropyObjective()
    raise ValueError(f"unknown loss {name!r}; choose {', '.join(LOSSES)}")


__all__ = [
    "LOSSES",
    "CrossEntropyObjective",
    "MagnetObjective",
    "Objective",
    "PairwiseObjective",
    "TripletObjective",
    "make_objective",
]
