"""The onboard model on the wire (`trainer.model`): one .npz that any numpy can read.

It holds `OnboardModel.to_arrays()`, plus `trained_on` (the samples this version has learnt, so a reader
knows which samples it includes whatever order the blob and the state frames arrive in) and the domain
it normalises over (`domain_alpha`, `domain_u`: a reader on another domain must refuse it).
"""

from __future__ import annotations

import io
from typing import NamedTuple

import numpy as np

from .rbf import OnboardModel


class ModelBlob(NamedTuple):
    model: OnboardModel
    trained_on: int
    alpha: tuple[float, float]  # the domain the inputs are normalised over
    u: tuple[float, float]


def pack_model(model: OnboardModel, trained_on: int, alpha: tuple[float, float], u: tuple[float, float]) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, trained_on=np.int64(trained_on), domain_alpha=np.array(alpha), domain_u=np.array(u),
             **model.to_arrays())
    return buf.getvalue()


def unpack_model(data: bytes) -> ModelBlob:
    with np.load(io.BytesIO(data)) as blob:
        arrays = dict(blob)
    alpha, u = tuple(arrays.pop("domain_alpha").tolist()), tuple(arrays.pop("domain_u").tolist())
    trained_on = int(arrays.pop("trained_on"))
    return ModelBlob(OnboardModel.from_arrays(arrays), trained_on, alpha, u)
