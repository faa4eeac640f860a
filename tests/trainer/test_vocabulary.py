"""Each vocabulary is defined once: the implementations, the CLI and the HTTP schema agree."""

from __future__ import annotations

import click

from api.cli import main
from api.http.schemas import TrainingRequest
from api.jobs.retrain import DEFAULT_POLICY
from trainer.data import TARGETS as TARGET_CLASSES
from trainer.networks import NETWORKS
from trainer.objectives import LOSSES, make_objective
from trainer.vocabulary import ARCHITECTURES, HEADS, OBJECTIVES, SPLITS, TARGETS


def choices(command: str, option: str) -> list[str]:
    (param,) = [p for p in main.commands[command].params if p.name == option]
    assert isinstance(param.type, click.Choice)
    return list(param.type.choices)


def enum(field: str) -> list[str]:
    return TrainingRequest.model_json_schema()["properties"][field]["enum"]


def test_every_name_has_an_implementation_and_nothing_else_does() -> None:
    assert tuple(NETWORKS) == ARCHITECTURES
    assert tuple(LOSSES) == OBJECTIVES
    assert tuple(TARGET_CLASSES) == TARGETS
    assert all(make_objective(name, 3) is not None for name in OBJECTIVES)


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
    assert choices("evaluate", "split") == list(SPLITS)
