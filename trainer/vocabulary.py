"""The trainer's names, torch-free: the CLI and the HTTP schemas offer exactly these.

``trainer.networks``, ``trainer.objectives`` and ``trainer.data`` implement one entry for each
name here; a test keeps them in step.
"""

ARCHITECTURES = ("conv1d", "conv2d", "facenet")  # the paper's embedding networks (II.E)
OBJECTIVES = ("triplet", "pairwise", "magnet", "ce")  # three DML losses and the baseline
TARGETS = ("3class", "5class")  # non-contact / intentional / collision, or the five labels
HEADS = ("frozen", "finetune")  # DML: classifier on frozen embeddings, or then tuned jointly
SPLITS = ("test", "train", "all")  # what `evaluate` may score
BASELINES = ("threshold", "trees")  # the protocol's two baseline rows (trainer.baselines)
# What the network sees of a raw window (trainer.inputs): as recorded, every channel less its
# window-start value, or that for τ_J, e, ė while τ_ext keeps its level (less a calibration).
INPUTS = ("raw", "delta", "delta_ext")
CALIBRATION_STRETCH_S = (0.0, 5.0)  # calibrate's default stretch: the run's first 5 s
DEFAULT_INPUTS = "raw"  # the recipe's default (README, Table IV: why this one)
