"""The champion gate: does a new model beat the champion on the same test windows?

Two accuracies on one test split differ by seed noise alone (±0.05 on the project's data), so
comparing them promotes at random. The gate pairs the two models' predictions window by window
and runs an exact McNemar test: of the windows where exactly one model is right, the new one
must be right on significantly more (two-sided binomial test at ``ALPHA``). It must also raise
no more false alarms on non-contact windows (class 0) than the champion: a contact alarm where
there is none stops the robot, so trading those for accuracy elsewhere is not an improvement.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from fractions import Fraction
from typing import cast

import numpy as np

from .records import ComparisonRecord

ALPHA = 0.05
NON_CONTACT = 0  # the class index of non_contact in every target


@dataclass(frozen=True)
class Comparison:
    """The new version against the champion on the same test windows, and the decision."""

    champion_version: int
    windows: int
    accuracy: float
    champion_accuracy: float
    new_only_correct: int  # b: windows the new version gets right and the champion wrong
    champion_only_correct: int  # c: the reverse
    p_value: float
    false_alarms: int  # non-contact windows the new version calls a contact
    champion_false_alarms: int
    promote: bool
    reason: str

    def as_dict(self) -> ComparisonRecord:
        return cast(ComparisonRecord, asdict(self))  # a test keeps the two alike


def mcnemar_exact(b: int, c: int) -> float:
    """Exact two-sided McNemar p: twice the smaller tail of Bin(b + c, 1/2), at most 1, in
    integers (as scipy's binomtest at 1/2 gives it, without importing scipy.stats: seconds)."""
    n = b + c
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, i) for i in range(min(b, c) + 1))
    return min(1.0, float(Fraction(2 * tail, 2**n)))


def compare(
    y_true: np.ndarray,
    new_pred: np.ndarray,
    champion_pred: np.ndarray,
    champion_version: int,
    alpha: float = ALPHA,
) -> Comparison:
    """Promote only if the new version is significantly better and raises no more false alarms."""
    y_true, new_pred, champion_pred = (np.asarray(a) for a in (y_true, new_pred, champion_pred))
    if not (len(y_true) == len(new_pred) == len(champion_pred)) or len(y_true) == 0:
        raise ValueError("the gate needs both models' predictions on the same, non-empty windows")
    new_right, champion_right = new_pred == y_true, champion_pred == y_true
    b = int((new_right & ~champion_right).sum())
    c = int((~new_right & champion_right).sum())
    p = mcnemar_exact(b, c)
    negatives = y_true == NON_CONTACT
    alarms = int((negatives & (new_pred != NON_CONTACT)).sum())
    champion_alarms = int((negatives & (champion_pred != NON_CONTACT)).sum())
    test = f"McNemar b={b} c={c} p={p:.4g}"
    if alarms > champion_alarms:
        promote, reason = (
            False,
            (
                f"kept v{champion_version}: {alarms} non-contact false alarms vs the champion's "
                f"{champion_alarms} ({test})"
            ),
        )
    elif b > c and p < alpha:
        promote, reason = True, f"better than v{champion_version}: {test} < {alpha}"
    elif b > c:
        promote, reason = False, f"kept v{champion_version}: not significantly better ({test})"
    else:
        promote, reason = False, f"kept v{champion_version}: not better ({test})"
    n = len(y_true)
    return Comparison(
        champion_version=champion_version,
        windows=n,
        accuracy=float(new_right.sum() / n),
        champion_accuracy=float(champion_right.sum() / n),
        new_only_correct=b,
        champion_only_correct=c,
        p_value=p,
        false_alarms=alarms,
        champion_false_alarms=champion_alarms,
        promote=promote,
        reason=reason,
    )
