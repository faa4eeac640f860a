"""The trainer's names, torch-free: the CLI and the HTTP schemas offer exactly these.

``trainer.networks``, ``trainer.objectives`` and ``trainer.baselines`` key their
implementations by these tuples, so a name without an implementation cannot be offered. The
targets and the evaluation subsets belong to the data: ``dataset.schema.TARGETS`` and
``dataset.vocabulary.EVALUATION_SUBSETS``.
"""

ARCHITECTURES = ("conv1d", "conv2d", "facenet")  # the paper's embedding networks (II.E)
OBJECTIVES = ("triplet", "pairwise", "magnet", "ce")  # three DML losses and the baseline
HEADS = ("frozen", "finetune")  # DML: classifier on frozen embeddings, or then tuned jointly
BASELINES = ("threshold", "trees")  # the protocol's two baseline rows (trainer.baselines)
# What the network sees of a raw window (trainer.inputs): as recorded, every channel less its
# window-start value, or that for τ_J, e, ė while τ_ext keeps its level (less a calibration).
INPUTS = ("raw", "delta", "delta_ext")
CALIBRATION_STRETCH_S = (0.0, 5.0)  # calibrate's default stretch: the run's first 5 s
DEFAULT_INPUTS = "raw"  # the recipe's default (README, Table IV: why this one)
