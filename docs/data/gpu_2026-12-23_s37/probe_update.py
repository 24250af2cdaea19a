"""Session 37 probe: where an RE-TD3 update's kernel time goes, and bias-gradient variants.

For each variant: compile 16 RE-TD3 updates (bench.update_cost's `ours`), time 7 calls, profile one,
and print the costliest kernels; for the baseline, also the HLO of those fusions.
"""
import contextlib
import json
import os
import re
import sys
import tempfile
import time

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from bench import update_cost
from bench.profile_chunk import read_trace_events

ORIG_DENSE = nn.Dense
BATCH = int(os.environ.get("BATCH", 4096))


def make_add_bias(kind):
    @jax.custom_vjp
    def add_bias(y, b):
        return y + b

    def fwd(y, b):
        return y + b, None

    def bwd(_, g):
        g2 = g.reshape(-1, g.shape[-1])
        if kind == "dot_ones":
            ones = jax.lax.optimization_barrier(jnp.ones((g2.shape[0],), g.dtype))
            db = ones @ g2
        elif kind == "two_stage":
            n = g2.shape[0]
            k = 64 if n % 64 == 0 else 1
            db = g2.reshape(k, n // k, -1).sum(1).sum(0)
        else:
            raise ValueError(kind)
        return g, db

    add_bias.defvjp(fwd, bwd)
    return add_bias


def dense_with(kind):
    add_bias = make_add_bias(kind)

    class BiasDense(ORIG_DENSE):
        @nn.compact
        def __call__(self, x):
            kernel = self.param("kernel", self.kernel_init, (x.shape[-1], self.features), self.param_dtype)
            bias = self.param("bias", self.bias_init, (self.features,), self.param_dtype)
            return add_bias(x @ kernel, bias)

    return BiasDense


def kernel_table(events, top=14):
    by = {}
    for e in events:
        t = by.setdefault(e["name"], [0.0, 0])
        t[0] += e["dur"]
        t[1] += 1
    total = sum(v[0] for v in by.values())
    rows = sorted(by.items(), key=lambda kv: -kv[1][0])[:top]
    return total, [(n[:90], round(t / 1e3, 4), c) for n, (t, c) in rows]


def fusion_body(hlo, kernel_name):
    """The HLO instruction behind a kernel name (dots as underscores) and the computation it calls."""
    inst = kernel_name.replace("_", "[._]")
    m = re.search(r"\n\s*%?(" + inst + r") = ([^\n]*)", hlo)
    if not m:
        return f"{kernel_name}: not found"
    line = m.group(2)
    out = [f"{m.group(1)} = {line[:400]}"]
    c = re.search(r"calls=%?([\w.\-]+)", line)
    if c:
        body = re.search(r"\n%?" + re.escape(c.group(1)) + r" [^\n]*\{\n(.*?)\n\}", hlo, re.S)
        if body:
            out += ["    " + l.strip()[:220] for l in body.group(1).splitlines()[:40]]
    return "\n".join(out)


def profile(compiled, state, batches, label, out):
    d = tempfile.mkdtemp()
    jax.block_until_ready(compiled(state, batches))
    with jax.profiler.trace(d, create_perfetto_trace=True):
        jax.block_until_ready(compiled(state, batches))
    total, rows = kernel_table(read_trace_events(d))
    out[label]["profile_kernel_ms"] = total / 1e3
    out[label]["top"] = rows
    print(f"--- {label}: kernel time {total/1e3:.3f} ms for 16 updates", flush=True)
    for r in rows:
        print("   ", r, flush=True)
    return rows


def run_variant(label, out, make, precision=None, show_hlo=False):
    state, run = make()
    batches = update_cost.random_batches(jax.random.PRNGKey(1), 16, BATCH)
    with jax.default_matmul_precision(precision) if precision else contextlib.nullcontext():
        t0 = time.perf_counter()
        compiled = jax.jit(run).lower(state, batches).compile()
        compile_s = time.perf_counter() - t0
    jax.block_until_ready(compiled(state, batches))
    times = []
    for _ in range(7):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(state, batches))
        times.append(time.perf_counter() - t0)
    ms = float(np.median(times)) * 1e3 / 16
    out[label] = {"ms_per_update": ms, "compile_s": compile_s}
    print(f"=== {label}: {ms:.4f} ms per update (compile {compile_s:.1f} s)", flush=True)
    rows = profile(compiled, state, batches, label, out)
    if show_hlo:
        hlo = compiled.as_text()
        for name, _, _ in rows[:8]:
            print(fusion_body(hlo, name), flush=True)
    return out


def main():
    out = {"device": jax.devices()[0].device_kind}
    ours = lambda: update_cost.ours("retd3", 4, BATCH, (256, 256))
    brax = lambda: update_cost.brax_sac(BATCH, (256, 256))
    tag = "_bf16" if os.environ.get("RETD3_PROBE_BF16") == "1" else ""
    if os.environ.get("PROBE_CALL") == "2":
        run_variant("retd3" + tag, out, ours)
        run_variant("brax_sac" + tag, out, brax)
    else:
        run_variant("retd3_flax", out, ours, show_hlo=True)
        for kind in ("dot_ones", "two_stage"):
            nn.Dense = dense_with(kind)
            try:
                run_variant(f"retd3_bias_{kind}", out, ours)
            finally:
                nn.Dense = ORIG_DENSE
        for prec in ("tensorfloat32", "float32", "bfloat16"):
            run_variant(f"retd3_prec_{prec}", out, ours, precision=prec)
        run_variant("brax_sac", out, brax, show_hlo=True)
    json.dump(out, open(sys.argv[1] if len(sys.argv) > 1 else "probe.json", "w"), indent=1)


if __name__ == "__main__":
    main()
