"""Which training scene each episode plays.

``uniform`` (the paper's setting and the default) draws every scene of the training grid with equal
probability. Under it, the scenes that need yielding are rare: the 42 of the 615 training scenes in
which a 50 km/h cruise collides are 6.8 % of the episodes (``qnav.envs.yield_required``), and an agent
that has found the limiter meets one about every 15 episodes.

``failures`` prioritises the scenes the agent currently fails, in the spirit of prioritized level
replay (Jiang, Grefenstette and Rocktäschel, "Prioritized Level Replay", ICML 2021), with a simpler
score: a scene's last attempt did or did not reach the goal. With probability ``failure_fraction`` an
episode replays a scene drawn uniformly from those whose latest attempt failed (collision or timeout);
otherwise, or while no scene has failed, it draws from the whole grid. Scenes never played count as
not failed, so the uniform draws keep discovering the grid.

``plr`` is closer to prioritized level replay itself. A scene's score is its failure rate over its
last ``replay_window`` attempts (PLR scores a level by a running average over its recent episodes, not
by the last one), so a scene the agent has just started to pass stays in the replay set for a few more
attempts instead of leaving it after one success. With probability ``failure_fraction`` an episode
replays a scene played before, drawn from PLR's mixture ``(1 - rho) P_S + rho P_C``: ``P_S`` proportional
to the score (PLR's "power" prioritisation with temperature 1), ``P_C`` proportional to the staleness,
the number of recorded episodes since the scene was last played (PLR's staleness term, ``rho =
replay_staleness``, 0.1 in the paper). While no played scene has a positive score it draws from the
whole grid, as ``failures`` does.

Evaluation never uses the sampler: it always plays the full grids.
"""

from __future__ import annotations

import numpy as np

SCENE_SAMPLING = ("uniform", "failures", "plr")


class SceneSampler:
    """Draws scene indices from ``rng`` and remembers each scene's last outcome.

    In ``uniform`` mode a draw is exactly ``rng.integers(num_scenes)``, the stream of the trainer
    before this module existed, so runs and their resumes are unchanged.
    """

    def __init__(
        self,
        num_scenes: int,
        rng: np.random.Generator,
        mode: str = "uniform",
        failure_fraction: float = 0.5,
        replay_window: int = 4,
        replay_staleness: float = 0.1,
    ):
        if mode not in SCENE_SAMPLING:
            raise ValueError(f"scene sampling {mode!r} is not one of {SCENE_SAMPLING}")
        if not 0.0 <= failure_fraction <= 1.0:
            raise ValueError(f"failure_fraction {failure_fraction!r} must lie in [0, 1]")
        if isinstance(replay_window, bool) or not isinstance(replay_window, int) or replay_window < 1:
            raise ValueError(f"replay_window {replay_window!r} must be an integer >= 1")
        if not 0.0 <= replay_staleness <= 1.0:
            raise ValueError(f"replay_staleness {replay_staleness!r} must lie in [0, 1]")
        self.mode = mode
        self.failure_fraction = failure_fraction
        self.replay_staleness = replay_staleness
        self.rng = rng
        self.failed = np.zeros(num_scenes, dtype=bool)  # the latest attempt of the scene failed
        # plr memory: the last replay_window outcomes per scene (1 failed, 0 goal, -1 not yet played),
        # attempts per scene, and the record count at each scene's latest attempt (for the staleness)
        self.outcomes = np.full((num_scenes, replay_window), -1, dtype=np.int8)
        self.attempts = np.zeros(num_scenes, dtype=np.int64)
        self.last_played = np.zeros(num_scenes, dtype=np.int64)
        self.count = 0

    def draw(self) -> int:
        if self.mode == "uniform":
            return int(self.rng.integers(len(self.failed)))
        # the coin is tossed on every draw, so the stream does not depend on whether scenes failed
        replay = self.rng.random() < self.failure_fraction
        if self.mode == "plr":
            p = self.replay_probabilities()
            if replay and p is not None:
                return int(self.rng.choice(len(p), p=p))
            return int(self.rng.integers(len(self.failed)))
        failed = np.flatnonzero(self.failed)
        if replay and len(failed):
            return int(failed[self.rng.integers(len(failed))])
        return int(self.rng.integers(len(self.failed)))

    def scores(self) -> np.ndarray:
        """Each scene's failure rate over its recorded last attempts (nan for scenes never played)."""
        valid = self.outcomes >= 0
        played = valid.sum(axis=1)
        failures = np.where(valid, self.outcomes, 0).sum(axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(played > 0, failures / played, np.nan)

    def replay_probabilities(self) -> np.ndarray | None:
        """PLR's replay distribution over the scenes (zero for scenes never played), or None while no
        played scene has a positive score."""
        score = np.nan_to_num(self.scores(), nan=0.0)
        if score.sum() == 0:
            return None
        seen = self.attempts > 0
        staleness = np.where(seen, self.count - self.last_played, 0).astype(float)
        p = (1 - self.replay_staleness) * score / score.sum()
        if staleness.sum() > 0:
            p = p + self.replay_staleness * staleness / staleness.sum()
        else:  # every played scene was the latest one: the staleness term is uniform over them
            p = p + self.replay_staleness * seen / seen.sum()
        return p / p.sum()

    def record(self, index: int, goal: bool) -> None:
        self.failed[index] = not goal
        window = self.outcomes.shape[1]
        self.outcomes[index, self.attempts[index] % window] = int(not goal)
        self.attempts[index] += 1
        self.count += 1
        self.last_played[index] = self.count

    def state_dict(self) -> dict:
        # plain lists: checkpoints load with weights_only=True, which refuses numpy arrays
        state = {"rng": self.rng.bit_generator.state, "failed": self.failed.tolist()}
        if self.mode == "plr":
            state |= {
                "outcomes": self.outcomes.tolist(),
                "attempts": self.attempts.tolist(),
                "last_played": self.last_played.tolist(),
                "count": self.count,
            }
        return state

    def load_state_dict(self, state) -> None:
        """Restore from :meth:`state_dict`, or from a bare generator state (checkpoints written before
        the sampler existed, which were all uniform)."""
        if "failed" not in state:
            self.rng.bit_generator.state = state
            return
        self.rng.bit_generator.state = state["rng"]
        self.failed[:] = np.asarray(state["failed"], dtype=bool)
        if "outcomes" in state:
            self.outcomes[:] = np.asarray(state["outcomes"], dtype=np.int8)
            self.attempts[:] = np.asarray(state["attempts"], dtype=np.int64)
            self.last_played[:] = np.asarray(state["last_played"], dtype=np.int64)
            self.count = int(state["count"])
