"""The closed sets a dataset version is built and read with, each named once.

"Split" alone names three different things, so none of them is called that here:
``SPLIT_METHODS`` is how a build divides windows, ``SPLIT_NAMES`` the part of a version a
window belongs to, ``EVALUATION_SUBSETS`` what ``evaluate`` may score. The CLI's choices and
the HTTP schema's Literals are made from these tuples. (The labels, the training classes and
the targets made of them sit beside the window schema, in ``dataset.schema``, whose label
field records them.)
"""

__all__ = [
    "EVALUATION_SUBSETS",
    "POLICIES",
    "SPLIT_METHODS",
    "SPLIT_NAMES",
]

# How a build assigns windows to the split names: whole runs (the default, no run on both
# sides), or random windows as in the paper.
SPLIT_METHODS = ("run", "random")
# The two parts of every dataset version, in the order manifests count them.
SPLIT_NAMES = ("train", "test")
# What a registered model may be scored on: one part of a version, or all of it.
EVALUATION_SUBSETS = ("test", "train", "all")
# How a window gets its label from intervals (``dataset.window_labels``).
POLICIES = ("majority", "causal")
