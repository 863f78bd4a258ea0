"""MBPO's dynamics model: an ensemble of probabilistic networks predicting (Δs, r).

Each member maps standardized (s, a) to a diagonal Gaussian over (s' - s, r) with learned
soft bounds on the log-variance (Chua et al., 2018; Janner et al., 2019). Members are
trained together as one batched network (weights of shape (E, in, out)), each on its own
bootstrap order of the data, with early stopping on a held-out split; the ``n_elites``
members with the lowest held-out error are the ones rollouts sample from.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass
from typing import cast

import numpy as np
import torch as th
from torch import nn


class EnsembleLinear(nn.Module):
    """E independent affine layers applied in one batched matmul: (E, B, in) -> (E, B, out)."""

    def __init__(self, members: int, fan_in: int, fan_out: int) -> None:
        super().__init__()
        self.weight = nn.Parameter(th.empty(members, fan_in, fan_out))
        self.bias = nn.Parameter(th.zeros(members, 1, fan_out))
        std = 1.0 / (2.0 * np.sqrt(fan_in))  # truncated-normal init of the MBPO code
        nn.init.trunc_normal_(self.weight, std=std, a=-2 * std, b=2 * std)

    def forward(self, x: th.Tensor) -> th.Tensor:
        return th.baddbmm(self.bias, x, self.weight)


@dataclass
class FitResult:
    validation_mse: float  # mean over the elites, on standardized-input held-out data
    epochs: int
    seconds: float
    samples: int


class GaussianEnsemble(nn.Module):
    """``members`` networks with ``hidden`` units (swish), ``n_elites`` used for prediction.

    :param obs_dim, act_dim: sizes of s and a; the output is (Δs, r).
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        *,
        members: int = 7,
        n_elites: int = 5,
        hidden: tuple[int, ...] = (200, 200, 200, 200, 200),
        learning_rate: float = 1e-3,
        weight_decay: float = 5e-5,
        seed: int = 0,
    ) -> None:
        super().__init__()
        if not 1 <= n_elites <= members:
            raise ValueError(f"n_elites must lie in 1..members ({members}), got {n_elites}")
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.members, self.n_elites = members, n_elites
        self.out_dim = obs_dim + 1
        sizes = [obs_dim + act_dim, *hidden]
        self.hidden = nn.ModuleList(
            EnsembleLinear(members, a, b) for a, b in itertools.pairwise(sizes)
        )
        self.head = EnsembleLinear(members, sizes[-1], 2 * self.out_dim)
        self.max_logvar = nn.Parameter(th.full((1, 1, self.out_dim), 0.5))
        self.min_logvar = nn.Parameter(th.full((1, 1, self.out_dim), -10.0))
        self.register_buffer("input_mean", th.zeros(obs_dim + act_dim))
        self.register_buffer("input_std", th.ones(obs_dim + act_dim))
        self.elites = np.arange(n_elites)
        self.rng = np.random.default_rng(seed)
        th.manual_seed(seed)
        self.optimizer = th.optim.Adam(self.parameters(), lr=learning_rate)
        self.weight_decay = weight_decay

    # ------------------------------------------------------------------ the network
    def forward(self, inputs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """Mean and log-variance, (E, B, out), of standardized ``inputs`` (E, B, in)."""
        x = inputs
        for layer in self.hidden:
            x = nn.functional.silu(layer(x))  # swish
        mean, logvar = self.head(x).chunk(2, dim=-1)
        logvar = self.max_logvar - nn.functional.softplus(self.max_logvar - logvar)
        logvar = self.min_logvar + nn.functional.softplus(logvar - self.min_logvar)
        return mean, logvar

    def _standardize(self, obs: np.ndarray, actions: np.ndarray) -> th.Tensor:
        x = th.as_tensor(np.concatenate([obs, actions], axis=-1), dtype=th.float32)
        return (x - self.input_mean) / self.input_std

    # ------------------------------------------------------------------ training
    def fit(
        self,
        obs: np.ndarray,
        actions: np.ndarray,
        next_obs: np.ndarray,
        rewards: np.ndarray,
        *,
        holdout: float = 0.2,
        max_holdout: int = 5000,
        batch_size: int = 256,
        patience: int = 5,
        max_epochs: int | None = None,
    ) -> FitResult:
        """Train until no member improves its held-out MSE by 1% for ``patience`` epochs;
        keep each member's best weights, pick the elites."""
        start = time.perf_counter()
        n = len(obs)
        if n < 2:
            raise ValueError(f"fit: need at least 2 transitions, got {n}")
        targets = np.concatenate([next_obs - obs, np.reshape(rewards, (-1, 1))], axis=1)
        inputs = np.concatenate([obs, actions], axis=1)
        self.input_mean = th.as_tensor(inputs.mean(axis=0), dtype=th.float32)
        self.input_std = th.as_tensor(np.maximum(inputs.std(axis=0), 1e-6), dtype=th.float32)
        order = self.rng.permutation(n)
        n_hold = min(max(1, int(n * holdout)), max_holdout, n - 1)
        hold, train = order[:n_hold], order[n_hold:]
        x = self._standardize(obs, actions)
        y = th.as_tensor(targets, dtype=th.float32)
        x_hold = x[hold].expand(self.members, -1, -1)
        y_hold = y[hold].expand(self.members, -1, -1)
        best = np.full(self.members, np.inf)
        best_state = {k: v.clone() for k, v in self.state_dict().items()}
        epochs, since_improved = 0, 0
        while since_improved < patience and (max_epochs is None or epochs < max_epochs):
            # each member sees the training split in its own order (bootstrap-free MBPO)
            idx = np.stack([self.rng.permutation(train) for _ in range(self.members)])
            for lo in range(0, len(train), batch_size):
                batch = th.as_tensor(idx[:, lo : lo + batch_size])
                self._step(x[batch], y[batch])
            epochs += 1
            with th.no_grad():
                mean, _ = self(x_hold)
                mse = ((mean - y_hold) ** 2).mean(dim=(1, 2)).numpy()
            improved = (best - mse) / np.where(np.isfinite(best), np.abs(best), 1.0) > 0.01
            if improved.any():
                since_improved = 0
                for member in np.flatnonzero(improved):
                    best[member] = mse[member]
                    self._keep_member(best_state, int(member))
            else:
                since_improved += 1
        self.load_state_dict(best_state)
        self.elites = np.argsort(best)[: self.n_elites]
        return FitResult(float(best[self.elites].mean()), epochs, time.perf_counter() - start, n)

    def _step(self, x: th.Tensor, y: th.Tensor) -> None:
        mean, logvar = self(x)
        inv_var = th.exp(-logvar)
        nll = (((mean - y) ** 2) * inv_var + logvar).mean(dim=(1, 2)).sum()
        bounds = 0.01 * (self.max_logvar.sum() - self.min_logvar.sum())
        weights = [cast(EnsembleLinear, layer).weight for layer in self.hidden]
        decay = self.weight_decay * sum(((w**2).sum() for w in weights), start=th.zeros(()))
        loss = nll + bounds + decay
        self.optimizer.zero_grad()
        loss.backward()
        self.optimizer.step()

    def _keep_member(self, state: dict[str, th.Tensor], member: int) -> None:
        """Copy one member's slice of every ensemble weight into ``state``."""
        for key, value in self.state_dict().items():
            if value.dim() == 3 and value.shape[0] == self.members:
                state[key][member] = value[member].detach().clone()
            elif key in ("max_logvar", "min_logvar"):
                state[key] = value.detach().clone()
            elif key.startswith("input_"):
                state[key] = value.detach().clone()

    # ------------------------------------------------------------------ prediction
    @th.no_grad()
    def sample(self, obs: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(s', r) for each row: a random elite's Gaussian sample of (Δs, r)."""
        x = self._standardize(obs, actions).expand(self.members, -1, -1)
        mean, logvar = self(x)
        draw = mean + th.randn_like(mean) * th.exp(0.5 * logvar)
        pick = th.as_tensor(self.rng.choice(self.elites, size=len(obs)))
        out = draw[pick, th.arange(len(obs))].numpy()
        return obs + out[:, : self.obs_dim], out[:, self.obs_dim]

    @th.no_grad()
    def mean_prediction(
        self, obs: np.ndarray, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(s', r) from the mean of the elites' means (for checks and diagnostics)."""
        x = self._standardize(obs, actions).expand(self.members, -1, -1)
        mean, _ = self(x)
        out = mean[th.as_tensor(self.elites)].mean(dim=0).numpy()
        return obs + out[:, : self.obs_dim], out[:, self.obs_dim]
