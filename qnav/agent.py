"""The Nav-Q / NavA2C agent: feature encoder, LSTM, actor, and a quantum or classical critic.

    grid --CNN--> features --+
    scalars (prev reward, speed, prev action) --+--> LSTMCell --> h_t --> actor  -> 3 logits
                                                                    \\--> critic -> V(h_t)

The critic's gradient flows into the LSTM and the encoder, as in the paper's architecture.

``actor_input="hidden+features"`` (not the paper's) feeds the actor the step's CNN features and scalars
beside ``h_t``; the critic still reads ``h_t`` only (its input is bounded by the qubits, the actor's is not).
"""

from __future__ import annotations

import torch
from torch import nn

from .critic import ClassicalCritic, QuantumCritic

NUM_ACTIONS = 3
ACTOR_INPUTS = ("hidden", "hidden+features")


class FeatureEncoder(nn.Module):
    """A small CNN over the bird's-eye "car intention" grid ``[B, C, H, W]``."""

    def __init__(self, grid_shape: tuple[int, int, int], out_dim: int = 32):
        super().__init__()
        c, h, w = grid_shape
        self.conv = nn.Sequential(
            nn.Conv2d(c, 16, kernel_size=5, stride=2, padding=2),
            nn.ReLU(),
            nn.Conv2d(16, 32, kernel_size=3, stride=2, padding=1),
            nn.ReLU(),
            nn.Conv2d(32, 32, kernel_size=3, stride=2, padding=1),
            nn.ReLU(),
            nn.Flatten(),
        )
        with torch.no_grad():
            flat = self.conv(torch.zeros(1, c, h, w)).shape[1]
        self.head = nn.Sequential(nn.Linear(flat, out_dim), nn.LayerNorm(out_dim), nn.ReLU())

    def forward(self, grid: torch.Tensor) -> torch.Tensor:
        return self.head(self.conv(grid))


class Actor(nn.Module):
    """``Linear(h, 64) -> LayerNorm -> ReLU -> Linear(64, 3)``: logits for accelerate, maintain, decelerate."""

    def __init__(self, latent_dim: int, width: int = 64):
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(latent_dim, width), nn.LayerNorm(width), nn.ReLU(), nn.Linear(width, NUM_ACTIONS)
        )

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        return self.net(h)


class Agent(nn.Module):
    """``critic=None`` builds the actor part only (evaluation drives with the actor alone)."""

    def __init__(
        self,
        grid_shape,
        num_scalars: int,
        latent_dim: int,
        critic: nn.Module | None,
        feature_dim: int = 32,
        actor_input: str = "hidden",
    ):
        super().__init__()
        if critic is not None and not isinstance(critic, (QuantumCritic, ClassicalCritic)):
            raise TypeError(f"critic must be a QuantumCritic, ClassicalCritic or None, got {type(critic).__name__}")
        if actor_input not in ACTOR_INPUTS:
            raise ValueError(f"actor_input {actor_input!r} is not one of {ACTOR_INPUTS}")
        self.latent_dim = latent_dim
        self.actor_input = actor_input
        self.encoder = FeatureEncoder(tuple(grid_shape), feature_dim)
        self.lstm = nn.LSTMCell(feature_dim + num_scalars, latent_dim)
        extra = feature_dim + num_scalars if actor_input == "hidden+features" else 0
        self.actor = Actor(latent_dim + extra)
        self.critic = critic

    def _logits(self, h: torch.Tensor, features: torch.Tensor) -> torch.Tensor:
        if self.actor_input == "hidden+features":
            return self.actor(torch.cat([h, features], dim=1))
        return self.actor(h)

    def initial_state(self, batch: int = 1):
        zeros = torch.zeros(batch, self.latent_dim, dtype=self.lstm.weight_hh.dtype)
        return zeros, zeros.clone()

    def step(self, grid: torch.Tensor, scalars: torch.Tensor, state):
        """One time step for a batch of environments: ``(logits, h, new_state)``."""
        features = torch.cat([self.encoder(grid), scalars], dim=1)
        h, c = self.lstm(features, state)
        return self._logits(h, features), h, (h, c)

    def unroll(self, grids: torch.Tensor, scalars: torch.Tensor):
        """Replay one episode ``[T, ...]``: ``(logits [T, 3], h [T, latent])`` (see :meth:`unroll_episodes`)."""
        return self.unroll_episodes([grids], [scalars])

    def unroll_episodes(self, grids: list[torch.Tensor], scalars: list[torch.Tensor]):
        """Replay episodes ``grids[i] [T_i, ...]``: the encoder runs on each episode's grids in one batch
        (one batch of all episodes' grids was slower from 8 episodes on: its activations no longer fit
        the CPU caches), the LSTM steps through time once for all episodes (batch = episodes; an
        episode that has ended is padded with zeros, and its padded steps are dropped). Returns
        ``(logits, h)`` with the steps of all episodes concatenated in order: ``[sum T_i, 3]`` and
        ``[sum T_i, latent]``."""
        lengths = [len(g) for g in grids]
        features = torch.cat([torch.cat([self.encoder(g) for g in grids]), torch.cat(scalars)], dim=1)
        per_episode = features.split(lengths)
        # time-major and padded: [T_max, episodes, features]
        padded = torch.nn.utils.rnn.pad_sequence(per_episode) if len(lengths) > 1 else per_episode[0][:, None]
        state = self.initial_state(len(lengths))
        hs = []
        for t in range(padded.shape[0]):
            state = self.lstm(padded[t], state)
            hs.append(state[0])
        steps = torch.stack(hs)  # [T_max, episodes, latent]
        h = torch.cat([steps[:n, i] for i, n in enumerate(lengths)])
        return self._logits(h, features), h
