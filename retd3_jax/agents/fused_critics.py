"""The critic ensemble's Q(s, a) as hand-fused Pallas (Triton) kernels: experimental.

Why: at issue 6's sizes (4 critics, batch 4096, 256-256) XLA runs one critic update as about 35
kernels and the actor's as about 17, each small enough that launches and memory passes, not
arithmetic, set its time (docs/benchmarks.md, session 28). Here the forward pass of all critics is
one kernel, and the backward pass another that recomputes the forward on the fly instead of reading
stored activations.

`ensemble_q(params, obs, act)` takes `CriticEnsemble`'s own parameter tree (two hidden layers) and
returns Q of shape (n, batch), as `CriticEnsemble.apply` does; it is differentiable (a custom VJP).
The backward kernel computes only what is asked for: the weights' gradients for the critic loss, the
input's for the actor loss (`symbolic_zeros` tells which inputs are being differentiated).

Layout: one program per (critic, block of `block_rows` batch rows). The input x = [obs, act] is
zero-padded to a power of two (Triton's block shapes must be). The second hidden layer is handled in
column tiles of `TILE` so that no program holds a whole 256 x 256 weight matrix. Each program writes
its row block's share of the weight gradients, and XLA sums the shares.

`interpret=True` runs the same kernels through Pallas' interpreter: that is how the CPU tests check
them against XLA's autodiff of `CriticEnsemble`.
"""

from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp
from jax.experimental import pallas as pl

TILE = 64  # columns of the second hidden layer per step of a program's loop
BLOCK_ROWS = 128  # batch rows per program
NUM_WARPS = 8  # per program
NUM_STAGES = 1  # Triton's software pipelining depth


def _dot(a, b, trans_a=False, trans_b=False):
    dims = (((0 if trans_a else 1,), (1 if trans_b else 0,)), ((), ()))
    return jax.lax.dot_general(a, b, dims, preferred_element_type=jnp.float32)


def _first_layer(x_ref, w1_ref, b1_ref):
    return jnp.maximum(_dot(x_ref[...], w1_ref[...]) + b1_ref[...][None, :], 0.0)


def _forward_kernel(x_ref, w1_ref, b1_ref, w2_ref, b2_ref, w3_ref, b3_ref, q_ref):
    h1 = _first_layer(x_ref, w1_ref, b1_ref)
    q = jnp.zeros(q_ref.shape, jnp.float32) + b3_ref[...]
    for start in range(0, w2_ref.shape[1], TILE):
        cols = slice(start, start + TILE)
        h2 = jnp.maximum(_dot(h1, w2_ref[:, cols]) + b2_ref[cols][None, :], 0.0)
        q = q + jnp.sum(h2 * w3_ref[cols][None, :], axis=1)
    q_ref[...] = q


def _backward_kernel(want_weights, want_input, x_ref, w1_ref, b1_ref, w2_ref, b2_ref, w3_ref, b3_ref, dq_ref,
                     *out_refs):
    """This row block's share of the gradients: each weight's summed over its rows (the caller sums
    the blocks' shares), the input's for its rows (summed over the critics by the caller)."""
    if want_weights:
        dw1_ref, db1_ref, dw2_ref, db2_ref, dw3_ref, db3_ref, *rest = out_refs
    else:
        rest = list(out_refs)
    h1 = _first_layer(x_ref, w1_ref, b1_ref)
    g = dq_ref[...]
    dh1 = jnp.zeros(h1.shape, jnp.float32)
    for start in range(0, w2_ref.shape[1], TILE):
        cols = slice(start, start + TILE)
        w2 = w2_ref[:, cols]
        h2 = jnp.maximum(_dot(h1, w2) + b2_ref[cols][None, :], 0.0)
        dh2 = jnp.where(h2 > 0.0, g[:, None] * w3_ref[cols][None, :], 0.0)
        if want_weights:
            dw3_ref[cols] = jnp.sum(h2 * g[:, None], axis=0)
            db2_ref[cols] = jnp.sum(dh2, axis=0)
            dw2_ref[:, cols] = _dot(h1, dh2, trans_a=True)
        dh1 = dh1 + _dot(dh2, w2, trans_b=True)
    dh1 = jnp.where(h1 > 0.0, dh1, 0.0)
    if want_weights:
        dw1_ref[...] = _dot(x_ref[...], dh1, trans_a=True)
        db1_ref[...] = jnp.sum(dh1, axis=0)
        db3_ref[...] = jnp.sum(g, keepdims=True)
    if want_input:
        rest[0][...] = _dot(dh1, w1_ref[...], trans_b=True)


def _specs(n_rows, d_in, hidden, block_rows):
    """BlockSpecs of (x, w1, b1, w2, b2, w3, b3) for the grid (critic, row block)."""
    return [
        pl.BlockSpec((block_rows, d_in), lambda c, i: (i, 0)),
        pl.BlockSpec((None, d_in, hidden), lambda c, i: (c, 0, 0)),
        pl.BlockSpec((None, hidden), lambda c, i: (c, 0)),
        pl.BlockSpec((None, hidden, hidden), lambda c, i: (c, 0, 0)),
        pl.BlockSpec((None, hidden), lambda c, i: (c, 0)),
        pl.BlockSpec((None, hidden), lambda c, i: (c, 0)),
        pl.BlockSpec((None, 1), lambda c, i: (c, 0)),
    ]


def _compiler_params(num_warps):
    from jax.experimental.pallas import triton as plgpu

    return plgpu.CompilerParams(num_warps=num_warps, num_stages=NUM_STAGES)


def _forward(arrays, block_rows, num_warps, interpret):
    x, w1, b1, w2, b2, w3, b3 = arrays
    n, hidden = b1.shape
    rows = x.shape[0]
    return pl.pallas_call(
        _forward_kernel,
        out_shape=jax.ShapeDtypeStruct((n, rows), jnp.float32),
        grid=(n, rows // block_rows),
        in_specs=_specs(rows, x.shape[1], hidden, block_rows),
        out_specs=pl.BlockSpec((None, block_rows), lambda c, i: (c, i)),
        compiler_params=None if interpret else _compiler_params(num_warps),
        interpret=interpret,
        name="critic_ensemble_forward",
    )(x, w1, b1, w2, b2, w3, b3)


def _backward(arrays, dq, want_weights, want_input, block_rows, num_warps, interpret):
    x, w1, b1, w2, b2, w3, b3 = arrays
    n, hidden = b1.shape
    rows, d_in = x.shape
    blocks = rows // block_rows
    weight_like = [w1, b1, w2, b2, w3, b3]
    out_shape, out_specs = [], []
    if want_weights:  # one share per row block, summed below
        for w in weight_like:
            shape = (n, blocks, *w.shape[1:])
            out_shape.append(jax.ShapeDtypeStruct(shape, jnp.float32))
            zeros = (0,) * (w.ndim - 1)
            out_specs.append(pl.BlockSpec((None, None, *w.shape[1:]), lambda c, i, z=zeros: (c, i, *z)))
    if want_input:
        out_shape.append(jax.ShapeDtypeStruct((n, rows, d_in), jnp.float32))
        out_specs.append(pl.BlockSpec((None, block_rows, d_in), lambda c, i: (c, i, 0)))
    results = pl.pallas_call(
        functools.partial(_backward_kernel, want_weights, want_input),
        out_shape=out_shape,
        grid=(n, blocks),
        in_specs=_specs(rows, d_in, hidden, block_rows) + [pl.BlockSpec((None, block_rows), lambda c, i: (c, i))],
        out_specs=out_specs,
        compiler_params=None if interpret else _compiler_params(num_warps),
        interpret=interpret,
        name="critic_ensemble_backward",
    )(x, w1, b1, w2, b2, w3, b3, dq)
    weights = tuple(jnp.sum(share, axis=1) for share in results[:6]) if want_weights else None
    dx = results[-1] if want_input else None
    return weights, dx


@functools.lru_cache(maxsize=None)
def _fused(block_rows, num_warps, interpret):
    @jax.custom_vjp
    def q_of(weights, x):
        return _forward((x, *weights), block_rows, num_warps, interpret)

    def fwd(weights, x):
        perturbed_weights = any(w.perturbed for w in weights)
        weights = tuple(w.value for w in weights)
        x_perturbed, x = x.perturbed, x.value
        return q_of(weights, x), (weights, x, perturbed_weights, x_perturbed)

    def bwd(residuals, dq):
        weights, x, want_weights, want_input = residuals
        dweights, dx = _backward((x, *weights), dq, want_weights, want_input, block_rows, num_warps, interpret)
        if dweights is None:
            dweights = tuple(jnp.zeros_like(w) for w in weights)
        dx = jnp.zeros_like(x) if dx is None else jnp.sum(dx, axis=0)
        return dweights, dx

    q_of.defvjp(fwd, bwd, symbolic_zeros=True)
    return q_of


def unsupported(hidden: tuple[int, ...], batch_size: int) -> str | None:
    """Why critics of these hidden widths cannot run fused at this batch size (None when they can)."""
    if len(hidden) != 2 or hidden[0] != hidden[1]:
        return f"fused_critics needs two hidden layers of one width, got {tuple(hidden)}"
    if hidden[0] % TILE or hidden[0] & (hidden[0] - 1):
        return f"fused_critics needs a hidden width that is a power of two and a multiple of {TILE}, got {hidden[0]}"
    if batch_size % BLOCK_ROWS:
        return f"fused_critics needs a batch size that is a multiple of {BLOCK_ROWS}, got {batch_size}"
    return None


def ensemble_q(params: Any, obs: jax.Array, act: jax.Array, *, block_rows: int | None = None,
               num_warps: int | None = None, interpret: bool | None = None) -> jax.Array:
    """Q of every critic, shape (n, batch): `CriticEnsemble.apply(params, obs, act)`, fused.

    `interpret` defaults to True off the GPU (Pallas' Triton kernels need one).
    """
    block_rows = block_rows or BLOCK_ROWS
    num_warps = num_warps or NUM_WARPS
    if interpret is None:
        interpret = jax.default_backend() != "gpu"
    mlp = params["params"]["members"]["mlp"]
    rows = obs.shape[0]
    if rows % block_rows:
        raise ValueError(f"the fused critics need a batch that is a multiple of {block_rows}, got {rows}")
    x = jnp.concatenate([obs, act], axis=-1)
    d_in = max(16, pl.next_power_of_2(x.shape[-1]))
    x = jnp.pad(x, ((0, 0), (0, d_in - x.shape[-1])))
    w1 = mlp["hidden_0"]["kernel"]
    w1 = jnp.pad(w1, ((0, 0), (0, d_in - w1.shape[1]), (0, 0)))
    weights = (w1, mlp["hidden_0"]["bias"], mlp["hidden_1"]["kernel"], mlp["hidden_1"]["bias"],
               mlp["out"]["kernel"][..., 0], mlp["out"]["bias"])
    return _fused(block_rows, num_warps, interpret)(weights, x)
