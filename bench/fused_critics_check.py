"""The fused critic kernels against XLA's autodiff of `CriticEnsemble`: agreement and time, one process.

    python -m bench.fused_critics_check --batch-size 4096 --n-critics 4 --json OUT.json

For each of the three passes training runs (the critics' Q; the critic loss's gradient with respect
to the weights; the actor loss's gradient with respect to the action), both implementations are
jitted on the same random critics and inputs. Reported: the largest difference relative to the
largest value of XLA's result, and the median time of a call (`--repeats` calls after a warm-up),
with the ratio. On the GPU, XLA's float32 matmuls and Triton's dots both use TF32, so expect
differences around 1e-3, not 1e-7. Off the GPU the kernels are interpreted: runs there only check
agreement (the tests do, at toy size); their times mean nothing.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from bench.common import write_json
from retd3_jax.agents import fused_critics
from retd3_jax.agents.networks import CriticEnsemble

OBS_DIM, ACT_DIM = 37, 12  # LaikagoWalk's


def passes(q_fn):
    """The three functions of (params, obs, act, y) that training differentiates or evaluates."""
    def critic_grad(params, obs, act, y):
        return jax.grad(lambda p: jnp.sum(jnp.mean((q_fn(p, obs, act) - y) ** 2, axis=-1)))(params)

    def action_grad(params, obs, act, y):
        return jax.grad(lambda a: -jnp.mean(q_fn(params, obs, a)))(act)

    return {"q": lambda p, o, a, y: q_fn(p, o, a), "critic_grad": critic_grad, "action_grad": action_grad}


def timed(fn, args, repeats):
    compiled = jax.jit(fn).lower(*args).compile()
    jax.block_until_ready(compiled(*args))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        times.append(time.perf_counter() - t0)
    return compiled(*args), float(np.median(times))


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--batch-size", type=int, default=4096)
    p.add_argument("--n-critics", type=int, default=4)
    p.add_argument("--hidden", type=int, default=256, help="width of both hidden layers")
    p.add_argument("--repeats", type=int, default=20)
    p.add_argument("--block-rows", type=int, default=None, help=f"default {fused_critics.BLOCK_ROWS}")
    p.add_argument("--num-warps", type=int, default=None, help=f"default {fused_critics.NUM_WARPS}")
    p.add_argument("--num-stages", type=int, default=None, help=f"default {fused_critics.NUM_STAGES}")
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)
    for name in ("batch_size", "n_critics", "hidden", "repeats"):
        if getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be positive")
    fused_critics.BLOCK_ROWS = args.block_rows or fused_critics.BLOCK_ROWS
    why = fused_critics.unsupported((args.hidden, args.hidden), args.batch_size)
    if why:
        p.error(why)
    fused_critics.NUM_STAGES = args.num_stages or fused_critics.NUM_STAGES
    keys = jax.random.split(jax.random.PRNGKey(0), 4)
    obs = jax.random.normal(keys[0], (args.batch_size, OBS_DIM))
    act = jax.random.uniform(keys[1], (args.batch_size, ACT_DIM), minval=-1.0, maxval=1.0)
    y = jax.random.normal(keys[2], (args.batch_size,))
    net = CriticEnsemble(n=args.n_critics, hidden=(args.hidden, args.hidden))
    params = net.init(keys[3], obs, act)
    inputs = (params, obs, act, y)
    fused = passes(lambda p_, o, a: fused_critics.ensemble_q(p_, o, a, num_warps=args.num_warps))
    xla = passes(net.apply)
    results = {}
    for name in xla:
        ref, xla_s = timed(xla[name], inputs, args.repeats)
        got, fused_s = timed(fused[name], inputs, args.repeats)
        scale = max(float(jnp.max(jnp.abs(r))) for r in jax.tree.leaves(ref))
        diff = max(float(jnp.max(jnp.abs(r - g))) for r, g in zip(jax.tree.leaves(ref), jax.tree.leaves(got)))
        results[name] = {"xla_ms": 1e3 * xla_s, "fused_ms": 1e3 * fused_s, "fused_over_xla": fused_s / xla_s,
                         "max_abs_diff": diff, "max_rel_diff": diff / scale}
        print(f"{name:>12}: XLA {1e3 * xla_s:8.3f} ms, fused {1e3 * fused_s:8.3f} ms ({fused_s / xla_s:.2f} x); "
              f"largest difference {diff / scale:.1e} of the largest value", flush=True)
    out = {"batch_size": args.batch_size, "n_critics": args.n_critics, "hidden": args.hidden,
           "block_rows": fused_critics.BLOCK_ROWS,
           "num_warps": args.num_warps or fused_critics.NUM_WARPS, "num_stages": fused_critics.NUM_STAGES, "repeats": args.repeats,
           "device": str(jax.devices()[0].device_kind), "jax": jax.__version__, "results": results}
    write_json(args.json, out)
    return out


if __name__ == "__main__":
    main()
