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
not failed, so the uniform draws keep discovering the grid. Evaluation never uses the sampler: it
always plays the full grids.
"""

from __future__ import annotations

import numpy as np

SCENE_SAMPLING = ("uniform", "failures")


class SceneSampler:
    """Draws scene indices from ``rng`` and remembers each scene's last outcome.

    In ``uniform`` mode a draw is exactly ``rng.integers(num_scenes)``, the stream of the trainer
    before this module existed, so runs and their resumes are unchanged.
    """

    def __init__(self, num_scenes: int, rng: np.random.Generator, mode: str = "uniform", failure_fraction: float = 0.5):
        if mode not in SCENE_SAMPLING:
            raise ValueError(f"scene sampling {mode!r} is not one of {SCENE_SAMPLING}")
        if not 0.0 <= failure_fraction <= 1.0:
            raise ValueError(f"failure_fraction {failure_fraction!r} must lie in [0, 1]")
        self.mode = mode
        self.failure_fraction = failure_fraction
        self.rng = rng
        self.failed = np.zeros(num_scenes, dtype=bool)  # the latest attempt of the scene failed

    def draw(self) -> int:
        if self.mode == "uniform":
            return int(self.rng.integers(len(self.failed)))
        # the coin is tossed on every draw, so the stream does not depend on whether scenes failed
        replay = self.rng.random() < self.failure_fraction
        failed = np.flatnonzero(self.failed)
        if replay and len(failed):
            return int(failed[self.rng.integers(len(failed))])
        return int(self.rng.integers(len(self.failed)))

    def record(self, index: int, goal: bool) -> None:
        self.failed[index] = not goal

    def state_dict(self) -> dict:
        # plain lists: checkpoints load with weights_only=True, which refuses numpy arrays
        return {"rng": self.rng.bit_generator.state, "failed": self.failed.tolist()}

    def load_state_dict(self, state) -> None:
        """Restore from :meth:`state_dict`, or from a bare generator state (checkpoints written before
        the sampler existed, which were all uniform)."""
        if "failed" not in state:
            self.rng.bit_generator.state = state
            return
        self.rng.bit_generator.state = state["rng"]
        self.failed[:] = np.asarray(state["failed"], dtype=bool)
