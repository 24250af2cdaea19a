"""A training run's config, defined once: `RunConfig`'s fields, their presets and one validation.

Every setting of a run is one field of `RunConfig` with its default, its help text, its bounds
and the flag that sets it; `add_arguments` builds `train.py`'s flags from those fields, and
`validate` is the one pass that refuses a bad value, naming its flag (`--num-envs must be ...`).
A run's config travels as a flat JSON-able dict of these fields (config.json, `resolve_config`'s
result), so that a run directory is read without this module.

A field whose default is None is derived (`resolve_config`): from the preset, `--num-envs` and
`--total-steps`. The algorithms' hyperparameters default to their own dataclasses' values
(`AgentConfig`: the paper's Table 3; `PPOConfig`), which `train_config` / `ppo_config` then build.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
from typing import Any

from retd3_jax import envs
from retd3_jax.agents import off_policy
from retd3_jax.agents.off_policy import ALGORITHMS, AgentConfig, critic_count_error
from retd3_jax.agents.ppo import PPOConfig
from retd3_jax.envs import walking

PRESETS = ("parallel", "paper", "fast")
ALGORITHM_NAMES = tuple(sorted(ALGORITHMS)) + ("ppo",)  # off-policy core + PPO
FIXED_CRITICS = {**off_policy.FIXED_CRITICS, "ppo": 1}  # ppo: its one value network
REPLAY_RATIO = 16  # parallel preset: gradient samples per collected transition
PARALLEL_CRITIC_LR = 3e-4
PARALLEL_TOTAL_STEPS = 5_000_000
# fast preset: FastTD3's replay holds buffer_size transitions per env (10 x 1024 for MuJoCo Playground,
# fast_td3/hyperparams.py); the whole buffer here is this times --num-envs, unless --buffer-size.
FAST_BUFFER_PER_ENV = 10 * 1024
EVALUATIONS_PER_RUN = 10  # default eval_every = total_steps / 10 (an H100 evaluation takes ~2.5 s)
CHECKPOINTS_PER_RUN = 10  # default checkpoint_every = total_steps / 10
INT32_MAX = 2**31 - 1  # the device's step and update counters (JAX without x64)
# PPO's own hyperparameters (config keys ppo_<name>); lr, gamma and hidden are shared with the others.
PPO_KEYS = ("unroll_length", "num_minibatches", "update_epochs", "gae_lambda", "clip_eps", "entropy_coef")
# A resumed run may change only how long it goes on, how often it reports, and whether its updates
# overlap the env step (no saved state depends on that).
RESUMABLE_CHANGES = ("total_steps", "eval_every", "checkpoint_every", "progress", "snapshots", "overlap_learning",
                     "keep_checkpoints")
_OFF_POLICY = tuple(sorted(ALGORITHMS))
_SMOOTHED_TARGET = tuple(a for a in _OFF_POLICY if a not in ("ddpg", "sac"))  # TD3's target policy smoothing
# Keys that only some algorithms read: one given for another algorithm is refused instead of being
# ignored (PPO trains its one network at --actor-lr, so a --critic-lr would change nothing).
READ_BY: dict[str, tuple[str, ...]] = {
    **{k: _OFF_POLICY for k in ("critic_lr", "tau", "policy_delay", "batch_size", "updates_per_step",
                                "learning_starts", "buffer_size", "save_buffer", "action_ramp", "action_ramp_start")},
    "exploration_noise": tuple(a for a in _OFF_POLICY if a != "sac"),  # SAC explores by sampling its policy
    "target_noise": _SMOOTHED_TARGET,
    "target_noise_clip": _SMOOTHED_TARGET,
    "alpha": ("sac",),
    "auto_alpha": ("sac",),
    **{f"ppo_{k}": ("ppo",) for k in PPO_KEYS},
}

_AGENT = AgentConfig()
_PPO = PPOConfig()

# ------------------------------------------------------------------------------------------------
# Fields
# ------------------------------------------------------------------------------------------------

# metadata keys: kind (int, float, bool, str, ints, json), help, low / high (bounds), low_open
# (low excluded), empty (ints: [] allowed, meaning what the help says), choices, flag (default
# --<name-with-dashes>), group, action (argparse's, for bools)
GROUPS = {
    "agent": "agent hyperparameters (defaults: the paper's Table 3 and TD3's usual values)",
    "ppo": "PPO (--algo ppo; it shares --actor-lr as its learning rate, --gamma and --hidden)",
}


def _field(kind: str, default: Any, help: str, **meta: Any) -> Any:
    if isinstance(default, (list, dict)):
        value = default
        return dataclasses.field(default_factory=lambda: json.loads(json.dumps(value)),
                                 metadata=dict(kind=kind, help=help, **meta))
    return dataclasses.field(default=default, metadata=dict(kind=kind, help=help, **meta))


def integer(default, help, low=1, **meta):
    return _field("int", default, help, low=low, **meta)


def number(default, help, low=None, high=None, low_open=False, **meta):
    return _field("float", default, help, low=low, high=high, low_open=low_open, **meta)


def switch(default, help, action="store_true", **meta):
    return _field("bool", default, help, action=action, **meta)


def choice(default, help, choices, **meta):
    return _field("str", default, help, choices=tuple(choices), **meta)


@dataclasses.dataclass(frozen=True)
class RunConfig:
    algo: str = choice("retd3", "algorithm (default retd3)", ALGORITHM_NAMES)
    n_critics: int = integer(_AGENT.n_critics, "critics in the ensemble, N >= 2 for retd3, retd3_pair and retd3_mean "
                                               "(default 4; td3 and sac: 2, ddpg: 1)")
    num_envs: int = integer(512, "parallel envs per seed (default 512; paper preset 1, fast 1024)")
    total_steps: int = integer(1_000_000, "env steps (transitions) per seed, rounded up to whole reports "
                                          "(default 5e6; paper preset 1e6)")
    seeds: list = _field("ints", [0], "seeds trained side by side in one jit (default 0)", low=None)
    preset: str = choice("parallel", "parallel (default): batch and updates scaled to --num-envs; paper: Table 3 "
                                     "literally (with --num-envs N, still one update of batch 256 per env step: N per "
                                     "batched step); fast: FastTD3's settings for a quadruped in MuJoCo Playground "
                                     "(1024 envs, batch 32768, 8 updates per batched step, wider networks, gamma "
                                     "0.97; docs/training.md), off-policy algorithms only", PRESETS)
    batch_size: int = integer(None, "gradient batch (default: preset)")
    updates_per_step: int = integer(None, "gradient updates per batched env step (default: preset; paper: "
                                          "--num-envs, fast: 8)")
    learning_starts: int = integer(10_000, "random-action env steps before learning (default 1e4; fast preset 0: "
                                           "the noisy policy acts from the start)", low=0)
    buffer_size: int = integer(_AGENT.buffer_capacity, "replay capacity in transitions (default 1e6; fast preset "
                                                       "10240 x --num-envs)")
    steps_per_chunk: int = integer(None, "batched env steps per compiled chunk (default: derived)")
    eval_every: int = integer(None, "env steps between evaluations (default total/10)")
    eval_episodes: int = integer(walking.MIN_EPISODES, "deterministic episodes per evaluation and seed, each from a "
                                                       "fresh start state; the walking rate is over these (default 16)")
    checkpoint_every: int = integer(None, "env steps between checkpoints (default total/10)")
    save_buffer: bool = switch(False, "include the replay buffer in checkpoints")
    keep_checkpoints: int = integer(2, "checkpoints kept on disk, the newest (default 2); 0 keeps every one, "
                                       "for measures over training such as retd3_jax.q_bias", low=0)
    hidden: list = _field("ints", list(_AGENT.hidden), "hidden layer sizes of the actor, PPO's value network and "
                                                       "the critics unless --critic-hidden (default 256 256; fast "
                                                       "preset 512 256 128)", low=1)
    critic_hidden: list = _field("ints", list(_AGENT.critic_hidden), "off-policy algorithms: the critics' hidden layer "
                                                                     "sizes (default: --hidden's; fast preset 1024 512 "
                                                                     "256)", low=1, empty=True)
    critic_layer_norm: bool = switch(_AGENT.critic_layer_norm, "off-policy algorithms: LayerNorm after each hidden "
                                                               "Dense layer of every critic (default off)",
                                     action=argparse.BooleanOptionalAction, group="agent")
    actor_lr: float = number(_AGENT.actor_lr, "actor Adam learning rate (default 3e-4)", low=0, low_open=True,
                             group="agent")
    critic_lr: float = number(_AGENT.critic_lr, "critic Adam learning rate (default 3e-4; paper preset 3e-3, Table 3)",
                              low=0, low_open=True, group="agent")
    gamma: float = number(_AGENT.gamma, "discount, in [0, 1] (default 0.99; fast preset 0.97)", low=0, high=1,
                          group="agent")
    tau: float = number(_AGENT.tau, "soft target update rate, in (0, 1] (default 0.005; fast preset 0.1)", low=0,
                        high=1, low_open=True, group="agent")
    policy_delay: int = integer(_AGENT.policy_delay, "critic updates per actor update (default 2; ddpg and sac: 1)",
                                group="agent")
    exploration_noise: float = number(_AGENT.exploration_noise, "std of the Gaussian exploration noise on the [-1, 1] "
                                                                "action (default 0.1; fast preset 0.5)", low=0,
                                      group="agent")
    target_noise: float = number(_AGENT.target_noise, "target smoothing sigma (default 0.2)", low=0, group="agent")
    target_noise_clip: float = number(_AGENT.target_noise_clip, "target smoothing clip c (default 0.5)", low=0,
                                      group="agent")
    alpha: float = number(_AGENT.alpha, "SAC entropy temperature (default 0.2, the paper's)", low=0, low_open=True,
                          group="agent")
    auto_alpha: bool = switch(_AGENT.auto_alpha, "SAC: learn the temperature towards entropy -act_dim, starting from "
                                                 "--alpha", group="agent")
    normalize_observations: bool = switch(None, "running mean / std normalisation of the observations the networks "
                                                "see, folded into the exported policy (default: on; off for the "
                                                "off-policy algorithms of --preset paper, as in Table 3)",
                                          action=argparse.BooleanOptionalAction)
    env: dict = _field("json", {}, 'LaikagoWalk config overrides, e.g. \'{"episode_length": 300, "reward": '
                                   '{"velocity_scale": 250}}\', or a named set of them: robust (rough ground, '
                                   'randomised model, pushes; docs/terrain.md), newton2_soft (2 solver '
                                   'iterations, MuJoCo\'s default toe contact; docs/model.md), paper_reward (the '
                                   'paper\'s r_v: no velocity cap, no drift penalty)', flag="--env-config")
    start_states: str = choice(envs.DEFAULT_START_STATES,
                               "fixed (default): each env restarts every training episode from its own first random "
                               "start state (Brax's AutoResetWrapper); fresh: a new random start state for every "
                               "episode, which trained worse at 128 envs (docs/training.md). Evaluations always draw "
                               "fresh starts", envs.START_STATES)
    overlap_learning: bool = switch(False, "experimental, off-policy algorithms: each step's gradient updates sample "
                                           "the buffer as it was before the step, so that the GPU runs them and the "
                                           "env step at once; needs --updates-per-step to be a multiple of "
                                           "--policy-delay; 1.07-1.09x the env steps/s on an H100 (docs/benchmarks.md, "
                                           "\"Concurrent CUDA graphs\"); a resume keeps the run's setting unless given "
                                           "either form", action=argparse.BooleanOptionalAction)
    action_ramp: int = integer(0, "off-policy algorithms: env steps over which the policy's authority over the "
                                  "residual range grows linearly from --action-ramp-start to all of it, a "
                                  "curriculum for a large action_scale (default 0: all of it from the start; "
                                  "docs/terrain.md)", low=0)
    action_ramp_start: float = number(0.2, "off-policy algorithms: the fraction of the residual range the policy "
                                           "commands at the start of --action-ramp (default 0.2)", low=0, high=1)
    progress: bool = switch(True, "no progress bar", action="store_false", flag="--no-progress")
    snapshots: bool = switch(False, "export every seed's policy at every evaluation to RUN_DIR/snapshots/")
    ppo_unroll_length: int = integer(_PPO.unroll_length, "env steps per env per rollout (default 32)", group="ppo")
    ppo_num_minibatches: int = integer(_PPO.num_minibatches, "minibatches per epoch (default 8)", group="ppo")
    ppo_update_epochs: int = integer(_PPO.update_epochs, "epochs per rollout (default 4)", group="ppo")
    ppo_gae_lambda: float = number(_PPO.gae_lambda, "GAE lambda, in [0, 1] (default 0.95)", low=0, high=1, group="ppo")
    ppo_clip_eps: float = number(_PPO.clip_eps, "surrogate clip epsilon (default 0.2)", low=0, low_open=True,
                                 group="ppo")
    ppo_entropy_coef: float = number(_PPO.entropy_coef, "entropy bonus weight (default 0)", low=0, group="ppo")


FIELDS = {f.name: f for f in dataclasses.fields(RunConfig)}


def flag(name: str) -> str:
    """The command-line flag that sets config key `name`."""
    meta = FIELDS[name].metadata if name in FIELDS else {}
    return meta.get("flag") or "--" + name.replace("_", "-")


def defaults() -> dict[str, Any]:
    """Every key's default before presets and derivation (None: derived)."""
    return dataclasses.asdict(RunConfig())


# The presets: what each changes from the defaults, before the explicit overrides.
PRESET_VALUES: dict[str, dict[str, Any]] = {
    # Table 3 literally: one env, batch 256, one gradient update per env step, 1M env steps. With
    # --num-envs N, still one update per env step: N per batched step (derived in resolve_config).
    "paper": dict(num_envs=1, batch_size=256, total_steps=1_000_000),
    # Measured on the H100 (docs/training.md): with batches of 4096 the paper's critic lr 3e-3
    # learned slower than 3e-4. At the README's 512 envs, three seeds walked from 1.75M env steps
    # and all three at 5M ("The README command on the H100"); 1M is too few updates.
    "parallel": dict(critic_lr=PARALLEL_CRITIC_LR, total_steps=PARALLEL_TOTAL_STEPS),
    # FastTD3 (Seo et al. 2025) as its repository sets it for MuJoCo Playground's Go1 joystick task,
    # the nearest of its tasks to this one; not yet measured here. Source lines, and what of FastTD3
    # is not implemented (its distributional critic, per-env noise scales, ...): docs/training.md.
    # The algorithm stays --algo's (RE-TD3 by default: its random pair and mean-of-N actor loss).
    "fast": dict(num_envs=1024, batch_size=32768, updates_per_step=8, hidden=[512, 256, 128],
                 critic_hidden=[1024, 512, 256], gamma=0.97, tau=0.1, actor_lr=3e-4, critic_lr=3e-4,
                 target_noise=0.2, target_noise_clip=0.5, exploration_noise=0.5, learning_starts=0,
                 total_steps=PARALLEL_TOTAL_STEPS),
}


def default_normalization(algo: str, preset: str) -> bool:
    """Whether a run normalises observations unless told: every learner does, except the paper
    preset's off-policy learners, which keep Table 3's setup (no normalisation). At the default
    command's settings RE-TD3 walks in 6 of 10 seeds with it and in 1 without (docs/results.md)."""
    return algo == "ppo" or preset != "paper"


def legacy_normalization(algo: str) -> bool:
    """What a run saved before the option existed trained with: only PPO normalised."""
    return algo == "ppo"


def resolve_config(overrides: dict[str, Any]) -> dict[str, Any]:
    """Defaults <- preset <- explicit overrides (None: not given), then derived sizes; validated,
    JSON-able."""
    unknown = set(overrides) - set(FIELDS)
    if unknown:
        raise ValueError(f"unknown config keys: {sorted(unknown)}")
    preset = overrides.get("preset") or "parallel"
    if preset not in PRESETS:
        raise ValueError(f"{flag('preset')} must be one of {PRESETS}, got {preset!r}")
    cfg = defaults()
    cfg.update(PRESET_VALUES[preset])
    unset = dict(cfg)
    cfg.update({k: v for k, v in overrides.items() if v is not None})
    algo = cfg["algo"]
    if overrides.get("n_critics") is None and algo in FIXED_CRITICS:
        cfg["n_critics"] = FIXED_CRITICS[algo]
    if cfg["normalize_observations"] is None:
        cfg["normalize_observations"] = default_normalization(algo, preset)
    if overrides.get("policy_delay") is None and algo in ("ddpg", "sac"):
        cfg["policy_delay"] = 1  # delayed policy updates are TD3's; DDPG and SAC update every step
    _check_field(cfg, "num_envs")
    _check_field(cfg, "total_steps")
    n = cfg["num_envs"]
    if preset == "fast" and overrides.get("buffer_size") is None:
        cfg["buffer_size"] = FAST_BUFFER_PER_ENV * n
    if cfg["batch_size"] is None:
        # Large batches keep the GPU busy; fewer, larger updates than Table 3 per collected
        # transition (docs/benchmarks.md has the measurements behind these choices).
        cfg["batch_size"] = int(min(4096, max(256, 2 * n)))
    if cfg["updates_per_step"] is None:
        # paper: Table 3's one update per env step; parallel: REPLAY_RATIO gradient samples per transition
        cfg["updates_per_step"] = n if preset == "paper" else max(1, math.ceil(REPLAY_RATIO * n / cfg["batch_size"]))
    if cfg["eval_every"] is None:
        cfg["eval_every"] = max(1, cfg["total_steps"] // EVALUATIONS_PER_RUN)
    if cfg["checkpoint_every"] is None:
        cfg["checkpoint_every"] = max(1, cfg["total_steps"] // CHECKPOINTS_PER_RUN)
    if cfg["steps_per_chunk"] is None:
        _check_field(cfg, "eval_every")
        _check_field(cfg, "checkpoint_every")
        report = min(cfg["eval_every"], cfg["checkpoint_every"], max(cfg["total_steps"] // 20, n))
        cfg["steps_per_chunk"] = max(1, report // n)
    # The whole env config, not just the overrides: a later change of an env default must not
    # change a run that is resumed or replayed.
    if not isinstance(cfg["env"], dict):
        raise ValueError(f"{flag('env')} must be a JSON object, got {cfg['env']!r}")
    cfg["env"] = envs.resolved_config(**cfg["env"])
    validate(cfg)
    for key, readers in READ_BY.items():
        if algo not in readers and overrides.get(key) is not None and overrides[key] != unset[key]:
            raise ValueError(f"{flag(key)} is read only by {', '.join(readers)}; {flag('algo')} {algo} ignores it")
    return cfg


# ------------------------------------------------------------------------------------------------
# Validation
# ------------------------------------------------------------------------------------------------


def _check_field(cfg: dict[str, Any], name: str) -> None:
    """Type, finiteness, bounds and choices of one field, from its metadata."""
    meta, value = FIELDS[name].metadata, cfg[name]
    kind, low, high = meta["kind"], meta.get("low"), meta.get("high")
    where = flag(name)
    if kind == "bool":
        if not isinstance(value, bool):
            raise ValueError(f"{where} must be true or false, got {value!r}")
        return
    if kind == "str":
        if value not in meta["choices"]:
            raise ValueError(f"{where} must be one of {list(meta['choices'])}, got {value!r}")
        return
    if kind == "json":
        if not isinstance(value, dict):
            raise ValueError(f"{where} must be a JSON object, got {value!r}")
        return
    values = value if kind == "ints" else [value]
    if kind == "ints" and (not isinstance(value, list) or not (value or meta.get("empty"))):
        raise ValueError(f"{where} must be a list of integers, got {value!r}")
    for v in values:
        if kind in ("int", "ints"):
            if isinstance(v, bool) or not isinstance(v, int):
                raise ValueError(f"{where} must be {_bounds('an integer', low, high, False)}, got {v!r}")
        elif isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ValueError(f"{where} must be {_bounds('a finite number', low, high, meta.get('low_open'))}, got {v!r}")
        below = low is not None and (v <= low if meta.get("low_open") else v < low)
        if below or (high is not None and v > high):
            noun = "an integer" if kind in ("int", "ints") else "a number"
            raise ValueError(f"{where} must be {_bounds(noun, low, high, meta.get('low_open'))}, got {v!r}")


def _bounds(noun: str, low, high, low_open) -> str:
    if low is not None and high is not None:
        return f"{noun} in {'(' if low_open else '['}{low:g}, {high:g}]"
    if low is not None:
        return f"{noun} {'>' if low_open else '>='} {low:g}"
    return noun


def validate(cfg: dict[str, Any]) -> None:
    """The one check of a resolved config (`resolve_config`, or a saved run's): ValueError naming
    the flag of the first bad value."""
    unknown = set(cfg) - set(FIELDS)
    if unknown:
        raise ValueError(f"unknown config keys: {sorted(unknown)}")
    missing = set(FIELDS) - set(cfg)
    if missing:
        raise ValueError(f"config lacks {sorted(missing)}")
    for name in FIELDS:
        _check_field(cfg, name)
    f = flag
    algo = cfg["algo"]
    critics = critic_count_error(algo, cfg["n_critics"]) if algo != "ppo" else (
        None if cfg["n_critics"] == 1 else f"ppo uses exactly 1 value network, got {cfg['n_critics']}")
    if critics:
        raise ValueError(f"{f('n_critics')}: {critics}")
    if algo == "ppo" and cfg["preset"] == "fast":
        raise ValueError(f"{f('preset')} fast is FastTD3's off-policy recipe; ppo takes --preset parallel or paper")
    for name in ("critic_hidden", "critic_layer_norm"):
        if algo == "ppo" and cfg[name]:
            raise ValueError(f"{f(name)} is for the off-policy algorithms' critics; ppo's value network has "
                             f"{f('hidden')}'s layers and no LayerNorm")
    if cfg["batch_size"] > cfg["buffer_size"]:
        raise ValueError(f"{f('batch_size')} {cfg['batch_size']} is larger than {f('buffer_size')} {cfg['buffer_size']}")
    if cfg["num_envs"] > cfg["buffer_size"]:
        raise ValueError(f"{f('num_envs')} {cfg['num_envs']} is larger than {f('buffer_size')} {cfg['buffer_size']}")
    if len(set(cfg["seeds"])) != len(cfg["seeds"]):
        raise ValueError(f"{f('seeds')} must be distinct integers, got {cfg['seeds']}")
    if algo == "ppo" and cfg["overlap_learning"]:
        raise ValueError(f"{f('overlap_learning')} is for the off-policy algorithms; ppo learns from its own rollouts")
    if cfg["overlap_learning"] and cfg["updates_per_step"] % cfg["policy_delay"]:
        raise ValueError(f"{f('overlap_learning')} needs {f('updates_per_step')} ({cfg['updates_per_step']}) to be "
                         f"a multiple of {f('policy_delay')} ({cfg['policy_delay']})")
    import jax  # the device count; imported here so that building the flags needs no JAX

    ndev = jax.device_count()
    if algo == "ppo":
        samples = cfg["num_envs"] * cfg["ppo_unroll_length"]
        if samples % cfg["ppo_num_minibatches"]:
            raise ValueError(f"{f('num_envs')} x {f('ppo_unroll_length')} = {samples} samples per rollout "
                             f"do not split into {f('ppo_num_minibatches')} {cfg['ppo_num_minibatches']} equal minibatches")
        if ndev > 1:
            raise ValueError(f"{f('algo')} ppo runs on one device for now; jax sees {ndev} "
                             "(restrict it, e.g. CUDA_VISIBLE_DEVICES=0)")
        # The device counts env steps and gradient updates in int32 (JAX's default without x64), and
        # a run may overshoot total_steps by up to one chunk.
        pcfg = ppo_config(cfg)
        counted_steps = cfg["total_steps"] + pcfg.transitions_per_chunk
        iterations = -(-counted_steps // (cfg["num_envs"] * pcfg.ppo.unroll_length))
        counted_updates = iterations * pcfg.ppo.update_epochs * pcfg.ppo.num_minibatches
    else:
        counted_steps = cfg["total_steps"] + cfg["num_envs"] * cfg["steps_per_chunk"]
        counted_updates = (cfg["total_steps"] // cfg["num_envs"] + cfg["steps_per_chunk"]) * cfg["updates_per_step"]
    if max(counted_steps, counted_updates) > INT32_MAX:
        raise ValueError(f"{f('total_steps')} {cfg['total_steps']} is too large: env steps and gradient updates "
                         f"are counted in int32 on the device, at most {INT32_MAX} including the last chunk")
    if cfg["num_envs"] % ndev:
        raise ValueError(f"{f('num_envs')} {cfg['num_envs']} does not divide across {ndev} devices")
    if envs.resolved_config(**cfg["env"]) != cfg["env"]:  # refuses unknown or invalid env keys, non-finite values
        raise ValueError(f"{f('env')}: not a whole LaikagoWalk config")


# ------------------------------------------------------------------------------------------------
# The algorithms' own configs
# ------------------------------------------------------------------------------------------------


def ppo_config(cfg: dict[str, Any]):
    """The PPO run of `cfg`: a chunk is about `steps_per_chunk` batched env steps, in whole rollouts."""
    from retd3_jax.ppo_training import PPOTrainConfig

    pcfg = PPOConfig(lr=cfg["actor_lr"], gamma=cfg["gamma"], hidden=tuple(cfg["hidden"]),
                     normalize_observations=cfg["normalize_observations"], **{k: cfg[f"ppo_{k}"] for k in PPO_KEYS})
    iterations = max(1, round(cfg["steps_per_chunk"] / pcfg.unroll_length))
    return PPOTrainConfig(ppo=pcfg, num_envs=cfg["num_envs"], iterations_per_chunk=iterations)


def train_config(cfg: dict[str, Any]):
    """The off-policy run of `cfg`."""
    from retd3_jax.training import TrainConfig

    agent = AgentConfig(
        algo=cfg["algo"], n_critics=cfg["n_critics"], critic_lr=cfg["critic_lr"], actor_lr=cfg["actor_lr"],
        gamma=cfg["gamma"], tau=cfg["tau"], batch_size=cfg["batch_size"], buffer_capacity=cfg["buffer_size"],
        policy_delay=cfg["policy_delay"], target_noise=cfg["target_noise"],
        target_noise_clip=cfg["target_noise_clip"], exploration_noise=cfg["exploration_noise"],
        hidden=tuple(cfg["hidden"]), critic_hidden=tuple(cfg["critic_hidden"]),
        critic_layer_norm=cfg["critic_layer_norm"], alpha=cfg["alpha"], auto_alpha=cfg["auto_alpha"],
        normalize_observations=cfg["normalize_observations"],
    )
    return TrainConfig(agent=agent, num_envs=cfg["num_envs"], learning_starts=cfg["learning_starts"],
                       updates_per_step=cfg["updates_per_step"], steps_per_chunk=cfg["steps_per_chunk"],
                       overlap_learning=cfg["overlap_learning"], action_ramp_steps=cfg["action_ramp"],
                       action_ramp_start=cfg["action_ramp_start"])


# ------------------------------------------------------------------------------------------------
# The command line
# ------------------------------------------------------------------------------------------------


def parse_integer(text: str) -> int:
    try:
        value = float(text)  # accepts 1e6
    except ValueError:
        value = float("nan")
    if not value.is_integer():
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}")
    return int(value)


def _parse_number(text: str) -> float:
    try:
        return float(text)  # nan and inf parse, and `validate` refuses them naming the flag
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None


def parse_env_config(text: str) -> dict:
    """--env-config: a JSON object of LaikagoWalk overrides, or the name of one of
    `envs.NAMED_CONFIGS` (its overrides)."""
    from retd3_jax.envs.laikago import NAMED_CONFIGS

    if text.strip() in NAMED_CONFIGS:
        return json.loads(json.dumps(NAMED_CONFIGS[text.strip()]))  # a copy the run may change
    if not text.lstrip().startswith("{"):
        raise argparse.ArgumentTypeError(f"expected a JSON object or one of {sorted(NAMED_CONFIGS)}, got {text!r}")
    return parse_json_object(text)


def parse_json_object(text: str) -> dict:
    try:
        value = json.loads(text)
    except json.JSONDecodeError as e:
        raise argparse.ArgumentTypeError(f"not valid JSON ({e}): {text!r}") from None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"expected a JSON object, got {text!r}")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """One flag per field of RunConfig, each defaulting to None ("not given": the preset's, the
    derived or the saved run's value). Flags only parse: bounds are `validate`'s."""
    groups = {name: parser.add_argument_group(title) for name, title in GROUPS.items()}
    for name, field in FIELDS.items():
        meta = field.metadata
        kw: dict[str, Any] = dict(dest=name, default=None, help=meta["help"].replace("%", "%%"))
        kind = meta["kind"]
        if kind == "bool":
            kw["action"] = meta["action"]
        elif kind == "str":
            kw["choices"] = list(meta["choices"])
        elif kind == "json":
            kw.update(type=parse_env_config if name == "env" else parse_json_object, metavar="JSON")
        else:
            kw["type"] = _parse_number if kind == "float" else parse_integer
            if kind == "ints":
                kw["nargs"] = "+"
        groups.get(meta.get("group"), parser).add_argument(flag(name), **kw)
