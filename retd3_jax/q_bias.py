"""Q-estimation bias: what the critics estimate at the visited (s, a) of deterministic evaluation
episodes, against the discounted Monte-Carlo return actually collected from there.

    python -m retd3_jax.q_bias exp/td3 abl/retd3_n2 exp/retd3_n4 abl/retd3_n10 --out q_bias/
    python -m retd3_jax.q_bias exp/retd3_n4 --tail extend --episodes 16 --out q_bias_extend/
    python -m retd3_jax.q_bias --merge a/q_bias.json b/q_bias.json --out q_bias/   # measured apart

For each checkpoint of each run directory (every seed of it at once): the policy pi is rolled out
deterministically from the evaluation's start states (`--episodes` of them per seed, one jitted
`lax.scan` over a vmapped env step, frozen after a fall as in the evaluation), and at every visited
state s_t, with a_t = pi(s_t), each estimator Q is compared with G_t = sum_k gamma^k r_{t+k}:

    critic_i   each critic of the ensemble
    mean       the ensemble mean (what RE-TD3's actor ascends)
    target     the algorithm's own target-style reduction of the critics: for RE-TD3 the min of a
               uniformly random pair of distinct critics, taken in expectation (the mean over all
               N (N - 1) / 2 pairs of their min, exact rather than sampled); for TD3 the min of its
               two (the same formula at N = 2); for DDPG its one critic (`TARGET_STYLE`)

bias = mean over the measured states of (Q - G), per seed; relative bias = bias / mean |G|. A
positive bias is overestimation. Over seeds: mean, population std, min, max and each seed's value.
`--critics target` measures the target networks instead of the online critics.

Truncation. An evaluation episode lasts T = episode_length steps; G_t needs the rewards after T,
which the episode does not have, and the critics, which bootstrap through truncation, estimate
the infinite-horizon value. Only states whose missing tail weighs at most `tolerance` are measured:
with H the smallest integer with gamma^H <= tolerance (459 for gamma 0.99 and 1e-2), a state is
measured when t + H <= L, L the rollout length, or when its episode ended with a fall (then G_t is
exact: the value after a termination is 0). The missing tail is then at most tolerance * max|V|.
`--tail truncate` (default) rolls out L = T steps, the evaluation episode itself: nothing is
extrapolated, but only t <= T - H is measured (the first 142 of 600 steps at gamma 0.99), unless the
episode fell. `--tail extend` rolls the same policy on for L = T + H - 1 steps, so every state of
the T-step episode is measured; the env is Markov in its simulator state (the generator's phase
comes from the simulated time), so past T the rollout is the policy's own continuation, though
there the observed base position leaves the range the policy trained on.

Supported: the algorithms of `TARGET_STYLE`, td3, retd3 and ddpg among them; not SAC, whose critics
estimate its stochastic policy's soft value, entropy bonus included, rather than the deterministic
policy's return, nor PPO, which has no Q critic.

Checkpoints: the run's checkpoints/ (orbax). Training keeps the newest two unless told otherwise,
so a curve of the bias against env steps needs a run trained with `--keep-checkpoints 0` (every
checkpoint kept; `--checkpoint-every` sets the curve's spacing).
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
from pathlib import Path
from typing import Any, Callable, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from retd3_jax import evaluation

DEFAULT_TOLERANCE = 1e-2
# How each algorithm reduces its critics in its target: the min of a uniformly random pair of
# distinct critics, of the fixed pair (0, 1), or its only critic. retd3_pair and retd3_mean name
# RE-TD3's two changes one at a time: the random-pair target with TD3's actor loss, and TD3's
# fixed-pair target with the mean-of-N actor loss.
TARGET_STYLE = {"retd3": "random_pair", "retd3_pair": "random_pair", "td3": "first_pair", "retd3_mean": "first_pair",
                "ddpg": "first"}
SUPPORTED_ALGOS = tuple(TARGET_STYLE)
TAILS = ("truncate", "extend")
CRITICS = ("online", "target")


class Trajectories(NamedTuple):
    """Deterministic episodes, leading axes (episodes, steps): the state observed before step t,
    the action taken there, its reward (0 once the episode has ended), whether the episode was
    still running at t, and whether step t ended it with a termination (a fall)."""

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    alive: jax.Array
    terminated: jax.Array


def horizon(gamma: float, tolerance: float = DEFAULT_TOLERANCE) -> int:
    """The smallest H with gamma^H <= tolerance: a return missing everything after H steps misses at
    most tolerance times the value."""
    if not 0.0 < gamma < 1.0:
        raise ValueError(f"gamma must be in (0, 1) for a finite horizon, got {gamma}")
    if not 0.0 < tolerance < 1.0:
        raise ValueError(f"tolerance must be in (0, 1), got {tolerance}")
    h = math.ceil(math.log(tolerance) / math.log(gamma))
    return h if gamma ** h <= tolerance else h + 1  # guard the float rounding of the ratio


def rollout_length(episode_length: int, gamma: float, tail: str, tolerance: float = DEFAULT_TOLERANCE) -> int:
    """Steps to roll out for `tail` (module docstring): the episode, or the episode and the horizon."""
    if tail not in TAILS:
        raise ValueError(f"tail must be one of {TAILS}, got {tail!r}")
    return episode_length if tail == "truncate" else episode_length + horizon(gamma, tolerance) - 1


def make_rollout(env, length: int, policy: Callable[[Any, jax.Array], jax.Array] | None = None):
    """`rollout(actor_params, keys) -> Trajectories` of `length` deterministic steps per key, one
    set of actor params per episode (leading axis); `policy(params, obs)` defaults to the agents'
    deterministic action. A scan over a vmapped step of `env.unwrapped`, frozen once done."""
    if policy is None:
        from retd3_jax.agents.off_policy import act_deterministic as policy
    base = getattr(env, "unwrapped", env)

    def step(params, carry):
        state, running = carry
        action = policy(params, state.obs)
        stepped = base.step(state, action)
        ended = running * stepped.done
        trace = (state.obs, action, running * stepped.reward, running, ended)
        state = jax.tree.map(lambda new, old: jnp.where(running > 0, new, old), stepped, state)
        return (state, running * (1.0 - stepped.done)), trace

    batched = jax.vmap(step)

    def rollout(actor_params, keys):
        state = jax.vmap(base.reset)(keys)
        running = jnp.ones(keys.shape[:1], jnp.float32)
        _, trace = jax.lax.scan(lambda c, _: batched(actor_params, c), (state, running), None, length=length)
        return Trajectories(*(jnp.swapaxes(x, 0, 1) for x in trace))

    return rollout


def discounted_returns(rewards: jax.Array, gamma: float) -> jax.Array:
    """G_t = r_t + gamma G_{t+1} along the last axis, G_L = 0."""
    def back(g, r):
        g = r + gamma * g
        return g, g

    moved = jnp.moveaxis(rewards, -1, 0)
    _, g = jax.lax.scan(back, jnp.zeros_like(moved[0]), moved, reverse=True)
    return jnp.moveaxis(g, 0, -1)


def measured(alive: np.ndarray, terminated: np.ndarray, h: int) -> np.ndarray:
    """Which states have a Monte-Carlo return within tolerance: alive, and either t + H <= L or in
    an episode that ended with a termination. Shapes (..., L)."""
    alive = np.asarray(alive) > 0
    length = alive.shape[-1]
    fell = np.any(np.asarray(terminated) > 0, axis=-1, keepdims=True)
    return alive & (fell | (np.arange(length) + h <= length))


def target_estimate(q: jax.Array, algo: str) -> jax.Array:
    """The algorithm's target-style reduction of critic estimates q (leading axis N), `TARGET_STYLE`:
    a random pair's min in expectation (the mean over all pairs of their min), the min of critics
    0 and 1, or critic 0."""
    if algo not in TARGET_STYLE:
        raise ValueError(f"q_bias supports {SUPPORTED_ALGOS}, not {algo!r} (see the module docstring)")
    style = TARGET_STYLE[algo]
    if style == "first":
        return q[0]
    if q.shape[0] < 2:
        raise ValueError(f"{algo} needs at least 2 critics, got {q.shape[0]}")
    pairs = itertools.combinations(range(q.shape[0]), 2) if style == "random_pair" else [(0, 1)]
    return jnp.mean(jnp.stack([jnp.minimum(q[a], q[b]) for a, b in pairs]), axis=0)


def estimates(q: jax.Array, algo: str) -> dict[str, jax.Array]:
    """Every estimator of the module docstring from q (leading axis N)."""
    out = {f"critic_{i}": q[i] for i in range(q.shape[0])}
    out["mean"] = jnp.mean(q, axis=0)
    out["target"] = target_estimate(q, algo)
    return out


def make_measure(env, q_fn: Callable[[Any, jax.Array, jax.Array], jax.Array], algo: str, gamma: float, length: int,
                 policy: Callable[[Any, jax.Array], jax.Array] | None = None):
    """Jitted `measure(actor_params, critic_params, keys) -> (estimates, G, alive, terminated)` over
    seeds: params with a leading seed axis, keys (seeds, episodes, 2); outputs (seeds, episodes,
    L). `q_fn(critic_params, obs, action) -> (N, batch)` is one seed's critic ensemble. The seeds'
    episodes run as one flat batch of the env (one vmap level of the env step, as the evaluation)."""
    target_estimate(jnp.zeros((2, 1)), algo)  # refuse an unsupported algorithm before compiling
    rollout = make_rollout(env, length, policy)

    def measure(actor_params, critic_params, keys):
        n_seeds, n_episodes = keys.shape[:2]
        flat_params = jax.tree.map(lambda p: jnp.repeat(p, n_episodes, axis=0), actor_params)
        traj = rollout(flat_params, keys.reshape(n_seeds * n_episodes, *keys.shape[2:]))
        traj = jax.tree.map(lambda x: x.reshape(n_seeds, n_episodes, *x.shape[1:]), traj)

        def seed_q(params, obs, action):  # (E, L, .) -> (N, E, L)
            q = q_fn(params, obs.reshape(-1, obs.shape[-1]), action.reshape(-1, action.shape[-1]))
            return q.reshape(q.shape[0], *obs.shape[:2])

        q = jax.vmap(seed_q)(critic_params, traj.obs, traj.action)  # (S, N, E, L)
        est = jax.vmap(lambda qs: estimates(qs, algo))(q)
        return est, discounted_returns(traj.reward, gamma), traj.alive, traj.terminated

    return jax.jit(measure)


def summarize(est: dict[str, Any], returns: Any, alive: Any, terminated: Any, h: int) -> dict[str, Any]:
    """Per seed and over seeds, each estimator's bias (mean of Q - G over the measured states) and
    relative bias (bias / mean |G|), from `make_measure`'s outputs."""
    returns = np.asarray(returns, np.float64)
    mask = measured(alive, terminated, h)
    n_seeds = returns.shape[0]
    states = mask.reshape(n_seeds, -1).sum(axis=1)
    if np.any(states == 0):
        raise ValueError(f"no measurable state for seed index {int(np.flatnonzero(states == 0)[0])}: with no fall, "
                         f"a state needs t + {h} <= the rollout length {mask.shape[-1]} (use --tail extend, or a "
                         "larger --tolerance)")
    per_seed = []
    for s in range(n_seeds):
        g = returns[s][mask[s]]
        entry = {"states": int(states[s]), "mc_return": float(g.mean()), "bias": {}, "relative_bias": {}}
        for name, q in est.items():
            err = np.asarray(q[s], np.float64)[mask[s]] - g
            entry["bias"][name] = float(err.mean())
            entry["relative_bias"][name] = float(err.mean() / np.abs(g).mean()) if np.abs(g).mean() > 0 else math.nan
        per_seed.append(entry)

    def spread(values):
        v = np.asarray(values, np.float64)
        return {"mean": float(v.mean()), "std": float(v.std()), "min": float(v.min()), "max": float(v.max()),
                "per_seed": v.tolist()}

    return {
        "per_seed": per_seed,
        "states": int(states.sum()),
        "mc_return": spread([p["mc_return"] for p in per_seed]),
        "bias": {name: spread([p["bias"][name] for p in per_seed]) for name in est},
        "relative_bias": {name: spread([p["relative_bias"][name] for p in per_seed]) for name in est},
    }


def critic_q_fn(config, act_dim: int) -> Callable[[Any, jax.Array, jax.Array], jax.Array]:
    """`q_fn` of an agent's critic ensemble: Q of every critic, shape (N, batch), on raw observations.
    Its params are `critic_inputs`'s."""
    from retd3_jax.agents.normalizer import normalize
    from retd3_jax.agents.off_policy import make_networks

    nets = make_networks(config, act_dim)
    if config.normalize_observations:
        return lambda params, obs, action: nets.critics.apply(params[0], normalize(params[1], obs), action)
    return lambda params, obs, action: nets.critics.apply(params, obs, action)


def critic_inputs(agent, critics: str) -> Any:
    """What `critic_q_fn` takes: the online or target critics' params, with the normaliser's stats if
    the agent normalises its observations."""
    params = agent.critic_params if critics == "online" else agent.target_critic_params
    return (params, agent.obs_stats) if agent.config.normalize_observations else params


def measure_agents(env, agent, keys: jax.Array, length: int, tolerance: float = DEFAULT_TOLERANCE,
                   critics: str = "online", measure=None) -> dict[str, Any]:
    """`summarize` of the bias of `agent` (an AgentState whose arrays have a leading seed axis, as
    in training) on `env`, episodes from `keys` (seeds, episodes, 2), `length` steps each.
    `measure` (from `make_measure`) reuses a compilation across checkpoints of one run."""
    if critics not in CRITICS:
        raise ValueError(f"critics must be one of {CRITICS}, got {critics!r}")
    cfg = agent.config
    if measure is None:
        measure = make_measure(env, critic_q_fn(cfg, agent.act_dim), cfg.algo, cfg.gamma, length)
    out = summarize(*measure(agent.deployed_actor(), critic_inputs(agent, critics), keys), horizon(cfg.gamma, tolerance))
    return dict(out, algo=cfg.algo, n_critics=cfg.n_critics, gamma=cfg.gamma, critics=critics,
                horizon=horizon(cfg.gamma, tolerance), rollout_length=length, tolerance=tolerance)


# ------------------------------------------------------------------------------------------------
# Run directories
# ------------------------------------------------------------------------------------------------


class RunAgents:
    """A run directory's env, config and checkpoints, each checkpoint's agent restored on request."""

    def __init__(self, run_dir: str | Path):
        from retd3_jax import envs, rundir, runner

        self.run_dir = Path(run_dir)
        try:
            self.cfg = rundir.load_run_config(self.run_dir, {})
        except rundir.RunError as e:  # its message about --resume aside
            raise ValueError(str(e).replace("--resume ", "")) from None
        if self.cfg["algo"] not in SUPPORTED_ALGOS:
            raise ValueError(f"{self.run_dir}: q_bias supports {SUPPORTED_ALGOS}, not {self.cfg['algo']!r}")
        self.env = envs.make("LaikagoWalk", **self.cfg["env"])
        wrapped = envs.wrap_for_training(self.env, self.env.config.episode_length, self.cfg["start_states"])
        init, _, _ = runner.make_trainer(self.cfg, wrapped)
        self.seeds = [int(s) for s in self.cfg["seeds"]]
        self.template = jax.eval_shape(init, jnp.stack([jax.random.PRNGKey(s) for s in self.seeds]))
        self.checkpoints = rundir.Checkpoints(self.run_dir / "checkpoints", bool(self.cfg["save_buffer"]))

    def steps(self) -> list[int]:
        return sorted(int(s) for s in self.checkpoints.manager.all_steps())

    def agent(self, step: int):
        """The AgentState (leading seed axis) saved at `step` env steps; ValueError if its shapes
        are not this run's."""
        stored = self.checkpoints.manager.restore(step)["state"]
        ts = self.checkpoints.apply(self.template, stored)
        for want, got in zip(jax.tree.leaves(self.template.agent), jax.tree.leaves(ts.agent)):
            if tuple(want.shape) != tuple(np.shape(got)):
                raise ValueError(f"{self.run_dir}: checkpoint {step} does not fit the run's networks "
                                 f"(an array of shape {np.shape(got)} where {tuple(want.shape)} belongs)")
        return jax.tree.map(jnp.asarray, ts.agent)

    def keys(self, episodes: int) -> jax.Array:
        """(seeds, episodes, 2): each seed's evaluation key split as the evaluation splits it, so
        with the run's eval_episodes these are the evaluation's own episodes."""
        return jnp.stack([jax.random.split(evaluation.evaluation_key(s), episodes) for s in self.seeds])

    def close(self) -> None:
        self.checkpoints.close()


def bias_over_training(run_dir: str | Path, episodes: int | None = None, tail: str = "truncate",
                       tolerance: float = DEFAULT_TOLERANCE, critics: str = "online",
                       steps: Sequence[int] | None = None) -> dict[str, Any]:
    """`measure_agents` at every checkpoint of `run_dir` (or those of `steps`), one compilation for
    all: {"run", "algo", "n_critics", "seeds", "episodes", ..., "checkpoints": [{"env_steps", ...}]}."""
    run = RunAgents(run_dir)
    try:
        available = run.steps()
        if not available:
            raise ValueError(f"{run.run_dir}: no checkpoints")
        wanted = list(available) if steps is None else [int(s) for s in steps]
        missing = sorted(set(wanted) - set(available))
        if missing:
            raise ValueError(f"{run.run_dir}: no checkpoint at env steps {missing}; there are {available}")
        episodes = int(episodes or run.cfg["eval_episodes"])
        if episodes < 1:
            raise ValueError(f"--episodes must be positive, got {episodes}")
        keys = run.keys(episodes)
        first = run.agent(wanted[0])
        cfg = first.config
        length = rollout_length(run.env.config.episode_length, cfg.gamma, tail, tolerance)
        measure = make_measure(run.env, critic_q_fn(cfg, first.act_dim), cfg.algo, cfg.gamma, length)
        points = []
        for step in wanted:
            agent = first if step == wanted[0] else run.agent(step)
            points.append(dict(measure_agents(run.env, agent, keys, length, tolerance, critics, measure), env_steps=step))
    finally:
        run.close()
    shared = ("algo", "n_critics", "gamma", "critics", "horizon", "rollout_length", "tolerance")
    return {"run": str(run.run_dir), "seeds": run.seeds, "episodes": episodes, "tail": tail,
            "episode_length": int(run.env.config.episode_length), **{k: points[0][k] for k in shared},
            "checkpoints": [{k: v for k, v in p.items() if k not in shared} for p in points]}


def label(result: dict[str, Any]) -> str:
    """The run's learner as the experiment tables name it, with N for RE-TD3 and its variants."""
    from retd3_jax.figures import DISPLAY

    name = DISPLAY.get(result["algo"], result["algo"].upper())
    return f"{name} (N={result['n_critics']})" if result["algo"].startswith("retd3") else name


def markdown(results: Sequence[dict[str, Any]]) -> str:
    """One row per run and checkpoint: mean ± std over seeds of the target-style and ensemble-mean
    bias, and the relative target-style bias."""
    lines = ["| run | env steps | seeds | states | MC return | bias, target-style | bias, ensemble mean "
             "| relative bias, target-style |", "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    def pm(d, fmt=".1f", mean_fmt=None):
        return f"{format(d['mean'], mean_fmt or fmt)} ± {format(d['std'], fmt)}"

    for r in results:
        for c in r["checkpoints"]:
            lines.append(f"| {label(r)} | {c['env_steps']:,} | {len(r['seeds'])} | {c['states']:,} | "
                         f"{pm(c['mc_return'])} | {pm(c['bias']['target'])} | {pm(c['bias']['mean'])} | "
                         f"{pm(c['relative_bias']['target'], '.1%', '+.1%')} |")
    r0 = results[0]
    lines += ["", f"Bias = Q - G over the measured states of {r0['episodes']} deterministic episodes per seed "
                  f"(gamma {r0['gamma']:g}; states with gamma^(L - t) <= {r0['tolerance']:g}, H = {r0['horizon']}, "
                  f"or in an episode that fell; tail: {r0['tail']}), mean ± population std over seeds; "
                  "target-style: the algorithm's own reduction of its critics (retd3_jax/q_bias.py)."]
    lines += less_biased(results)
    return "\n".join(lines) + "\n"


def less_biased(results: Sequence[dict[str, Any]]) -> list[str]:
    """Verdicts at each run's last checkpoint on |relative bias, target-style| per seed, every run
    against the TD3 run (else the first): rliable's probability of improvement, lower |bias| better."""
    from retd3_jax import stats

    if len(results) < 2:
        return []
    reference = next((r for r in results if r["algo"] == "td3"), results[0])

    def scores(r):
        return [abs(p["relative_bias"]["target"]) for p in r["checkpoints"][-1]["per_seed"]]

    lines = ["", f"Less biased at the last checkpoint than {label(reference)} (|relative bias, target-style| per "
                 "seed; \">\" reads \"less biased than\"; 95 % stratified-bootstrap intervals, rliable):", ""]
    for r in results:
        if r is not reference:
            lines.append("- " + stats.verdict(label(r), scores(r), label(reference), scores(reference),
                                              higher_is_better=False).text)
    return lines


def figure(results: Sequence[dict[str, Any]], path: Path) -> Path:
    """Per run, one colour: the bias against env steps (target-style solid, ensemble mean dashed) and
    the relative target-style bias, ± std over seeds."""
    from retd3_jax.figures import pyplot

    plt = pyplot()
    fig, (ax, rel) = plt.subplots(1, 2, figsize=(11, 4.2), dpi=100)
    for i, r in enumerate(results):
        colour = f"C{i}"
        x = [c["env_steps"] for c in r["checkpoints"]]
        for name, style in (("target", "-"), ("mean", "--")):
            m = np.array([c["bias"][name]["mean"] for c in r["checkpoints"]])
            s = np.array([c["bias"][name]["std"] for c in r["checkpoints"]])
            ax.plot(x, m, style, color=colour, marker="o", ms=3,
                    label=label(r) if name == "target" else None)
            if name == "target":
                ax.fill_between(x, m - s, m + s, color=colour, alpha=0.12, lw=0)
        m = 100 * np.array([c["relative_bias"]["target"]["mean"] for c in r["checkpoints"]])
        s = 100 * np.array([c["relative_bias"]["target"]["std"] for c in r["checkpoints"]])
        rel.plot(x, m, "-", color=colour, marker="o", ms=3, label=label(r))
        rel.fill_between(x, m - s, m + s, color=colour, alpha=0.12, lw=0)
    for a in (ax, rel):
        a.axhline(0.0, color="k", lw=0.8)
        a.set_xlabel("env steps (per seed)")
        a.grid(alpha=0.3)
    ax.set_ylabel("Q - Monte-Carlo return")
    ax.set_title("bias: target-style (solid), ensemble mean (dashed)", fontsize=10)
    rel.set_ylabel("(Q - G) / mean |G|  (%)")
    rel.set_title("relative bias, target-style", fontsize=10)
    ax.legend(fontsize=8)
    fig.suptitle("Q-estimation bias at visited states (mean ± std over seeds)", fontsize=11)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def merged(paths: Sequence[Path]) -> list[dict[str, Any]]:
    """The results in earlier q_bias.json files."""
    results = []
    for path in paths:
        try:
            loaded = json.loads(Path(path).read_text())
        except json.JSONDecodeError as e:
            raise ValueError(f"--merge {path}: not JSON ({e})") from None
        if not (isinstance(loaded, list) and all(isinstance(r, dict) and "checkpoints" in r for r in loaded)):
            raise ValueError(f"--merge {path}: not a q_bias.json (a list of runs with 'checkpoints')")
        results += loaded
    return results


def check_comparable(results: Sequence[dict[str, Any]], keys: Sequence[str] = ("gamma", "tolerance", "tail", "critics")) -> None:
    """One table holds biases measured the same way only."""
    for key in keys:
        values = sorted({str(r[key]) for r in results})
        if len(values) > 1:
            raise ValueError(f"the runs differ in {key} ({', '.join(values)}); their biases do not compare")


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m retd3_jax.q_bias", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="*", type=Path, help="run directories (td3, retd3 or ddpg) with checkpoints/")
    p.add_argument("--merge", type=Path, nargs="+", default=[], metavar="JSON",
                   help="q_bias.json files measured before (on another machine, say): their runs join the table "
                        "and figure, in the order given, before the runs measured now")
    p.add_argument("--out", type=Path, required=True, help="folder for q_bias.json, q_bias.md and q_bias.png")
    p.add_argument("--episodes", type=int, default=None, help="episodes per seed (default the run's eval_episodes)")
    p.add_argument("--tail", choices=TAILS, default="truncate", help="how truncation is handled (see above)")
    p.add_argument("--tolerance", type=float, default=DEFAULT_TOLERANCE,
                   help=f"largest discount weight of a missing tail, gamma^H (default {DEFAULT_TOLERANCE:g})")
    p.add_argument("--critics", choices=CRITICS, default="online", help="online critics (default) or target critics")
    p.add_argument("--steps", type=int, nargs="+", default=None, help="checkpoints to measure (default all)")
    return p


def main(argv: list[str] | None = None) -> int:
    p = parser()
    args = p.parse_args(argv)
    if not args.runs and not args.merge:
        p.error("give run directories to measure, --merge q_bias.json files, or both")
    try:
        results = merged(args.merge)
        if results and args.runs:  # before the measurement: a mismatch found after it wastes it
            check_comparable(results + [{"tail": args.tail, "tolerance": args.tolerance, "critics": args.critics}],
                             keys=("tolerance", "tail", "critics"))
        results += [bias_over_training(r, args.episodes, args.tail, args.tolerance, args.critics, args.steps)
                    for r in args.runs]
        check_comparable(results)
    except (ValueError, FileNotFoundError) as e:
        print(f"q_bias: error: {e}", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "q_bias.json").write_text(json.dumps(results, indent=1) + "\n")
    table = markdown(results)
    (args.out / "q_bias.md").write_text(table)
    figure(results, args.out / "q_bias.png")
    print(table, end="")
    print(f"bias in {args.out} (q_bias.json, q_bias.md, q_bias.png)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
