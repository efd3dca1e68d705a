"""``qnav/PedestrianCrossing-v0`` as a native ``gymnasium.vector.VectorEnv`` over a :class:`BatchedCrossing`.

``gymnasium.make_vec("qnav/PedestrianCrossing-v0", num_envs=N, vectorization_mode="vector_entry_point")`` (the
default mode for this id) returns a :class:`PedestrianCrossingVectorEnv`; ``config=`` and ``autoreset_mode=`` go
through ``make_vec``'s keyword arguments. It behaves as ``gymnasium.vector.SyncVectorEnv`` of N scalar envs with
the same config and autoreset mode does (``tests/test_batched.py`` compares them transition by transition), in
one numpy step instead of N highway-env steps:

- ``reset(seed=s)`` seeds sub-env ``i`` with ``s + i`` (a list gives one seed each), as ``SyncVectorEnv`` does;
  without scene options every sub-env draws its scene from the training grid with its own generator (gymnasium's
  ``seeding.np_random``, as the scalar env's ``reset`` draws). ``options={"ped_speed": ..., "ped_distance": ...}``
  sets the scenes: scalars for every sub-env (what ``SyncVectorEnv`` passes on), or one value per sub-env.
  ``options["reset_mask"]`` (a bool array) resets only those sub-envs.
- ``metadata["autoreset_mode"]``: ``NEXT_STEP`` (default; a finished sub-env resets on the next ``step``, which
  ignores its action and returns reward 0), ``SAME_STEP`` (it resets in the step that ends it; the last
  observation and info go to ``info["final_obs"]`` / ``info["final_info"]``) or ``DISABLED`` (the caller resets
  finished sub-envs with ``reset_mask``).
- The info holds the scalar env's keys as arrays, each with its ``_key`` mask, ``reward_terms`` a dict of the
  same shape (gymnasium's vector info layout).

A scene's episode depends on its scene and its actions only, so the seeds matter only for the scenes drawn.
"""

from __future__ import annotations

from copy import deepcopy

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from qnav.envs.batched import BatchedCrossing
from qnav.envs.scenes import validate_scene

RESET_OPTIONS = ("ped_speed", "ped_distance", "reset_mask")


class PedestrianCrossingVectorEnv(VectorEnv):
    """``num_envs`` pedestrian-crossing scenes in one :class:`BatchedCrossing`; see the module docstring."""

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        num_envs: int = 1,
        config: dict | None = None,
        autoreset_mode: str | AutoresetMode = AutoresetMode.NEXT_STEP,
        render_mode: str | None = None,
    ) -> None:
        if render_mode is not None:
            raise ValueError(
                f"render_mode={render_mode!r} is not supported by the vector env; render with the scalar env "
                "(gymnasium.make('qnav/PedestrianCrossing-v0', render_mode='rgb_array'))"
            )
        try:
            mode = autoreset_mode if isinstance(autoreset_mode, AutoresetMode) else AutoresetMode(autoreset_mode)
        except ValueError:
            accepted = ", ".join(m.value for m in AutoresetMode)
            raise ValueError(f"autoreset_mode={autoreset_mode!r} is not one of {accepted}") from None
        self.sim = BatchedCrossing(num_envs, config)
        self.num_envs = self.sim.capacity
        self.config = self.sim.config
        self.autoreset_mode = mode
        self.metadata = {**type(self).metadata, "autoreset_mode": mode}
        self.render_mode = None
        self.single_observation_space = self.sim.observation_space
        self.single_action_space = self.sim.action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._scenes = self.sim.train_scenes()
        self._rngs: list[np.random.Generator | None] = [None] * self.num_envs
        self._seeds: list[int | None] = [None] * self.num_envs
        n = self.num_envs
        self._obs = {
            "grid": np.zeros((n, *self.single_observation_space["grid"].shape), dtype=np.float32),
            "scalars": np.zeros((n, *self.single_observation_space["scalars"].shape), dtype=np.float32),
        }
        self._autoreset = np.zeros(n, dtype=bool)

    # ------------------------------------------------------------------ seeding and scenes
    @property
    def np_random(self) -> tuple[np.random.Generator, ...]:
        """Each sub-env's generator (created unseeded on first use, as ``gymnasium.Env.np_random`` is)."""
        return tuple(self._rng(i) for i in range(self.num_envs))

    @property
    def np_random_seed(self) -> tuple[int | None, ...]:
        self.np_random  # noqa: B018  (creates the missing generators)
        return tuple(self._seeds)

    def _rng(self, i: int) -> np.random.Generator:
        if self._rngs[i] is None:
            self._rngs[i], self._seeds[i] = seeding.np_random()
        return self._rngs[i]

    def _draw(self, i: int) -> tuple[float, float]:
        """A training scene for sub-env ``i``, drawn as the scalar env's ``reset`` draws it."""
        return self._scenes[int(self._rng(i).integers(len(self._scenes)))]

    def _seed_list(self, seed) -> list[int | None]:
        if seed is None:
            return [None] * self.num_envs
        if isinstance(seed, int) and not isinstance(seed, bool):
            return [seed + i for i in range(self.num_envs)]
        seeds = list(seed)
        if len(seeds) != self.num_envs:
            raise ValueError(f"seed must be an int, None or a list of {self.num_envs} seeds, got {len(seeds)}")
        return seeds

    def _scene_options(self, options: dict) -> list | None:
        given = {"ped_speed", "ped_distance"} & set(options)
        if not given:
            return None
        if len(given) == 1:
            raise ValueError(
                f"reset options give only {given.pop()!r}; pass both 'ped_speed' and 'ped_distance', "
                "or neither to draw training scenes"
            )
        columns = []
        for key in ("ped_speed", "ped_distance"):
            values = np.asarray(options[key], dtype=object)
            if values.ndim > 1 or (values.ndim == 1 and len(values) != self.num_envs):
                raise ValueError(
                    f"reset option {key!r} must be one value or {self.num_envs} values, got {options[key]!r}"
                )
            columns.append(np.broadcast_to(values, (self.num_envs,)).tolist())
        cfg = self.config
        return [validate_scene(s, d, cfg["max_ped_speed"], cfg["ped_position"]) for s, d in zip(*columns, strict=True)]

    # ------------------------------------------------------------------ the vector API
    def reset(self, *, seed=None, options: dict | None = None):
        options = dict(options or {})
        unknown = set(options) - set(RESET_OPTIONS)
        if unknown:
            extra = " (the vector env's config is fixed: make a new one with config=...)" if "config" in unknown else ""
            raise ValueError(f"unknown reset option(s) {sorted(unknown)}; accepted: {list(RESET_OPTIONS)}{extra}")
        seeds = self._seed_list(seed)
        mask = np.ones(self.num_envs, dtype=bool)
        if "reset_mask" in options:
            mask = options.pop("reset_mask")
            if not isinstance(mask, np.ndarray) or mask.shape != (self.num_envs,) or mask.dtype != np.bool_:
                raise ValueError(f"options['reset_mask'] must be a bool numpy array of shape ({self.num_envs},)")
            if not mask.any():
                raise ValueError("options['reset_mask'] must contain at least one True value")
        scenes = self._scene_options(options)  # checked before any state changes
        idx = np.flatnonzero(mask)
        for i in idx:
            if seeds[i] is not None:
                self._rngs[i], self._seeds[i] = seeding.np_random(seeds[i])
        chosen = [scenes[i] if scenes is not None else self._draw(i) for i in idx]
        obs, info = self.sim.reset(chosen, idx)
        self._obs["grid"][idx], self._obs["scalars"][idx] = obs["grid"], obs["scalars"]
        self._autoreset[idx] = False
        return deepcopy(self._obs), _vector_info(info, idx, self.num_envs)

    def step(self, actions):
        actions = np.asarray(actions)
        if actions.shape != (self.num_envs,):
            raise ValueError(f"actions must have shape ({self.num_envs},), got {actions.shape}")
        n = self.num_envs
        rewards = np.zeros(n)
        terminated, truncated = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
        infos: dict = {}
        if self.autoreset_mode == AutoresetMode.DISABLED and self._autoreset.any():
            raise RuntimeError(
                f"sub-envs {np.flatnonzero(self._autoreset).tolist()} have finished; with autoreset_mode DISABLED "
                "reset them with reset(options={'reset_mask': ...}) before stepping"
            )
        resetting = self._autoreset if self.autoreset_mode == AutoresetMode.NEXT_STEP else np.zeros(n, dtype=bool)
        playing = np.flatnonzero(~resetting)
        if len(playing):
            obs, rew, term, trunc, info = self.sim.step(actions[playing], playing)
            self._obs["grid"][playing], self._obs["scalars"][playing] = obs["grid"], obs["scalars"]
            rewards[playing], terminated[playing], truncated[playing] = rew, term, trunc
            step_info = _vector_info(info, playing, n)
            if self.autoreset_mode == AutoresetMode.SAME_STEP:
                done = np.flatnonzero(term | trunc)
                if len(done):
                    final_obs = np.full(n, None, dtype=object)
                    for k in done:
                        final_obs[playing[k]] = {"grid": obs["grid"][k], "scalars": obs["scalars"][k]}
                    infos["final_obs"], infos["_final_obs"] = final_obs, _mask(playing[done], n)
                    infos["final_info"] = _vector_info(_take(info, done), playing[done], n)
                    infos["_final_info"] = _mask(playing[done], n)
                    again = playing[done]
                    robs, rinfo = self.sim.reset([self._draw(i) for i in again], again)
                    self._obs["grid"][again], self._obs["scalars"][again] = robs["grid"], robs["scalars"]
                    step_info = _merge(step_info, _vector_info(rinfo, again, n))
            infos = _merge(infos, step_info)
        again = np.flatnonzero(resetting)
        if len(again):
            robs, rinfo = self.sim.reset([self._draw(i) for i in again], again)
            self._obs["grid"][again], self._obs["scalars"][again] = robs["grid"], robs["scalars"]
            infos = _merge(infos, _vector_info(rinfo, again, n))
        self._autoreset = terminated | truncated
        return deepcopy(self._obs), rewards, terminated, truncated, infos

    def render(self):
        raise NotImplementedError("the vector env does not render; use the scalar env with render_mode='rgb_array'")


def _mask(idx, n: int) -> np.ndarray:
    mask = np.zeros(n, dtype=bool)
    mask[idx] = True
    return mask


def _take(info: dict, k) -> dict:
    return {key: _take(v, k) if isinstance(v, dict) else v[k] for key, v in info.items()}


def _vector_info(info: dict, idx, n: int) -> dict:
    """The slots' info in gymnasium's vector layout (``VectorEnv._add_info``): arrays of ``n`` with ``_key`` masks."""
    out = {}
    for key, value in info.items():
        if isinstance(value, dict):
            out[key] = _vector_info(value, idx, n)
        else:
            array = np.zeros(n, dtype=bool if value.dtype == np.bool_ else float)
            array[idx] = value
            out[key] = array
        out[f"_{key}"] = _mask(idx, n)
    return out


def _merge(a: dict, b: dict) -> dict:
    """``b``'s entries over ``a``'s where ``b``'s masks are set (as later ``_add_info`` calls overwrite earlier)."""
    out = dict(a)
    for key, value in b.items():
        if key.startswith("_"):
            continue
        mask = b[f"_{key}"]
        if key not in out:
            out[key], out[f"_{key}"] = value, mask.copy()
        elif isinstance(value, dict):
            out[key] = _merge(out[key], value)
            out[f"_{key}"] = out[f"_{key}"] | mask
        else:
            merged = out[key].copy()
            merged[mask] = value[mask]
            out[key], out[f"_{key}"] = merged, out[f"_{key}"] | mask
    return out


__all__ = ["PedestrianCrossingVectorEnv"]
