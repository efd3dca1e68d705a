"""Training configuration: every setting of ``qnav train`` declared once, with its rules.

Each field of :class:`TrainConfig` carries its default, its help text and its accepted values
(``field(metadata=...)``); ``qnav train``'s flags are generated from these fields (the pattern of
CleanRL's ``Args`` dataclass: one declaration gives flag, default and help), and
:meth:`TrainConfig.validate` checks every rule, so the API and the command line accept exactly the
same settings. Choices come from the modules that define them (``BACKENDS``, ``DIFF_METHODS``,
``ENGINES``), never re-typed here; the noise settings are not typed here at all: each is declared
once with its noise model (:meth:`qnav.noise.Noise.options`) and becomes a field here.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import os
import types
import typing
from dataclasses import dataclass, field

from .agent import ACTOR_INPUTS
from .backends import BACKENDS, DIFF_METHODS
from .backends.qpu_time import MAX_EXECUTIONS_PER_JOB
from .backends.registry import ENGINES
from .backends.runtime import RUNTIME_MODES
from .critic import INPUT_NORMS
from .envs.env_config import ENV_IMPLS
from .gradients import DEFAULT_EPSILON, MAX_EPSILON
from .mitigation import MITIGATION_CHOICES, parse_scales
from .mitigation.folding import MAX_SCALE
from .noise import Noise
from .scene_sampling import SCENE_SAMPLING
from .shaping import SHAPINGS

MODELS = ("navq", "nava2c")
ALGOS = ("a2c", "ppo")
# where a run's weights start, besides a checkpoint file (qnav.initialisation): at random from the seed
# (the paper), or from the scripted yielding driver's demonstrations (qnav.demonstrations)
INIT_FROM = ("none", "yielding")


# -- bounds (docs/bounds.md#training-settings): what the machine, the model and a QPU job can hold -------------------
# Each is declared once, as a setting's ``max`` (the generated flag help shows it), and checked by
# TrainConfig.validate before anything is allocated; the update's memory is bounded as a whole below.
MAX_EPISODES = 1_000_000  # metrics.csv of ~300 bytes per row: 300 MB
# the largest IBM device snapshot of qiskit-ibm-runtime's fake_provider (FakeMarrakesh, 156 qubits);
# a simulated critic is bounded further by the memory of its state (update_memory)
MAX_QUBITS = 156
# a QIDEP layer is ~1 us of gates on the snapshots' devices; 100 layers are ~100 us, the snapshots' T1:
# deeper circuits return decoherence only
MAX_LAYERS = 100
MAX_LATENT_DIM = 1024  # LSTMCell 4h(h + input) weights: 4.3 M at 1024, each kept 4 times by Adam
MAX_FEATURE_DIM = 4096  # the CNN head's Linear(flat, feature_dim): 6.3 M weights at 4096
MAX_SHOTS = MAX_EXECUTIONS_PER_JOB  # one circuit's shots must fit one Sampler job (IBM's job limit)
MAX_NUM_ENVS = 1024  # envs stepped at once (the training grid has 615 scenes); bounded by memory too
# torch threads: 1e5 exhausted libgomp. The bound is fixed, so that a run's config stays valid on every
# machine (load_agent, qnav eval); validate(memory=True) also refuses more threads than this machine's
# cores for a run to train here (more only spin: _check_machine)
MAX_THREADS = 1024
MAX_LR = 1.0  # Adam moves each weight by about lr per update: beyond 1 rad nothing is learned
MAX_COEF = 100.0  # loss weights (value, entropy, self-imitation): 100x the policy loss
# returns of this env are sums of rewards of at most ~0.3 per step (reward_scale 1e-3), discounted:
# a floor beyond +-1000 only overflows Adam
MAX_RETURN_FLOOR = 1000.0
MAX_GRAD_NORM = 1e6
MAX_SIL_BATCH = 1024
MAX_SIL_CAPACITY = 100_000  # kept episodes: their actions and returns, ~2 kB each at 125 steps
MAX_REPLAY_WINDOW = 1000
# SPSA runs 1 + 2K circuits per input in training: it is for K far below the angles' count (parameter
# shift's 2S); the rule itself (qnav.gradients.SPSA) takes any K, e.g. for an estimator's statistics
MAX_DIRECTIONS = 256
MAX_PPO_EPOCHS = 100  # each epoch costs a whole update (Stable-Baselines3's default is 10)
MAX_BC_EPOCHS = 1000  # passes over the demonstrations (the default is 20)
MAX_KL = 10.0  # nats between the old and the new policy: 10 is a policy changed beyond recognition
# the potential in reward units: 10 is 100 times the hit penalty (reward_scale 1e-3 x 100)
MAX_SHAPING_SCALE = 10.0
# An update's estimated memory (TrainConfig.update_memory) may use at most this share of the machine's
# memory (the estimate is within a factor 2 of the measured peaks: docs/bounds.md#memory).
MEMORY_FRACTION = 0.5


def machine_memory() -> int:
    """Bytes of memory this process may use: the machine's physical memory, or its cgroup's limit if lower."""
    total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    for limit in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        try:
            with open(limit) as f:
                text = f.read().strip()
        except OSError:
            continue
        if text.isdigit():
            total = min(total, int(text))
    return total


# The agent decides every 0.2 s (4 simulation steps of 0.05 s) for at most 125 decisions, i.e. the
# paper's 500 simulation steps (25 s). Deciding every 0.05 s, the policy gradient of one-update-per-
# episode A2C was too noisy to learn within 2500 episodes here. The car's top speed is the 50 km/h
# limit (a speed limiter): with targets up to 60 km/h a sampled policy cannot hold exactly 50, so it
# either pays the over-speeding penalty or hovers at 30-45 km/h, where it meets more pedestrians in
# its lane (docs/learning-check.md#why-the-defaults-differ-from-the-paper). ``TrainConfig.env`` always
# starts from these: the merge is done in ``TrainConfig.__post_init__`` and nowhere else.
TRAINING_ENV = {"policy_frequency": 5, "max_steps": 125, "max_speed_kmh": 50.0}
RETURN_NORMALIZATIONS = ("running", "episode", "none")
# torch.manual_seed accepts seeds in [0, 2**64)
SEED_LIMIT = 2**64
# the noise settings of qnav train: every noise model's options but the API-only ones (gate_times)
NOISE_OPTIONS = tuple(o for o in Noise.options() if o.cli)


# The schedule settings a resumed run may change, where the change leaves every played episode's learning rate
# and entropy bonus as they were (TrainConfig.check_resume): a late decay added to a run continued from a snapshot.
SCHEDULE_SETTINGS = ("lr_final", "lr_decay_start", "entropy_coef_final", "entropy_decay_start")

# Settings that scale the update or the critic's values and gradients, so that a value of them can make
# training diverge (the divergence message names those a run has changed): the step size and its clip, the
# loss weights and return targets, PPO's epochs and clips, the shaping's scale, and the critic's noise (gate
# error, shots, SPSA's step, ZNE's extrapolation, whose weights amplify shot noise).
DIVERGENCE_SETTINGS = (
    "lr",
    "lr_final",
    "max_grad_norm",
    "value_coef",
    "entropy_coef",
    "sil_coef",
    "return_floor",
    "return_normalization",
    "gae_lambda",
    "ppo_epochs",
    "clip_range",
    "clip_range_vf",
    "shaping_scale",
    "gate_error",
    "shots",
    "spsa_epsilon",
    "spsa_directions",
    "mitigation",
    "zne_scales",
)


def _default(name: str):
    return next(f.default for f in dataclasses.fields(TrainConfig) if f.name == name)


class ConfigError(ValueError):
    """A setting that breaks a rule; ``field`` names it (the CLI turns it into its flag)."""

    def __init__(self, field: str, message: str):
        super().__init__(message)
        self.field = field


def setting(default=None, help: str = "", *, factory=None, quantum: bool = False, **rules):
    """A :class:`TrainConfig` field: default, help, and the rules ``validate`` checks.

    Rules: ``choices`` (a tuple of accepted values), ``min`` / ``max`` (inclusive bounds),
    ``above`` (exclusive lower bound). ``quantum=True`` marks a setting of the quantum critic,
    which must keep its default for ``model="nava2c"``.
    """
    metadata = {"help": help, "quantum": quantum, **rules}
    if factory is not None:
        return field(default_factory=factory, metadata=metadata)
    return field(default=default, metadata=metadata)


@dataclass
class TrainConfig:
    # model
    model: str = setting("navq", "navq: quantum critic (Nav-Q); nava2c: classical critic (NavA2C)", choices=MODELS)
    qubits: int = setting(2, "qubits of the QIDEP circuit", quantum=True, min=1, max=MAX_QUBITS)
    layers: int = setting(1, "variational layers of the QIDEP circuit", quantum=True, min=1, max=MAX_LAYERS)
    latent_dim: int = setting(6, "LSTM hidden size = critic input size", min=1, max=MAX_LATENT_DIM)
    feature_dim: int = setting(32, "CNN feature size", min=1, max=MAX_FEATURE_DIM)
    # what the actor reads: the LSTM state (the paper), or also the step's CNN features and scalars
    actor_input: str = setting(
        "hidden", "actor input: the LSTM state (paper) or hidden+features (also the CNN features)", choices=ACTOR_INPUTS
    )
    critic_input_norm: str = setting(
        "none",
        "standardise each critic input dimension before the encoding (batch: BatchNorm1d statistics)",
        quantum=True,
        choices=INPUT_NORMS,
    )
    # quantum backend (navq only); the backend factory checks how they combine
    backend: str = setting("exact", "quantum backend (base noise model)", quantum=True, choices=BACKENDS)
    engine: str = setting("pennylane", "simulator that executes the circuit", quantum=True, choices=tuple(ENGINES))
    diff_method: str = setting("backprop", "gradient method of the quantum critic", quantum=True, choices=DIFF_METHODS)
    runtime_mode: str | None = setting(
        None, "IBM runtime execution mode, --engine runtime only (none: job)", quantum=True, choices=RUNTIME_MODES
    )
    shots: int | None = setting(
        None, "shots per circuit (none: exact expectation values)", quantum=True, min=1, max=MAX_SHOTS
    )
    # the noise settings, each declared once with its noise model (NOISE_OPTIONS): a field each, here
    for _option in NOISE_OPTIONS:
        __annotations__[_option.name] = _option.kind.__name__ + (" | None" if _option.default is None else "")
        vars()[_option.name] = setting(
            _option.default,
            _option.help,
            quantum=True,
            **({"choices": _option.choices} if _option.choices else {}),
            **_option.rules,
        )
    del _option
    # hardware-frugal gradients and error mitigation (qnav.gradients, qnav.mitigation)
    spsa_directions: int = setting(
        1,
        "SPSA: random directions per input, 1 + 2K circuits per input (--diff-method spsa)",
        quantum=True,
        min=1,
        max=MAX_DIRECTIONS,
    )
    spsa_epsilon: float = setting(
        DEFAULT_EPSILON,
        "SPSA: perturbation size in radians (--diff-method spsa)",
        quantum=True,
        above=0,
        max=MAX_EPSILON,
    )
    mitigation: str = setting(
        "none", "error mitigation of every critic circuit", quantum=True, choices=MITIGATION_CHOICES
    )
    zne_scales: str = setting(
        "1,3,5", f"ZNE noise scale factors, distinct odd integers in [1, {MAX_SCALE}] (--mitigation zne)", quantum=True
    )
    # training (paper and authors' code)
    episodes: int = setting(
        2500,
        "training episodes (--resume may change it, and a schedule after the episodes played)",
        min=1,
        max=MAX_EPISODES,
    )
    seed: int = setting(0, "seed of every random stream", min=0, max=SEED_LIMIT - 1)
    lr: float = setting(
        3e-3,
        "Adam learning rate (paper: 5e-4; see docs/learning-check.md#why-the-defaults-differ-from-the-paper)",
        above=0,
        max=MAX_LR,
    )
    # an annealed rate (CleanRL's --anneal-lr decays it linearly to 0) keeps a policy found late from
    # being overwritten by the last updates
    lr_final: float | None = setting(
        None, "learning rate at the last episode, linear schedule from --lr (none: constant)", min=0, max=MAX_LR
    )
    lr_decay_start: float = setting(
        0.0,
        "fraction of the run before the learning rate starts its linear decay (0: from the first episode)",
        min=0,
        max=1,
    )
    gamma: float = setting(0.99, "discount", above=0, max=1)
    value_coef: float = setting(1.0, "value-loss weight", min=0, max=MAX_COEF)
    entropy_coef: float = setting(0.001, "entropy bonus at the first episode", min=0, max=MAX_COEF)
    # Decaying to 0 lets the sampled policy sharpen late in the run
    # (docs/learning-check.md#why-the-defaults-differ-from-the-paper).
    entropy_coef_final: float | None = setting(
        0.0,
        "entropy bonus at the last episode, linear schedule (none or = --entropy-coef: constant)",
        min=0,
        max=MAX_COEF,
    )
    # a late decay keeps the early exploration and still sharpens the final policy (docs/learning-check.md#round-4)
    entropy_decay_start: float = setting(
        0.0,
        "fraction of the run before the entropy bonus starts its linear decay (0: from the first episode)",
        min=0,
        max=1,
    )
    return_floor: float | None = setting(
        -1.0,
        "discounted returns are clamped at this floor (authors' code)",
        min=-MAX_RETURN_FLOOR,
        max=MAX_RETURN_FLOOR,
    )
    # "running": with the mean and variance of all returns seen so far, which keeps "this episode
    # went better than the last ones" in the advantage; "episode": zero mean / unit variance within
    # each episode (authors' code), which makes a timeout at standstill look like a reached goal
    # (docs/learning-check.md#why-the-defaults-differ-from-the-paper)
    return_normalization: str = setting("running", "how returns are normalised", choices=RETURN_NORMALIZATIONS)
    # None: advantages from Monte Carlo returns (paper). A number in [0, 1]: generalised advantage
    # estimation with this lambda; the critic's values bootstrap the returns, and rewards are only
    # scaled (by the running std of returns, "running") because a shifted reward changes the task.
    gae_lambda: float | None = setting(
        None, "generalised advantage estimation with this lambda (none: Monte Carlo returns)", min=0, max=1
    )
    max_grad_norm: float | None = setting(
        None, "clip the gradient norm at this value (none: no clipping)", above=0, max=MAX_GRAD_NORM
    )
    # Synchronous parallel A2C: an update is num_envs episodes that start together and are stepped in
    # lockstep (one batched actor forward per step), then one update on all of them with one critic call.
    # 1 is the paper's one update per episode. A run cannot change it on resume (another action stream).
    num_envs: int = setting(
        1,
        "envs stepped in lockstep; one update on their episodes (1: one update per episode, the paper)",
        min=1,
        max=MAX_NUM_ENVS,
    )
    # the scene's implementation: numpy arrays for all envs at once (qnav.envs.batched), or one highway-env env
    # per lockstep env (the reference). Equal results (tests/test_batched.py), so it changes only the speed.
    env_impl: str = setting(
        "batched",
        "the scene's implementation: batched (all envs in numpy arrays) or highway (highway-env, the reference)",
        choices=ENV_IMPLS,
    )
    # which training scene an episode plays (qnav.scene_sampling); evaluation always plays the full grids
    scene_sampling: str = setting(
        "uniform",
        "uniform over the training grid, replay scenes whose last attempt failed (failures), or prioritized "
        "level replay over the last attempts' failure rate with staleness (plr)",
        choices=SCENE_SAMPLING,
    )
    failure_fraction: float = setting(
        0.5, "share of episodes that replay a failed scene (--scene-sampling failures or plr)", min=0, max=1
    )
    replay_window: int = setting(
        4, "attempts per scene whose failure rate is its plr score (plr only)", min=1, max=MAX_REPLAY_WINDOW
    )
    replay_staleness: float = setting(
        0.1, "weight of the staleness term in plr's replay distribution (plr only)", min=0, max=1
    )
    # self-imitation (qnav.self_imitation; Oh et al., "Self-Imitation Learning", ICML 2018): every update
    # also replays up to sil_batch kept episodes and imitates the actions whose return beat the critic
    sil_coef: float = setting(0.0, "weight of the self-imitation loss (0: off, plain A2C)", min=0, max=MAX_COEF)
    sil_batch: int = setting(16, "kept episodes replayed per update (--sil-coef above 0)", min=1, max=MAX_SIL_BATCH)
    sil_capacity: int = setting(
        512, "episodes the self-imitation buffer keeps (--sil-coef above 0)", min=1, max=MAX_SIL_CAPACITY
    )
    sil_priority_clip: float | None = setting(
        1.0,
        "clip of a kept episode's replay priority (R - V)_+ (none: unclipped; --sil-coef above 0)",
        above=0,
        max=MAX_COEF,
    )
    # the learning algorithm (qnav.a2c, qnav.ppo): the same agent, critic, rollout and advantages
    algo: str = setting(
        "a2c", "a2c: one gradient step per update (the paper); ppo: clipped surrogate, K epochs", choices=ALGOS
    )
    # PPO (Schulman et al. 2017, as CleanRL's ppo.py and Stable-Baselines3 implement it; qnav.ppo)
    ppo_epochs: int = setting(4, "PPO: epochs over the update's episodes (--algo ppo)", min=1, max=MAX_PPO_EPOCHS)
    ppo_minibatches: int = setting(
        4,
        "PPO: minibatches per epoch, each of whole episodes (one per episode if fewer; --algo ppo)",
        min=1,
        max=MAX_NUM_ENVS,
    )
    clip_range: float = setting(0.2, "PPO: clip range of the probability ratio (--algo ppo)", above=0, max=1)
    clip_range_vf: float | None = setting(
        None,
        "PPO: clip the value change per update at this (none: no value clipping; --algo ppo)",
        above=0,
        max=MAX_COEF,
    )
    target_kl: float | None = setting(
        None,
        "PPO: start no further epoch once the approximate KL exceeds this (none: never; --algo ppo)",
        above=0,
        max=MAX_KL,
    )
    # potential-based reward shaping (qnav.shaping; Ng, Harada and Russell 1999): leaves the optimal policy
    # unchanged; metrics.csv keeps the env's return beside the shaped one
    shaping: str = setting(
        "none",
        "potential-based shaping: none, or ttc (from the time to conflict with the pedestrian)",
        choices=SHAPINGS,
    )
    shaping_scale: float = setting(
        0.1,
        "the potential's largest magnitude in reward units (--shaping ttc; 0.1: the hit penalty)",
        above=0,
        max=MAX_SHAPING_SCALE,
    )
    # a new run's start (qnav.initialisation): random weights, demonstrations (qnav.demonstrations:
    # behaviour cloning of the actor and value pretraining of the critic on the scripted yielding
    # driver's episodes, then RL), or a checkpoint file (*.pt): its agent and return moments are
    # loaded, everything else starts fresh from this run's seed
    init_from: str = setting(
        "none",
        "start from random weights (none), the scripted yielding driver's episodes (yielding), or the agent "
        "of a qnav checkpoint file (*.pt)",
    )
    bc_epochs: int = setting(
        20,
        "passes over the demonstrations for behaviour cloning and value pretraining (--init-from)",
        min=1,
        max=MAX_BC_EPOCHS,
    )
    # bookkeeping
    checkpoint_every: int = setting(10, "episodes between resumable checkpoints", min=1, max=MAX_EPISODES)
    snapshot_every: int = setting(500, "episodes between kept copies under checkpoints/", min=1, max=MAX_EPISODES)
    # torch's intra-op threads change the floating-point reduction order, hence the results:
    # recorded with the run and checked on resume. One is fastest for these tiny per-step tensors
    # (more threads spin against each other, measured 40x slower per CNN step on 2 cores).
    threads: int = setting(
        1, "torch threads (1 is fastest per run; run seeds in parallel instead)", min=1, max=MAX_THREADS
    )
    # value and gradient fidelity against the noiseless critic, every update (qnav.diagnostics); no
    # random draws, so the run's curve does not depend on it
    critic_diagnostics: str = setting(
        "on", "log the critic's value/gradient fidelity to its noiseless twin in metrics.csv", choices=("on", "off")
    )
    # overrides of the env's default_config(), on top of TRAINING_ENV (merged in __post_init__)
    env: dict = setting(help="env config overrides on top of the training defaults", factory=lambda: {})

    def __post_init__(self):
        if isinstance(self.env, dict):  # anything else is reported by validate()
            self.env = {**TRAINING_ENV, **self.env}

    # -- rules -----------------------------------------------------------------------
    def validate(self, *, memory: bool = True) -> TrainConfig:
        """Check every rule; raise :class:`ConfigError` (a ``ValueError``) naming the first broken one.

        Every numeric setting has bounds (its ``min``/``max``/``above``; docs/bounds.md#training-settings), and with
        ``memory`` the run must fit this machine: one update's estimated memory (:meth:`update_memory`),
        and no more torch threads than its cores (a stored run's config is checked without). Nothing
        is allocated: a config past a bound is refused in milliseconds. Numpy numbers are accepted and
        stored as ``int`` / ``float``."""
        hints = typing.get_type_hints(type(self))
        for f in dataclasses.fields(self):
            setattr(self, f.name, _check_field(f, hints[f.name], getattr(self, f.name)))
        if self.gae_lambda is not None and self.return_normalization == "episode":
            raise ConfigError(
                "gae_lambda",
                "gae_lambda needs return_normalization 'running' or 'none': per-episode "
                "normalisation would shift the rewards the critic bootstraps",
            )
        if self.model == "nava2c":
            for f in dataclasses.fields(self):
                if f.metadata["quantum"] and getattr(self, f.name) != f.default:
                    raise ConfigError(
                        f.name,
                        f"{f.name}={getattr(self, f.name)!r} configures the quantum critic and applies only to "
                        "model 'navq', not 'nava2c'",
                    )
        else:
            self._check_backend()
            self._check_frugal()
        if self.scene_sampling == "uniform" and self.failure_fraction != _default("failure_fraction"):
            raise ConfigError(
                "failure_fraction",
                "failure_fraction applies to scene_sampling 'failures' or 'plr' only, not 'uniform'",
            )
        if self.sil_coef > 0 and self.gae_lambda is not None:
            raise ConfigError(
                "sil_coef",
                "sil_coef needs Monte Carlo returns (gae_lambda none): self-imitation compares the critic "
                "with the normalised discounted return, which is the value target only without GAE",
            )
        for name in ("sil_batch", "sil_capacity", "sil_priority_clip"):
            if self.sil_coef == 0 and getattr(self, name) != _default(name):
                raise ConfigError(name, f"{name} applies only with sil_coef above 0 (self-imitation is off)")
        self._check_algo()
        if self.init_from not in INIT_FROM and not self.init_from.endswith(".pt"):
            raise ConfigError(
                "init_from",
                f"init_from must be one of {', '.join(INIT_FROM)} or a checkpoint file ending in .pt, "
                f"got {self.init_from!r}",
            )
        for name in ("replay_window", "replay_staleness"):
            if self.scene_sampling != "plr" and getattr(self, name) != _default(name):
                raise ConfigError(name, f"{name} applies to scene_sampling 'plr' only, not {self.scene_sampling!r}")
        from .envs.pedestrian_crossing import validate_env_config  # unknown keys, types and ranges of the env

        try:
            validate_env_config(self.env)
        except (ValueError, TypeError) as err:
            raise ConfigError("env", str(err)) from None
        if memory:
            self._check_machine()
            self._check_memory()
        return self

    def _check_machine(self) -> None:
        """More torch threads than this machine's cores only spin against each other (a run's threads
        are part of its results, so they are refused rather than lowered)."""
        cores = os.cpu_count() or 1
        if self.threads > cores:
            raise ConfigError(
                "threads", f"threads must be at most this machine's {cores} CPU cores to train here, got {self.threads}"
            )

    def _check_algo(self) -> None:
        """PPO's settings need ``algo="ppo"``, shaping's need a shaping, demonstrations' an ``init_from``."""
        ppo = ("ppo_epochs", "ppo_minibatches", "clip_range", "clip_range_vf", "target_kl")
        if self.algo != "ppo":
            for name in ppo:
                if getattr(self, name) != _default(name):
                    raise ConfigError(name, f"{name} applies to algo 'ppo' only, not {self.algo!r} (--algo ppo)")
        else:
            if self.sil_coef > 0:
                raise ConfigError("sil_coef", "sil_coef applies to algo 'a2c' only: self-imitation is an A2C loss here")
        if self.shaping == "none" and self.shaping_scale != _default("shaping_scale"):
            raise ConfigError("shaping_scale", "shaping_scale applies only with a shaping (--shaping ttc)")
        if self.init_from != "yielding" and self.bc_epochs != _default("bc_epochs"):
            raise ConfigError("bc_epochs", "bc_epochs applies only with init_from 'yielding' (--init-from yielding)")

    def update_memory(self, *, simulated: bool = True, noisy: bool | None = None) -> dict[str, float]:
        """Estimated peak bytes of one update, by part: ``{"critic", "angles", "encoder", "weights"}``.

        With ``E = num_envs (+ sil_batch with self-imitation)`` episodes of ``T = max_steps`` decisions:

        - critic (``navq``, ``simulated``): ``E T c`` circuits of a ``D``-amplitude state (``D = 2^n``,
          ``4^n`` for channel noise: a density matrix) of 16 bytes each, times the gates for backprop
          (autograd keeps every gate's output state), else twice (state and result). ``c`` circuits per
          input: 1 (backprop, adjoint), ``1 + 2S`` (parameter-shift, finite-diff; ``S`` the differentiated
          angles), ``1 + 2K`` (spsa), times the ZNE scales;
        - angles: the ``E T c`` rows of gate angles (8 bytes each; folded circuits repeat them);
        - encoder: the update's grids and the CNN's activations with their gradients (16 floats per
          grid cell and step);
        - weights: the agent's parameters, kept 4 times (weights, gradients, Adam's two moments).

        ``simulated=False`` is the budget's counting update (qnav.hardware): no state is simulated.
        """
        from .envs.env_config import grid_shape
        from .envs.pedestrian_crossing import validate_env_config

        env = validate_env_config(self.env)
        height, width = grid_shape(env)
        episodes = self.num_envs + (self.sil_batch if self.sil_coef > 0 else 0)
        inputs = episodes * env["max_steps"]
        cells = height * width
        parts = {"critic": 0.0, "angles": 0.0}
        h, f = self.latent_dim, self.feature_dim
        flat = 32 * math.ceil(height / 8) * math.ceil(width / 8)
        weights = 4 * h * (h + f + 3 + 1) + flat * f + (h + 64) * 64
        if self.model == "navq":
            n, p, layers = self.qubits, self.latent_dim, self.layers
            k = math.ceil(p / (3 * n))
            angles = layers * k * 5 * n
            gates = layers * k * (5 * n + (1 if n == 2 else n if n > 2 else 0))
            if self.diff_method in ("parameter-shift", "finite-diff"):
                circuits = 1 + 2 * (layers * p + layers * k * 2 * n)
            elif self.diff_method == "spsa":
                circuits = 1 + 2 * self.spsa_directions
            else:
                circuits = 1
            fold = 1
            if "zne" in self.mitigation:
                scales = parse_scales(self.zne_scales)
                circuits *= len(scales)
                fold = max(scales)
            rows = inputs * circuits
            if noisy is None:
                noisy = self.backend in ("depolarizing", "device") or any(
                    v is not None for v in (self.t1, self.amplitude_damping, self.phase_damping)
                )
            if simulated:
                amplitudes = float(4**n if noisy else 2**n)
                copies = gates * fold if self.diff_method == "backprop" else 2
                parts["critic"] = rows * amplitudes * 16 * copies
            parts["angles"] = rows * angles * fold * 8.0
            weights += layers * k * n * 2 + n + 1
        else:
            weights += h * 64 + 64 * 3
        parts["encoder"] = inputs * cells * 4.0 * 16
        parts["weights"] = weights * 4.0 * 4
        return parts

    def _check_memory(self, *, simulated: bool = True, noisy: bool | None = None) -> None:
        parts = self.update_memory(simulated=simulated, noisy=noisy)
        total, limit = sum(parts.values()), MEMORY_FRACTION * machine_memory()
        if total <= limit:
            return
        part = max(parts, key=parts.get)
        causes = {
            "critic": ("qubits", "--qubits, --num-envs, --layers, the env's max_steps or another --diff-method"),
            "angles": ("layers", "--layers, --latent-dim, --num-envs, --spsa-directions or the ZNE scales"),
            "encoder": ("env", "the env's grid (grid_resolution, grid_ahead/behind/side), max_steps or --num-envs"),
            "weights": ("latent_dim", "--latent-dim or --feature-dim"),
        }[part]
        raise ConfigError(
            causes[0],
            f"one update would need about {total / 2**30:,.3g} GiB ({part}: {parts[part] / 2**30:,.3g} GiB), "
            f"more than {MEMORY_FRACTION:.0%} of this machine's {machine_memory() / 2**30:.3g} GiB; lower {causes[1]}",
        )

    def divergence_hint(self) -> str:
        """The settings that can make training diverge, with this run's values: the learning rate
        always, and each of :data:`DIVERGENCE_SETTINGS` this run has changed from its default."""
        changed = [n for n in DIVERGENCE_SETTINGS if n != "lr" and getattr(self, n) != _default(n)]
        shown = ", ".join(f"--{n.replace('_', '-')} {getattr(self, n)}" for n in ["lr", *changed])
        rest = "the others that scale the update are at their defaults" if not changed else "the rest at defaults"
        return f"the settings that can cause it, as this run has them: {shown} ({rest})"

    def backend_options(self) -> dict:
        """The keyword arguments of ``make_backend(self.backend, ...)`` for this run: engine, shots, seed,
        the engine option ``runtime_mode`` if set, and every noise setting (:data:`NOISE_OPTIONS`)."""
        options = {"engine": self.engine, "shots": self.shots, "seed": self.seed}
        if self.runtime_mode is not None:  # an engine option: only engine 'runtime' takes it (_check_backend)
            options["runtime_mode"] = self.runtime_mode
        for option in NOISE_OPTIONS:
            try:
                options[option.name] = option.to_backend(getattr(self, option.name))
            except ValueError as err:
                raise ConfigError(option.name, str(err)) from None
        return options

    def _check_frugal(self) -> None:
        """SPSA settings need ``diff_method="spsa"``, ZNE scales need ZNE, and the scales must parse."""
        defaults = {f.name: f.default for f in dataclasses.fields(self)}
        if self.diff_method != "spsa":
            for name in ("spsa_directions", "spsa_epsilon"):
                if getattr(self, name) != defaults[name]:
                    raise ConfigError(name, f"{name} applies to diff_method 'spsa' only, not {self.diff_method!r}")
        try:
            parse_scales(self.zne_scales)
        except ValueError as err:
            raise ConfigError("zne_scales", str(err)) from None
        if "zne" not in self.mitigation and self.zne_scales != defaults["zne_scales"]:
            raise ConfigError("zne_scales", f"zne_scales applies to mitigation 'zne' only, not {self.mitigation!r}")

    def critic_options(self) -> dict:
        """Keyword arguments of :class:`qnav.QuantumCritic` beyond circuit, backend and diff_method."""
        options = {}
        if self.critic_input_norm != "none":
            options["input_norm"] = self.critic_input_norm
        if self.diff_method == "spsa":
            options.update(spsa_directions=self.spsa_directions, spsa_epsilon=self.spsa_epsilon)
        if self.mitigation != "none":
            options["mitigation"] = self.mitigation
            if "zne" in self.mitigation:
                options["zne_scales"] = parse_scales(self.zne_scales)
        return options

    def _check_backend(self) -> None:
        """The backend / engine / gradient-method combination, by the backend factory's own rules
        (``check_backend``: nothing is built), and the circuit: its shape, and that it fits the device."""
        from .backends import check_backend
        from .circuit import QIDEP

        if self.runtime_mode is not None and self.engine != "runtime":
            raise ConfigError(
                "runtime_mode", f"runtime_mode applies to engine 'runtime' only, not {self.engine!r} (--engine runtime)"
            )

        spec = check_backend(self.backend, diff_method=self.diff_method, **self.backend_options())
        circuit = QIDEP(self.qubits, self.layers, self.latent_dim)
        if spec.noise.device is not None:
            from .backends.snapshot import load_snapshot

            available = load_snapshot(spec.noise.device).num_qubits
            if circuit.n_qubits > available:
                raise ConfigError(
                    "qubits", f"qubits={circuit.n_qubits} do not fit device {spec.noise.device!r} ({available} qubits)"
                )

    def check_resume(self, saved: TrainConfig, episodes_done: int) -> None:
        """Raise :class:`ConfigError` unless this config may continue the run ``saved`` after
        ``episodes_done`` episodes: every setting unchanged but ``episodes`` (no fewer than the run already
        has) and the schedule settings (:data:`SCHEDULE_SETTINGS`), whose change must leave the learning
        rate and the entropy bonus of every played episode as they were (:meth:`schedule_change`)."""
        a, b = saved.to_dict(), self.to_dict()
        for key in a:
            if key == "episodes" or key in SCHEDULE_SETTINGS or a[key] == b[key]:
                continue
            raise ConfigError(
                key,
                f"cannot resume: the run was started with {key}={a[key]!r}, not {b[key]!r} (only episodes, "
                f"and the schedules where the run has not reached them, may change on resume); start a new run "
                "directory for other settings",
            )
        changed = [k for k in SCHEDULE_SETTINGS if a[k] != b[k]]
        found = self.schedule_change(saved, episodes_done) if changed else None
        if found is not None:
            episode, name, then, now = found
            what = ", ".join(f"{k}={b[k]!r}" for k in changed)
            if self.episodes != saved.episodes:  # a schedule spreads over the run's length
                what += f" and episodes={self.episodes} (was {saved.episodes})"
            raise ConfigError(
                changed[0],
                f"cannot resume with {what}: the {name} of episode {episode}, which the run has already played, "
                f"would change ({then!r} -> {now!r}); a schedule may change only after episode {episodes_done - 1}",
            )
        if self.episodes < episodes_done:
            raise ConfigError(
                "episodes", f"episodes={self.episodes} is fewer than the {episodes_done} episodes this run already has"
            )

    def schedule_change(self, saved: TrainConfig, episodes_done: int) -> tuple | None:
        """The first of episodes ``0 .. episodes_done - 1`` whose learning rate or entropy bonus differs between
        ``saved`` and this config, as ``(episode, "learning rate" or "entropy bonus", saved's, this one's)``; None
        if every one is equal to the bit. With the same ``episodes``, a run continued under this config after
        ``episodes_done`` episodes of ``saved`` is then the run this config trains from its first episode, where
        ``episodes_done`` is the first episode of an update (``qnav.rundir.RunDir.fork``)."""
        for episode in range(episodes_done):
            for name, then, now in (
                ("learning rate", saved.lr_at(episode), self.lr_at(episode)),
                ("entropy bonus", saved.entropy_coef_at(episode), self.entropy_coef_at(episode)),
            ):
                if now != then:
                    return episode, name, then, now
        return None

    # -- schedule and serialisation ----------------------------------------------------
    def entropy_coef_at(self, episode: int) -> float:
        """``entropy_coef`` until episode ``s = entropy_decay_start * (episodes - 1)``, then linear to
        ``entropy_coef_final`` at the last episode (constant if that is None)."""
        return self._linear(self.entropy_coef, self.entropy_coef_final, self.entropy_decay_start, episode)

    def lr_at(self, episode: int) -> float:
        """The learning rate of the update that starts at ``episode``: ``lr`` until episode ``s =
        lr_decay_start * (episodes - 1)``, then linear to ``lr_final`` at the last episode (constant if
        that is None)."""
        return self._linear(self.lr, self.lr_final, self.lr_decay_start, episode)

    def _linear(self, first: float, final: float | None, decay_start: float, episode: int) -> float:
        if final is None or self.episodes == 1:
            return first
        last = self.episodes - 1
        start = decay_start * last
        if start >= last:  # no room for a decay: the final value at the last episode only
            frac = 1.0 if episode >= last else 0.0
        else:
            frac = min(max((episode - start) / (last - start), 0.0), 1.0)
        return first + frac * (final - first)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> TrainConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ValueError(f"unknown config keys {unknown}; valid: {sorted(names)}")
        return cls(**data)


def field_type(annotation) -> tuple[type, bool]:
    """``(base type, optional)`` of a field's annotation, e.g. ``int | None`` -> ``(int, True)``."""
    args = typing.get_args(annotation) if isinstance(annotation, types.UnionType) else ()
    if args:
        base = [a for a in args if a is not type(None)]
        return base[0], type(None) in args
    return annotation, False


def bounds_text(rules) -> str | None:
    """A setting's bounds as text (``"in [1, 1024]"``, ``">= 0"``), or None if it has none."""
    low, high, above = rules.get("min"), rules.get("max"), rules.get("above")
    if low is None and high is None and above is None:
        return None
    low, high, above = (_number_text(v) for v in (low, high, above))
    if high is None:
        return f">= {low}" if low is not None else f"> {above}"
    if low is None and above is None:
        return f"<= {high}"
    return f"in [{low}, {high}]" if low is not None else f"in ({above}, {high}]"


def _number_text(value) -> str | None:
    if value is None:
        return None
    return str(value) if isinstance(value, int) else f"{value:g}"


def _check_field(f: dataclasses.Field, annotation, value):
    """``value`` checked against the field's type and rules, as the type it declares (a numpy integer
    becomes an ``int``, a numpy float a ``float``: they are valid values and JSON writes only these)."""
    kind, optional = field_type(annotation)
    name, rules = f.name, f.metadata
    if value is None:
        if optional:
            return value
        raise ConfigError(name, f"{name} must not be None")
    if kind is dict:
        if not isinstance(value, dict):
            raise ConfigError(name, f"{name} must be a dict, got {value!r}")
        return value
    if kind is int:
        if isinstance(value, bool) or not isinstance(value, numbers.Integral):
            raise ConfigError(name, f"{name} must be an integer, got {value!r}")
        value = int(value)
    elif kind is float:
        if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
            raise ConfigError(name, f"{name} must be a finite number, got {value!r}")
        value = value if type(value) in (int, float) else float(value)
    elif kind is str and not isinstance(value, str):
        raise ConfigError(name, f"{name} must be a string, got {value!r}")
    if "choices" in rules and value not in rules["choices"]:
        raise ConfigError(name, f"{name} must be one of {', '.join(rules['choices'])}, got {value!r}")
    low, high, above = rules.get("min"), rules.get("max"), rules.get("above")
    too_low = (low is not None and value < low) or (above is not None and value <= above)
    if too_low or (high is not None and value > high):
        none = " or None" if optional else ""
        raise ConfigError(name, f"{name} must be {bounds_text(rules)}{none}, got {value!r}")
    return value
