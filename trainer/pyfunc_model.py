"""The MLflow pyfunc flavour of a contact model, logged as code ("models from code").

MLflow copies this file into the model, so ``mlflow.pyfunc.load_model`` needs torch, numpy
and pandas but not contactlab. Input: (n, 784) float32 windows, each row-major (time,
channel), as HTTP ``/predict`` takes. Output: a DataFrame with one probability column per
class name, in the model's class order, and ``predicted``, the most probable class name.
It runs the TorchScript deployable stored with it as the ``torchscript`` artifact.
"""

import json

import mlflow
import numpy as np
import pandas as pd
import torch
from mlflow.pyfunc.model import PythonModel, PythonModelContext

META = "contactlab.json"  # the TorchScript extra file (trainer.export.META)


class ContactModel(PythonModel):
    def load_context(self, context: PythonModelContext) -> None:
        extra = {META: ""}
        path = context.artifacts["torchscript"]
        self.module = torch.jit.load(path, map_location="cpu", _extra_files=extra).eval()
        meta = json.loads(extra[META])
        self.classes = list(meta["classes"])
        self.samples = int(meta["window"]["samples"])

    # No type hints, hence the ignore: MLflow would read them as an input schema; the
    # signature is the schema.
    def predict(self, context, model_input, params=None):  # type: ignore[no-untyped-def]
        x = np.asarray(model_input, dtype=np.float32)
        with torch.no_grad():
            probs = self.module(torch.from_numpy(x.reshape(len(x), self.samples, -1))).numpy()
        frame = pd.DataFrame(probs, columns=self.classes)
        frame["predicted"] = [self.classes[i] for i in probs.argmax(axis=1)]
        return frame


mlflow.models.set_model(ContactModel())
