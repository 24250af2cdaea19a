"""Session 41 probe: RE-TD3's in-loop update (`update_many_sampling`, training's --overlap-learning
path) at Table 3's batch of 256, and variants of its critic update that launch fewer kernels.

Variants (patched into off_policy in this process only):
  current              the committed code
  all_target_critics   the target evaluates all N target critics and picks the pair from their
                       outputs, instead of gathering the pair's parameters first
  fused_forward        online and target critics in one 2N-member pass (target half stop-gradient)
  no_metrics           current, but q_mean / target_mean not computed (what the metrics cost)
and Brax SAC's update over pre-gathered batches (bench.update_cost.brax_sac) for scale.

Each: compile `COUNT` updates in one jit, time `REPEATS` calls, count kernel-launching
instructions per loop body of the compiled module; `current` and the fastest variant are profiled
and their costliest kernels printed.
"""
import json
import os
import sys
import tempfile
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from bench import update_cost
from bench.profile_chunk import read_trace_events
from retd3_jax import runner
from retd3_jax.agents import off_policy, replay
from retd3_jax.agents.networks import Critic

COUNT = int(os.environ.get("COUNT", 1024))
REPEATS = int(os.environ.get("REPEATS", 7))
BATCH = 256
OBS, ACT = update_cost.OBS_DIM, update_cost.ACT_DIM
ORIG_CRITIC_UPDATE = off_policy.critic_update
ORIG_ALGO = off_policy.ALGORITHMS["retd3"]


def all_target_critics_target(nets, state, batch, drawn):
    next_action = off_policy.smoothed_target_action(nets, state, batch.next_obs, drawn["noise"])
    next_q_all = nets.critics.apply(state.target_critic_params, batch.next_obs, next_action)  # (N, B)
    return off_policy.bellman(state.config, batch, jnp.min(next_q_all[drawn["pair"]], axis=0))


def make_critic_update(fused: bool, metrics: bool):
    def critic_update(state, batch, axis_name=None, drawn=None):
        cfg = state.config
        nets = off_policy.make_networks(cfg, state.act_dim)
        _, critic_tx, _ = off_policy._optimizers(cfg)
        target_key, actor_key = off_policy.update_keys(state.rng, state.step)
        d = off_policy.retd3_draw(cfg, target_key, batch.reward.shape[0], state.act_dim)
        n = cfg.n_critics
        if fused:
            next_action = off_policy.smoothed_target_action(nets, state, batch.next_obs, d["noise"])
            x = jnp.concatenate([jnp.broadcast_to(jnp.concatenate([batch.obs, batch.action], -1), (n, BATCH, OBS + ACT)),
                                 jnp.broadcast_to(jnp.concatenate([batch.next_obs, next_action], -1), (n, BATCH, OBS + ACT))])
            critic = Critic(cfg.hidden)

            def loss_fn(params):
                both = jax.tree.map(lambda o, t: jnp.concatenate([o, jax.lax.stop_gradient(t)]),
                                    params["params"]["members"], state.target_critic_params["params"]["members"])
                q_all = jax.vmap(lambda p, xi: critic.apply({"params": p}, xi[:, :OBS], xi[:, OBS:]))(both, x)
                q, next_q = q_all[:n], q_all[n:]
                y = jax.lax.stop_gradient(off_policy.bellman(cfg, batch, jnp.min(next_q[d["pair"]], axis=0)))
                return jnp.sum(jnp.mean((q - y) ** 2, axis=-1)), (q, y)
        else:
            y = off_policy.ALGORITHMS["retd3"].target(nets, state, batch, d)

            def loss_fn(params):
                q = nets.critics.apply(params, batch.obs, batch.action)
                return jnp.sum(jnp.mean((q - y) ** 2, axis=-1)), (q, y)

        (loss, (q, y)), grads = jax.value_and_grad(loss_fn, has_aux=True)(state.critic_params)
        updates, opt = critic_tx.update(grads, state.critic_opt_state, state.critic_params)
        state = state.replace(critic_params=optax.apply_updates(state.critic_params, updates),
                              critic_opt_state=opt, step=state.step + 1)
        if metrics:
            m = {"critic_loss": loss, "q_mean": jnp.mean(q), "target_mean": jnp.mean(y)}
        else:
            m = {"critic_loss": loss, "q_mean": jnp.zeros(()), "target_mean": jnp.zeros(())}
        return state, actor_key, m

    return critic_update


VARIANTS = {
    "current": (ORIG_CRITIC_UPDATE, ORIG_ALGO),
    "all_target_critics": (ORIG_CRITIC_UPDATE, ORIG_ALGO._replace(target=all_target_critics_target)),
    "fused_forward": (make_critic_update(fused=True, metrics=True), ORIG_ALGO),
    "no_metrics": (make_critic_update(fused=False, metrics=False), ORIG_ALGO),
}


def kernel_table(events, top=45):
    by = {}
    for e in events:
        t = by.setdefault(e["name"], [0.0, 0])
        t[0] += e["dur"]
        t[1] += 1
    total = sum(v[0] for v in by.values())
    rows = sorted(by.items(), key=lambda kv: -kv[1][0])[:top]
    return total, sum(v[1] for v in by.values()), [(k[:80], round(t / 1e3, 3), c) for k, (t, c) in rows]


def main():
    out = {"device": str(jax.devices()[0].device_kind), "jax": jax.__version__, "count": COUNT, "batch": BATCH}
    path = sys.argv[1]
    cfg = runner.resolve_config(dict(algo="retd3", n_critics=4, batch_size=BATCH))
    acfg = runner.train_config(cfg).agent
    k = jax.random.split(jax.random.PRNGKey(0), 5)
    cap = 1_000_000
    buf = replay.init(cap, OBS, ACT).replace(
        obs=jax.random.normal(k[0], (cap, OBS)), action=jax.random.uniform(k[1], (cap, ACT), minval=-1, maxval=1),
        reward=jax.random.normal(k[2], (cap,)), next_obs=jax.random.normal(k[3], (cap, OBS)),
        size=jnp.int32(cap))
    reference = None
    for name in sys.argv[2:]:
        if name == "brax_sac":
            state, run = update_cost.brax_sac(BATCH, (256, 256))
            batches = update_cost.random_batches(jax.random.PRNGKey(3), COUNT, BATCH)
            args = (state, batches)
            fn = jax.jit(run)
        else:
            off_policy.critic_update, off_policy.ALGORITHMS["retd3"] = VARIANTS[name]
            state = off_policy.init_agent(jax.random.PRNGKey(0), OBS, ACT, acfg)

            def run(state, buf, key):
                return off_policy.update_many_sampling(state, lambda kk: replay.sample(buf, kk, BATCH), COUNT, key)

            args = (state, buf, jax.random.PRNGKey(1))
            fn = jax.jit(run)
        t0 = time.perf_counter()
        compiled = fn.lower(*args).compile()
        compile_s = time.perf_counter() - t0
        off_policy.critic_update, off_policy.ALGORITHMS["retd3"] = ORIG_CRITIC_UPDATE, ORIG_ALGO
        loops = update_cost.loop_kernel_counts(compiled.as_text())
        res = jax.block_until_ready(compiled(*args))
        times = []
        for _ in range(REPEATS):
            t0 = time.perf_counter()
            jax.block_until_ready(compiled(*args))
            times.append(time.perf_counter() - t0)
        ms = float(np.median(times)) / COUNT * 1e3
        row = {"compile_s": compile_s, "times_s": times, "ms_per_update": ms, "loop_kernels": loops}
        if name != "brax_sac":
            st, sums = res
            row["sums"] = {kk: float(v) for kk, v in sums.items()}
            if name == "current":
                reference = st
            elif reference is not None:  # same numbers up to float reassociation?
                row["max_abs_diff_critic_params"] = max(
                    float(jnp.max(jnp.abs(a - b))) for a, b in zip(jax.tree.leaves(reference.critic_params),
                                                                    jax.tree.leaves(st.critic_params)))
        if name in ("current", os.environ.get("PROFILE", "all_target_critics"), "brax_sac"):
            d = tempfile.mkdtemp()
            with jax.profiler.trace(d, create_perfetto_trace=True):
                jax.block_until_ready(compiled(*args))
            total, nk, rows = kernel_table(read_trace_events(d))
            row.update(kernel_ms=total / 1e3, kernels=nk, top=rows)
        out[name] = row
        print(f"{name}: {ms:.4f} ms per update, compile {compile_s:.1f} s, loops "
              f"{[l['kernels'] for l in loops]}", flush=True)
        if "top" in row:
            print(f"   {row['kernels']} kernels, {row['kernel_ms']:.1f} ms kernel time")
            for r in row["top"]:
                print("     ", r)
        with open(path, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
