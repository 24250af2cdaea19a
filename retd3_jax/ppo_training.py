"""PPO training: rollout and update in one jitted `lax.scan`, several seeds in one `jax.vmap`.

One iteration: act unroll_length times in all num_envs envs with the stochastic policy (a
`lax.scan`), then `ppo.update` on those num_envs * unroll_length transitions. `train_chunk`
scans `iterations_per_chunk` iterations and returns chunk metrics; the host only logs between
chunks, as with `retd3_jax.training`.

The env must be wrapped by `retd3_jax.envs.wrap_for_training` (see its contract): the value of a
truncated step is bootstrapped from info['final_obs'], a fall is not bootstrapped.

Chunk metrics (scalars per seed; NaN where a count is zero), the names of `retd3_jax.training`:
  env_steps, updates, episodes          counters (updates: minibatch updates in the chunk;
                                        episodes: ended within the chunk)
  critic_loss                           value MSE against the GAE return targets
  actor_loss                            clipped surrogate loss, as minimised
  q_mean, target_mean                   mean value prediction and mean return target
  reward_per_step                       mean reward over all envs and steps of the chunk
  episode_return, episode_length        means over the episodes that ended in the chunk
  episode_sum/<m>                       mean over those episodes of the per-episode sum of state.metrics[m]
  step/<m>                              mean over all envs and steps of state.metrics[m]
and PPO's own:
  entropy, approx_kl, clip_fraction     means over the chunk's minibatch updates
  policy_std                            mean over action dims of exp(log_std) at the end of the chunk
Losses and PPO statistics are means over minibatch updates (every iteration does the same number,
so the mean of the per-iteration means is exact); env statistics are sums and counts inside the scan.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

import jax
import jax.numpy as jnp
from brax.envs.base import Env, State
from flax import struct

from retd3_jax.agents import ppo
from retd3_jax.agents.ppo import PPOAgent, PPOConfig, Rollout
from retd3_jax.envs.wrappers import terminated
from retd3_jax.training import obs_action_sizes, over_seeds

UPDATE_METRICS = ("critic_loss", "actor_loss", "q_mean", "target_mean", "entropy", "approx_kl", "clip_fraction")


@dataclasses.dataclass(frozen=True)
class PPOTrainConfig:
    """The jitted loop's static settings. A run builds them with `retd3_jax.config.ppo_config` from
    its checked config (num_envs * unroll_length must split into num_minibatches); built directly,
    their values are the caller's to check."""

    ppo: PPOConfig = dataclasses.field(default_factory=PPOConfig)
    num_envs: int = 256
    iterations_per_chunk: int = 1  # PPO iterations (rollout + update) per train_chunk call

    @property
    def steps_per_chunk(self) -> int:
        """Batched env steps per chunk (each is num_envs transitions), as in TrainConfig."""
        return self.iterations_per_chunk * self.ppo.unroll_length

    @property
    def transitions_per_chunk(self) -> int:
        return self.num_envs * self.steps_per_chunk


@struct.dataclass
class PPOTrainState:
    agent: PPOAgent
    env_state: State
    env_steps: jax.Array  # int32 transitions collected over all envs (overflows past 2**31)
    rng: jax.Array
    buffer: Any = None  # PPO has no replay buffer; the field is there for code shared with off-policy runs


def make_pure_ppo_fns(env: Env, config: PPOTrainConfig) -> tuple[Callable, Callable]:
    """Un-jitted single-seed `init(key)` and `train_chunk(train_state)`, for composing with vmap / jit."""
    obs_dim, act_dim = obs_action_sizes(env)
    pcfg = config.ppo
    T, B = pcfg.unroll_length, config.num_envs

    def init(key: jax.Array) -> PPOTrainState:
        agent_key, env_key, rng = jax.random.split(key, 3)
        return PPOTrainState(
            agent=ppo.init_agent(agent_key, obs_dim, act_dim, pcfg),
            env_state=env.reset(jax.random.split(env_key, B)),
            env_steps=jnp.zeros((), jnp.int32),
            rng=rng,
        )

    def rollout(agent: PPOAgent, env_state: State, key: jax.Array):
        """T steps of the stochastic policy in all envs: (last env state, Rollout, per-step sums)."""

        def env_step(state, key):
            obs = state.obs
            action, log_prob = ppo.sample_action(agent, obs, key)
            state = env.step(state, jnp.clip(action, -1.0, 1.0))
            transition = Rollout(
                obs=obs,
                action=action,
                log_prob=log_prob,
                reward=state.reward,
                done=state.done,
                terminated=terminated(state),
                final_obs=state.info["final_obs"],
            )
            # Sums and counts, not means, so the chunk averages are exact. Brax's episode_metrics
            # hold each episode's running sums; where episode_done they are that episode's totals.
            ended = state.info["episode_done"]
            sums = {
                "reward": jnp.sum(state.reward),
                "episodes": jnp.sum(ended),
                **{f"episode/{k}": jnp.sum(jnp.where(ended, v, 0.0)) for k, v in state.info["episode_metrics"].items()},
                **{f"step/{k}": jnp.mean(v) for k, v in state.metrics.items()},
            }
            return state, (transition, sums)

        env_state, (transitions, sums) = jax.lax.scan(env_step, env_state, jax.random.split(key, T))
        return env_state, transitions, sums

    def iteration(ts: PPOTrainState, _):
        rng, rollout_key, update_key = jax.random.split(ts.rng, 3)
        env_state, transitions, env_sums = rollout(ts.agent, ts.env_state, rollout_key)
        agent, update_metrics = ppo.update(ts.agent, transitions, update_key)
        ts = PPOTrainState(agent=agent, env_state=env_state, env_steps=ts.env_steps + T * B, rng=rng)
        return ts, (jax.tree.map(jnp.sum, env_sums), update_metrics)

    def train_chunk(ts: PPOTrainState) -> tuple[PPOTrainState, dict[str, jax.Array]]:
        n_iter = config.iterations_per_chunk
        ts, (env_sums, update_metrics) = jax.lax.scan(iteration, ts, None, length=n_iter)
        s = jax.tree.map(jnp.sum, env_sums)

        def ratio(num, den):
            return jnp.where(den > 0, num / jnp.maximum(den, 1.0), jnp.nan)

        metrics = {
            "env_steps": ts.env_steps,
            "reward_per_step": s["reward"] / (n_iter * T * B),
            "episodes": s["episodes"],
            "updates": jnp.float32(n_iter * pcfg.update_epochs * pcfg.num_minibatches),
            **{k: jnp.mean(update_metrics[k]) for k in UPDATE_METRICS},
            "policy_std": jnp.mean(jnp.exp(ppo.clamp_log_std(ts.agent.params.log_std))),
            "episode_return": ratio(s["episode/sum_reward"], s["episodes"]),
            "episode_length": ratio(s["episode/length"], s["episodes"]),
        }
        for k in env_sums:
            if k.startswith("episode/") and k not in ("episode/sum_reward", "episode/length"):
                metrics[f"episode_sum/{k[len('episode/'):]}"] = ratio(s[k], s["episodes"])
            elif k.startswith("step/"):
                metrics[k] = s[k] / (n_iter * T)
        return ts, metrics

    return init, train_chunk


def make_ppo_multi_seed(env: Env, config: PPOTrainConfig) -> tuple[Callable, Callable]:
    """Jitted `init(keys)`, keys of shape (S, 2), and `train_chunk(ts) -> (ts, metrics)`, ts donated.

    Every leaf of the PPOTrainState has a leading seed axis, counters included, and so has every
    metric. There is no lax.cond on a counter in the PPO loop, so a plain vmap over the whole
    state is all the seeds need.
    """
    if jax.device_count() > 1:
        raise ValueError(
            f"PPO is single-device for now, but jax.device_count() is {jax.device_count()}: "
            "restrict JAX to one device (e.g. CUDA_VISIBLE_DEVICES=0)"
        )
    init, train_chunk = make_pure_ppo_fns(env, config)
    return jax.jit(over_seeds(init)), jax.jit(over_seeds(train_chunk), donate_argnums=0)
