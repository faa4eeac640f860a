"""``NAME@VERSION`` references: what the CLI's ``--model`` and the detect socket take."""

from __future__ import annotations

import pytest

from trainer.errors import TrainerError
from trainer.model_ref import CHAMPION, MODEL_VERSION_MAX, ModelRef


def test_a_name_alone_or_at_champion_is_the_champion():
    assert ModelRef.parse("contact-3class") == ModelRef("contact-3class", None, CHAMPION)
    assert ModelRef.parse("contact-3class@champion") == ModelRef("contact-3class", None, CHAMPION)
    assert ModelRef.parse(f"m@{MODEL_VERSION_MAX}") == ModelRef("m", MODEL_VERSION_MAX)


@pytest.mark.parametrize(
    "text",
    ["@3", "m@v3", "m@-1", "m@0", "m@²", f"m@{MODEL_VERSION_MAX + 1}", "m@" + "9" * 30],
)
def test_a_version_no_registry_can_hold_is_refused_by_name(text):
    # "²" passes str.isdigit and then fails int(); a number past the 32-bit column used to reach
    # MLflow and come back as a registry outage.
    with pytest.raises(TrainerError, match="bad model"):
        ModelRef.parse(text)
