"""Each vocabulary is defined once: the implementations, the CLI and the HTTP schema agree."""

from __future__ import annotations

import click
import pytest
import torch

from api.cli import main
from api.http.schemas import TrainingRequest
from api.jobs.retrain import DEFAULT_POLICY
from dataset.schema import TARGET_CLASSES, TARGETS
from dataset.vocabulary import EVALUATION_SUBSETS, SPLIT_METHODS
from trainer.networks import NETWORKS
from trainer.objectives import (
    CrossEntropyObjective,
    MagnetObjective,
    PairwiseObjective,
    TripletObjective,
    make_objective,
)
from trainer.vocabulary import ARCHITECTURES, HEADS, OBJECTIVES


def choices(command: str, option: str) -> list[str]:
    (param,) = [p for p in main.commands[command].params if p.name == option]
    assert isinstance(param.type, click.Choice)
    return list(param.type.choices)


def enum(field: str) -> list[str]:
    return TrainingRequest.model_json_schema()["properties"][field]["enum"]


def test_every_name_has_an_implementation_and_nothing_else_does() -> None:
    assert tuple(NETWORKS) == ARCHITECTURES
    assert len(set(NETWORKS.values())) == len(ARCHITECTURES)  # a network of its own each
    assert tuple(TARGET_CLASSES) == TARGETS


# The paper's objective (II.F-II.H) each name stands for.
IMPLEMENTS = {
    "triplet": TripletObjective,
    "pairwise": PairwiseObjective,
    "magnet": MagnetObjective,
    "ce": CrossEntropyObjective,
}


@pytest.mark.parametrize("name", OBJECTIVES)
def test_each_objective_name_builds_its_loss_and_the_loss_trains(name: str) -> None:
    """The name builds its own objective, whose loss on a batch of three classes is a finite
    scalar with a gradient for every input."""
    objective = make_objective(name, 3, seed=1)
    assert type(objective) is IMPLEMENTS[name]
    g = torch.Generator().manual_seed(0)
    # Cross-entropy takes the classifier's logits (three), the DML losses 64-d embeddings.
    inputs = torch.randn(24, 3 if objective.joint_classifier else 64, generator=g)
    inputs.requires_grad_(True)
    labels = torch.arange(24) % 3
    loss = objective(inputs, labels)
    assert loss.dim() == 0 and torch.isfinite(loss) and loss.item() > 0
    loss.backward()
    assert inputs.grad is not None and torch.isfinite(inputs.grad).all()
    assert inputs.grad.abs().sum() > 0


def test_an_unknown_objective_is_refused_with_the_names() -> None:
    expected = "unknown loss 'arcface'; choose triplet, pairwise, magnet, ce$"
    with pytest.raises(ValueError, match=expected):
        make_objective("arcface", 3)


def test_the_cli_and_the_http_schema_offer_exactly_the_vocabulary() -> None:
    for option, names in (("arch", ARCHITECTURES), ("loss", OBJECTIVES), ("target", TARGETS)):
        assert choices("train", option) == list(names) == enum(option)
    assert choices("train", "head") == list(HEADS) == enum("head")
    assert DEFAULT_POLICY["arch"] in ARCHITECTURES and DEFAULT_POLICY["loss"] in OBJECTIVES
    assert DEFAULT_POLICY["target"] in TARGETS


def test_the_simulate_command_offers_the_simulators_formats_and_robots() -> None:
    from ingest.simulate import FORMATS, ROBOTS

    assert choices("simulate", "fmt") == list(FORMATS)
    assert choices("simulate", "robot") == list(ROBOTS)
    assert choices("evaluate", "split") == list(EVALUATION_SUBSETS)


def test_the_dataset_build_command_and_body_offer_exactly_the_split_methods() -> None:
    from api.http.schemas import DatasetBuild

    (build,) = [
        p for p in main.commands["dataset"].commands["build"].params if p.name == "split_method"
    ]
    assert isinstance(build.type, click.Choice)
    assert list(build.type.choices) == list(SPLIT_METHODS)
    assert DatasetBuild.model_json_schema()["properties"]["split"]["enum"] == list(SPLIT_METHODS)


def test_a_recipe_is_recorded_with_its_objective_under_loss_and_read_back_whole() -> None:
    from trainer.train import TrainConfig

    config = TrainConfig(arch="facenet", objective="magnet", target="5class", threads=1)
    params = config.params()
    assert "objective" not in params
    assert (params["arch"], params["loss"], params["target"]) == ("facenet", "magnet", "5class")
    assert TrainConfig.from_params(params) == config
    assert TrainConfig.from_params({"loss": "ce"}).objective == "ce"  # a stored job's recipe


def test_the_recipe_record_names_every_field_of_the_config() -> None:
    from trainer.records import Recipe
    from trainer.train import TrainConfig

    assert set(TrainConfig(threads=1).params()) == Recipe.__required_keys__
