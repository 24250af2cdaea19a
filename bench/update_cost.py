"""Cost of the gradient updates alone: ours (RE-TD3, TD3, SAC) against Brax's SAC update, one process.

    python -m bench.update_cost --batch-size 4096 --updates 16 --repeats 5 --json OUT.json

The learner comparison of docs/benchmarks.md times whole training loops. This isolates the part in
which they differ: `--updates` gradient updates in one `lax.scan` inside one jit, on transitions
drawn beforehand (the same random batches for every learner; no env, no replay sampling). Ours is
`retd3_jax.agents.fused.update_many`, as `training.train_chunk` calls it. Brax's is the body of its
SAC `sgd_step` (brax.training.agents.sac.train 0.14.2: alpha, critic and actor updates through
Brax's own `sac_losses` and `gradients.gradient_update_fn`, then the soft target update),
assembled from Brax's public modules because `train()` keeps it local. Each function is compiled
once, run once as warm-up, then timed `--repeats` times; reported: median ms per update and the
ratio to Brax, and per loop body of the compiled module the count of kernel-launching
instructions, with how many of them only do integer work (PRNG keys, indices): on a GPU at these
sizes launches, not FLOPs, set the pace.
Runs on the CPU at toy size in the tests; its numbers mean something only on the GPU.
"""

from __future__ import annotations

import argparse
import os
import re
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from bench.common import write_json

OBS_DIM, ACT_DIM = 37, 12  # LaikagoWalk's


def random_batches(key: jax.Array, updates: int, batch_size: int) -> dict:
    k = jax.random.split(key, 4)
    shape = (updates, batch_size)
    return {
        "obs": jax.random.normal(k[0], (*shape, OBS_DIM)),
        "action": jax.random.uniform(k[1], (*shape, ACT_DIM), minval=-1.0, maxval=1.0),
        "reward": jax.random.normal(k[2], shape),
        "next_obs": jax.random.normal(k[3], (*shape, OBS_DIM)),
        "terminated": jnp.zeros(shape),
    }


def ours(algo: str, n_critics: int | None, batch_size: int, hidden: tuple[int, ...], auto_alpha: bool = False):
    """(state, run) with run(state, batches) -> state after all the updates, as training does."""
    from retd3_jax import config
    from retd3_jax.agents import off_policy
    from retd3_jax.agents.fused import update_many
    from retd3_jax.agents.replay import Transition

    # the agent train.py would build: the parallel preset's learning rates, policy delay per algorithm
    cfg = config.resolve_config(dict(algo=algo, n_critics=n_critics if algo == "retd3" else None,
                                     batch_size=batch_size, hidden=list(hidden), auto_alpha=auto_alpha))
    state = off_policy.init_agent(jax.random.PRNGKey(0), OBS_DIM, ACT_DIM, config.train_config(cfg).agent)

    def run(state, batches):
        return update_many(state, Transition(**batches))[0]

    return state, run


def brax_sac(batch_size: int, hidden: tuple[int, ...]):
    """Brax SAC's sgd_step over the same batches (its Transition layout, truncation 0)."""
    import optax
    from brax.training import gradients
    from brax.training.acme import running_statistics, specs
    from brax.training.agents.sac import losses as sac_losses
    from brax.training.agents.sac import networks as sac_networks
    from brax.training.types import Transition as BraxTransition

    nets = sac_networks.make_sac_networks(OBS_DIM, ACT_DIM, hidden_layer_sizes=hidden)
    alpha_loss, critic_loss, actor_loss = sac_losses.make_losses(
        sac_network=nets, reward_scaling=1.0, discounting=0.99, action_size=ACT_DIM)
    alpha_tx, policy_tx, q_tx = optax.adam(3e-4), optax.adam(3e-4), optax.adam(3e-4)
    alpha_update = gradients.gradient_update_fn(alpha_loss, alpha_tx, pmap_axis_name=None)
    critic_update = gradients.gradient_update_fn(critic_loss, q_tx, pmap_axis_name=None)
    actor_update = gradients.gradient_update_fn(actor_loss, policy_tx, pmap_axis_name=None)
    kp, kq = jax.random.split(jax.random.PRNGKey(0))
    policy, q = nets.policy_network.init(kp), nets.q_network.init(kq)
    log_alpha = jnp.asarray(0.0)
    state = {
        "policy": policy, "q": q, "target_q": q, "log_alpha": log_alpha,
        "policy_opt": policy_tx.init(policy), "q_opt": q_tx.init(q), "alpha_opt": alpha_tx.init(log_alpha),
        "normalizer": running_statistics.init_state(specs.Array((OBS_DIM,), jnp.dtype("float32"))),
        "key": jax.random.PRNGKey(1),
    }
    tau = 0.005

    def run(state, batches):
        def one(s, b):
            t = BraxTransition(observation=b["obs"], action=b["action"], reward=b["reward"],
                               discount=1.0 - b["terminated"], next_observation=b["next_obs"],
                               extras={"state_extras": {"truncation": jnp.zeros_like(b["reward"])}, "policy_extras": {}})
            key, k_alpha, k_critic, k_actor = jax.random.split(s["key"], 4)
            _, log_alpha, alpha_opt = alpha_update(s["log_alpha"], s["policy"], s["normalizer"], t, k_alpha,
                                                   optimizer_state=s["alpha_opt"])
            alpha = jnp.exp(log_alpha)
            _, q, q_opt = critic_update(s["q"], s["policy"], s["normalizer"], s["target_q"], alpha, t, k_critic,
                                        optimizer_state=s["q_opt"])
            _, policy, policy_opt = actor_update(s["policy"], s["normalizer"], q, alpha, t, k_actor,
                                                 optimizer_state=s["policy_opt"])
            target_q = jax.tree.map(lambda x, y: x * (1 - tau) + y * tau, s["target_q"], q)
            return dict(s, policy=policy, q=q, target_q=target_q, log_alpha=log_alpha, policy_opt=policy_opt,
                        q_opt=q_opt, alpha_opt=alpha_opt, key=key), None

        return jax.lax.scan(one, state, batches)[0]

    return state, run


KERNEL_OPS = ("fusion", "dot", "custom-call", "rng-bit-generator", "convolution", "sort", "scatter", "gather")


def loop_kernel_counts(hlo_text: str) -> list[dict[str, int]]:
    """Per while-loop body of a compiled module: the instructions that become kernels, and how many
    of them produce only integers (PRNG key arithmetic, indices), outermost body first.

    A scan body's top-level fusions, dots and custom calls each launch (at least) one kernel per
    iteration on a GPU; the integer-typed ones are the bookkeeping around the arithmetic. Nested
    loops (`while` inside a body) are listed as bodies of their own.
    """
    computations = {}
    for block in re.split(r"\n(?=\S)", hlo_text):
        name = block.split(" ", 1)[0].lstrip("%")
        computations[name] = block
    bodies = re.findall(r"while\(.*?body=%?([\w.\-]+)", hlo_text)
    counts = []
    for body in dict.fromkeys(bodies):
        block = computations.get(body, "")
        ops = re.findall(r"= ((?:\([^=]*?\))|\S+) (" + "|".join(KERNEL_OPS) + r")\(", block)
        integer = sum(1 for shape, _ in ops if re.fullmatch(r"\(?((u|s)(8|16|32|64)\[[^\]]*\][^,]*,? ?)+\)?", shape))
        counts.append({"body": body, "kernels": len(ops), "integer_kernels": integer})
    return counts


def time_learner(state, run, batches, repeats: int) -> dict:
    fn = jax.jit(run)
    t0 = time.perf_counter()
    compiled = fn.lower(state, batches).compile()
    compile_s = time.perf_counter() - t0
    loops = loop_kernel_counts(compiled.as_text())
    state = jax.block_until_ready(compiled(state, batches))  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        state = jax.block_until_ready(compiled(state, batches))
        times.append(time.perf_counter() - t0)
    finite = all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree.leaves(state) if jnp.issubdtype(x.dtype, jnp.floating))
    return {"compile_s": compile_s, "times_s": times, "median_s": float(np.median(times)), "finite": finite,
            "loop_kernels": loops}


LEARNERS = {
    "retd3": lambda a: ours("retd3", a.n_critics, a.batch_size, a.hidden),
    "td3": lambda a: ours("td3", None, a.batch_size, a.hidden),
    "sac": lambda a: ours("sac", None, a.batch_size, a.hidden),
    "sac_auto_alpha": lambda a: ours("sac", None, a.batch_size, a.hidden, auto_alpha=True),
    "brax_sac": lambda a: brax_sac(a.batch_size, a.hidden),
}


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--batch-size", type=int, default=4096)
    p.add_argument("--updates", type=int, default=16, help="gradient updates per timed call (one lax.scan)")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--n-critics", type=int, default=4, help="RE-TD3's N")
    p.add_argument("--hidden", type=int, nargs="+", default=[256, 256])
    p.add_argument("--learners", nargs="+", choices=sorted(LEARNERS), default=list(LEARNERS))
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)
    for name in ("batch_size", "updates", "repeats", "n_critics"):
        if getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be positive")
    args.hidden = tuple(args.hidden)
    batches = random_batches(jax.random.PRNGKey(42), args.updates, args.batch_size)
    results = {}
    for name in args.learners:
        state, run = LEARNERS[name](args)
        r = time_learner(state, run, batches, args.repeats)
        r["ms_per_update"] = 1e3 * r["median_s"] / args.updates
        results[name] = r
        loops = ", ".join(f"{c['kernels']} ({c['integer_kernels']} integer)" for c in r["loop_kernels"])
        print(f"{name:>15}: {r['ms_per_update']:8.3f} ms per update (batch {args.batch_size}), "
              f"compile {r['compile_s']:.1f} s; kernels per loop body: {loops}", flush=True)
    if "brax_sac" in results:
        for r in results.values():
            r["time_ratio_to_brax_sac"] = r["ms_per_update"] / results["brax_sac"]["ms_per_update"]
    out = {"batch_size": args.batch_size, "updates": args.updates, "repeats": args.repeats, "n_critics": args.n_critics,
           "xla_flags": os.environ.get("XLA_FLAGS", ""),
           "prng_impl": str(jax.config.jax_default_prng_impl),
           "threefry_gpu_kernel_lowering": bool(jax.config.jax_threefry_gpu_kernel_lowering),
           "hidden": list(args.hidden), "device": str(jax.devices()[0].device_kind), "jax": jax.__version__,
           "results": results}
    write_json(args.json, out)
    return out


if __name__ == "__main__":
    main()
