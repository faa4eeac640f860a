"""Model selection, memory and reproducibility of `trainer.train`, on small synthetic windows.

The windows are random with a class-dependent offset on a few channels, so a network learns
them in an epoch or two; runs are named so that validation is carved by run, as in real data.
"""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys

import numpy as np
import pytest
import torch
from torch.utils._python_dispatch import TorchDispatchMode

import trainer.batches
from trainer.data import Windows, carve_validation
from trainer.errors import TrainerError
from trainer.evaluate import knn_predict, macro_f1, predict
from trainer.train import TrainConfig, knn_f1, train

CLASSES = ("non_contact", "intentional", "collision")


def windows(per_run: dict[str, int], seed: int = 0) -> Windows:
    rng = np.random.default_rng(seed)
    xs, ys, runs = [], [], []
    for run, n in per_run.items():
        y = rng.integers(0, 3, size=n)
        x = rng.normal(size=(n, 28, 28)).astype(np.float32)
        x[:, :, :3] += 1.5 * np.eye(3, dtype=np.float32)[y][:, None, :]
        xs.append(x)
        ys.append(y)
        runs += [run] * n
    return Windows(np.concatenate(xs), np.concatenate(ys), np.array(runs, dtype=object))


def held_out(data: Windows) -> set[str]:
    return set(carve_validation(data)[1].run_ids.tolist())


def test_knn_vote_in_batches_equals_the_whole_distance_matrix():
    g = torch.Generator().manual_seed(0)
    reference, query = torch.randn(40, 6, generator=g), torch.randn(23, 6, generator=g)
    reference_y = torch.randint(0, 3, (40,), generator=g)
    # By hand: every query against every reference at once, five nearest, majority vote.
    expected = []
    for q in query:
        order = sorted(range(40), key=lambda j: float(((q - reference[j]) ** 2).sum()))
        votes = np.bincount(reference_y[order[:5]].numpy(), minlength=3)
        expected.append(int(np.argmax(votes)))
    for batch in (1, 4, 23, 1000):
        got = knn_predict(reference, reference_y, query, 3, k=5, batch=batch)
        assert got.tolist() == expected, batch
    y_val = torch.randint(0, 3, (23,), generator=g)
    whole = macro_f1(y_val.numpy(), np.array(expected))
    assert knn_f1(reference, reference_y, query, y_val, 3, batch=3) == whole


def test_macro_f1_against_its_definition():
    y_true = np.array([0, 0, 0, 1, 1, 2])
    y_pred = np.array([0, 0, 1, 1, 2, 2])
    # class 0: tp 2, 3 true, 2 predicted → 4/5; class 1: tp 1, 2 and 2 → 1/2; class 2: 1, 1, 2 → 2/3
    assert macro_f1(y_true, y_pred) == pytest.approx((4 / 5 + 1 / 2 + 2 / 3) / 3)


def test_macro_f1_scores_only_the_classes_a_fold_has():
    """A fold without collisions (class 2) averages over the classes it holds; a class only
    predicted scores 0 and counts; no windows at all score 0."""
    y_true = np.array([0, 0, 1, 1])
    assert macro_f1(y_true, np.array([0, 0, 1, 1])) == 1.0  # not 2/3: class 2 is not there
    # class 0: tp 1, 2 true, 1 predicted → 2/3; class 1: 2/2 → 1; class 2: predicted only → 0
    assert macro_f1(y_true, np.array([0, 2, 1, 1])) == pytest.approx((2 / 3 + 1 + 0) / 3)
    assert macro_f1(np.array([], dtype=int), np.array([], dtype=int)) == 0.0


def test_macro_f1_is_scikit_learns():
    """The selection score counts F1 itself (importing sklearn.metrics takes a second); it
    must be scikit-learn's macro F1 over the classes present, on any labels."""
    from sklearn.metrics import f1_score

    rng = np.random.default_rng(7)
    for trial in range(300):
        n = int(rng.integers(0, 40))
        true_classes = rng.choice(5, size=int(rng.integers(1, 6)), replace=False)
        pred_classes = rng.choice(5, size=int(rng.integers(1, 6)), replace=False)
        names = np.array([-3, 0, 2, 7, 40]) if trial % 2 else np.array(list("vwxyz"))
        y_true = names[rng.choice(true_classes, size=n)]  # labels with gaps, or strings
        y_pred = names[rng.choice(pred_classes, size=n)]
        present = np.union1d(y_true, y_pred)
        expected = (
            f1_score(y_true, y_pred, labels=present, average="macro", zero_division=0.0)
            if len(present)
            else 0.0
        )
        assert macro_f1(y_true, y_pred) == pytest.approx(expected, abs=1e-12), trial
    with pytest.raises(ValueError, match="5 labels against 1 predictions"):
        macro_f1(np.zeros(5, int), np.zeros(1, int))


class LargestTensor(TorchDispatchMode):
    """Records the largest tensor any torch operation allocates while the mode is on (views
    and ``from_numpy``'s wrapping of the caller's array allocate nothing and are skipped)."""

    def __init__(self) -> None:
        super().__init__()
        self.numel = 0

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        out = func(*args, **(kwargs or {}))
        if func is torch.ops.aten.lift_fresh.default:
            return out
        for t in out if isinstance(out, (tuple, list)) else (out,):
            if isinstance(t, torch.Tensor) and not t._is_view():
                self.numel = max(self.numel, t.numel())
        return out


def test_memory_does_not_grow_with_the_validation_size(monkeypatch):
    names = {"run-a": 1, "run-b": 1, "run-c": 1}
    (val_run,) = held_out(windows(names))
    # So that 200 windows are many batches, for embedding and the k-NN vote alike.
    monkeypatch.setattr(trainer.batches, "EVAL_BATCH", 32)
    config = TrainConfig(epochs=1, min_epochs=1, classifier_epochs=1, threads=1)
    largest = []
    for n_val in (200, 800):
        data = windows({r: (n_val if r == val_run else 100) for r in names})
        assert held_out(data) == {val_run}
        with LargestTensor() as seen:
            train(config, data, CLASSES)
        largest.append(seen.numel)
    # The fit set is the same; four times the validation windows must not need a larger tensor.
    assert largest[1] == largest[0]


def test_validation_runs_come_from_the_data_not_the_seed():
    data = windows({f"run-{i}": 30 for i in range(4)})
    config = TrainConfig(epochs=1, min_epochs=1, classifier_epochs=1, threads=1)
    picked = {train(config, data, CLASSES).validation_runs for config in (config,)}
    for seed in (1, 2, 3):
        other = TrainConfig(epochs=1, min_epochs=1, classifier_epochs=1, threads=1, seed=seed)
        picked.add(train(other, data, CLASSES).validation_runs)
    assert picked == {tuple(sorted(held_out(data)))}


@pytest.mark.parametrize("n_runs", [3, 4, 5, 9, 10, 20])
def test_at_least_two_runs_are_left_to_fit(n_runs):
    data = windows({f"run-{i}": 3 for i in range(n_runs)})
    fit, val = carve_validation(data)
    fit_runs, val_runs = set(fit.run_ids.tolist()), set(val.run_ids.tolist())
    assert len(fit_runs) >= 2 and val_runs and not fit_runs & val_runs
    assert len(val_runs) == min(max(1, round(0.2 * n_runs)), n_runs - 2)


@pytest.mark.parametrize("head", ["frozen", "finetune"])
def test_the_returned_model_is_the_best_on_validation(head):
    data = windows({"run-a": 100, "run-b": 100, "run-c": 100})
    config = TrainConfig(
        epochs=2, min_epochs=2, classifier_epochs=4, finetune_epochs=2, head=head, threads=1
    )
    trained = train(config, data, CLASSES)
    fit, val = carve_validation(data)
    probs, val_emb = predict(trained.model, val.x)
    _, fit_emb = predict(trained.model, fit.x)
    head_f1 = macro_f1(val.y, probs.argmax(axis=1))
    history = trained.history
    best_head = max(history["classifier_val_f1"] + history.get("finetune_val_f1", []))
    assert head_f1 == pytest.approx(best_head)
    if head == "frozen":  # the embedding is the selected epoch's, untouched by the head
        knn = knn_f1(*map(torch.from_numpy, (fit_emb, fit.y, val_emb, val.y)), len(CLASSES))
        assert knn == pytest.approx(max(history["val_f1"]))
    else:
        assert len(history["finetune_val_f1"]) >= 1


def test_unknown_head_is_refused():
    with pytest.raises(TrainerError, match="unknown head 'partial'; choose frozen, finetune"):
        train(TrainConfig(head="partial"), windows({"a": 5, "b": 5, "c": 5}), CLASSES)


def fingerprint(data: Windows, objective: str) -> list[str]:
    """Hashes of the weights and of the test predictions of one seeded training."""
    config = TrainConfig(
        arch="facenet",  # dropout: the network's own randomness must be seeded too
        objective=objective,
        head="finetune",
        epochs=2,
        min_epochs=2,
        classifier_epochs=3,
        finetune_epochs=2,
        seed=7,
        threads=2,
    )
    model = train(config, data, CLASSES).model
    weights = hashlib.sha256()
    for name, value in sorted(model.state_dict().items()):
        weights.update(name.encode() + value.numpy().tobytes())
    probs, _ = predict(model, data.x)
    return [weights.hexdigest(), hashlib.sha256(probs.tobytes()).hexdigest()]


TRAIN_ONCE = """
import json, sys, numpy as np
from tests.trainer.test_selection import Windows, fingerprint
d = np.load(sys.argv[1], allow_pickle=True)
print(json.dumps(fingerprint(Windows(d["x"], d["y"], d["runs"]), sys.argv[2])))
"""


def test_two_trainings_with_one_seed_give_the_same_weights(tmp_path):
    """Once here, after other tests have used every random generator, once in a fresh
    process (as a second run of `contactlab train`): bit-identical weights and predictions."""
    data = windows({"run-a": 80, "run-b": 80, "run-c": 80})
    np.random.rand(3), torch.rand(3)  # state a careless trainer would depend on
    here = fingerprint(data, "triplet")
    np.savez(tmp_path / "w.npz", x=data.x, y=data.y, runs=data.run_ids)
    done = subprocess.run(
        [sys.executable, "-c", TRAIN_ONCE, str(tmp_path / "w.npz"), "triplet"],
        capture_output=True,
        text=True,
        check=True,
    )
    assert json.loads(done.stdout.splitlines()[-1]) == here
    assert fingerprint(data, "magnet") == fingerprint(data, "magnet")  # k-means seeded too


def test_head_is_a_choice_on_the_cli_and_over_http(tmp_path):
    from click.testing import CliRunner
    from pydantic import ValidationError

    from api.cli import main
    from api.http.schemas import TrainingRequest

    args = ["train", "--data-dir", str(tmp_path), "--dataset", "x", "--head", "partial"]
    refused = CliRunner().invoke(main, args)
    assert refused.exit_code == 2
    assert refused.output == "contactlab: error: 'partial' is not one of 'frozen', 'finetune'.\n"
    assert TrainingRequest(dataset="x").head == TrainConfig().head == "finetune"
    assert TrainingRequest(dataset="x", head="frozen").head == "frozen"
    with pytest.raises(ValidationError, match="Input should be 'frozen' or 'finetune'"):
        TrainingRequest(dataset="x", head="partial")
