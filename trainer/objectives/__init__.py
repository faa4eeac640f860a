"""Training objectives: three deep-metric-learning losses and the cross-entropy baseline."""

from collections.abc import Callable

from ..vocabulary import OBJECTIVES
from .base import Objective
from .cross_entropy import CrossEntropyObjective
from .magnet import MagnetObjective
from .pairwise import PairwiseObjective
from .triplet import TripletObjective

# Each objective from what a recipe may set: (classes, seed, triplet margin, squared distances).
_Builder = Callable[[int, int, float, bool], Objective]
_BUILDERS: dict[str, _Builder] = dict(
    zip(
        OBJECTIVES,
        (
            lambda n, seed, margin, squared: TripletObjective(margin=margin, squared=squared),
            lambda n, seed, margin, squared: PairwiseObjective(),
            lambda n, seed, margin, squared: MagnetObjective(n, seed=seed),
            lambda n, seed, margin, squared: CrossEntropyObjective(),
        ),
        strict=True,
    )
)


def make_objective(
    name: str, n_classes: int, seed: int = 0, margin: float = 1.0, squared: bool = False
) -> Objective:
    if name not in _BUILDERS:
        raise ValueError(f"unknown loss {name!r}; choose {', '.join(OBJECTIVES)}")
    return _BUILDERS[name](n_classes, seed, margin, squared)


__all__ = [
    "CrossEntropyObjective",
    "MagnetObjective",
    "Objective",
    "PairwiseObjective",
    "TripletObjective",
    "make_objective",
]
