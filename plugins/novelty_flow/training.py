"""Maximum-likelihood training of a masked autoregressive flow with early stopping.

The flow is zuko's MAF with affine autoregressive layers: its log-density is
one parallel pass (x -> base noise), which is what scoring needs; only
sampling is sequential, and novelty never samples.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field

import numpy as np
import torch
import zuko


@dataclass(frozen=True)
class FlowConfig:
    """Architecture and optimisation settings (see ``FlowParams`` for their meaning)."""

    transforms: int = 3
    hidden_features: int = 64
    hidden_layers: int = 2
    learning_rate: float = 3e-3
    batch_size: int = 512
    max_steps: int = 1000
    patience: int = 5


@dataclass
class TrainingLog:
    """Per-epoch mean negative log-likelihoods and the epoch whose weights were kept."""

    train_nll: list[float] = field(default_factory=list)
    val_nll: list[float] = field(default_factory=list)
    best_epoch: int = 0
    steps: int = 0

    @property
    def epochs(self) -> int:
        return len(self.train_nll)


def make_flow(dim: int, config: FlowConfig) -> zuko.flows.MAF:
    """An untrained MAF; its initial weights come from torch's current random state."""
    hidden = (config.hidden_features,) * config.hidden_layers
    return zuko.flows.MAF(dim, transforms=config.transforms, hidden_features=hidden)


def mean_nll(flow: zuko.flows.MAF, data: torch.Tensor, batch_size: int = 4096) -> float:
    """Mean negative log-likelihood of ``data`` under ``flow``, without gradients."""
    total = 0.0
    with torch.inference_mode():
        dist = flow()
        for i in range(0, data.shape[0], batch_size):
            total += float(-dist.log_prob(data[i : i + batch_size]).sum())
    return total / data.shape[0]


def train_flow(
    train: np.ndarray, val: np.ndarray, config: FlowConfig, seed: int
) -> tuple[zuko.flows.MAF, TrainingLog]:
    """Fit a flow to ``train`` ``(n, d)``, stopping when the ``val`` NLL stops improving.

    The budget is counted in optimisation steps, not epochs, so that the fit
    time is bounded whatever the pool size: a small pool gets many epochs, a
    large one few. The validation NLL is measured after every epoch (and
    after the last, possibly partial, one); training stops after
    ``patience`` epochs without improvement or after ``max_steps`` steps.

    Returns the flow with the weights of its best validation epoch (in eval
    mode) and the training log. Weights and batch order depend only on
    ``seed``: the global torch random state is forked and restored, so
    training neither reads nor changes it.
    """
    x_train = torch.from_numpy(np.ascontiguousarray(train, dtype=np.float32))
    x_val = torch.from_numpy(np.ascontiguousarray(val, dtype=np.float32))
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)  # weight initialisation inside zuko uses the global state
        flow = make_flow(x_train.shape[1], config)
    shuffle = torch.Generator().manual_seed(seed)
    optimiser = torch.optim.Adam(flow.parameters(), lr=config.learning_rate)

    log = TrainingLog()
    best_val, best_state, stale = float("inf"), copy.deepcopy(flow.state_dict()), 0
    while log.steps < config.max_steps and stale < config.patience:
        flow.train()
        order = torch.randperm(x_train.shape[0], generator=shuffle)
        total, seen = 0.0, 0
        for i in range(0, x_train.shape[0], config.batch_size):
            batch = x_train[order[i : i + config.batch_size]]
            loss = -flow().log_prob(batch).mean()
            optimiser.zero_grad(set_to_none=True)
            loss.backward()
            optimiser.step()
            total += float(loss.detach()) * batch.shape[0]
            seen += batch.shape[0]
            log.steps += 1
            if log.steps >= config.max_steps:
                break
        flow.eval()
        val_nll = mean_nll(flow, x_val)
        log.train_nll.append(total / seen)
        log.val_nll.append(val_nll)
        if val_nll < best_val:  # a NaN (diverged) epoch never counts as better
            best_val, best_state, stale = val_nll, copy.deepcopy(flow.state_dict()), 0
            log.best_epoch = log.epochs - 1
        else:
            stale += 1
    flow.load_state_dict(best_state)
    flow.eval()
    return flow, log
