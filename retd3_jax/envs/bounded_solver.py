"""`mjx.step` with the constraint solver's loop run as a fixed number of guarded iterations.

Why: MJX's solver is a `lax.while_loop` that stops early once the cost stops improving. Under a
vmap over envs its predicate is "any env still improving", a value the GPU computes and XLA then
copies to the host to decide whether to launch the next iteration. With 5 substeps and
`iterations=2` that is 15 round trips per control step, and at each one the GPU's queue drains
and waits for the host (docs/benchmarks.md, "The solver's loop without host round trips").

That loop never runs more than `model.opt.iterations` times: its predicate is false once the
iteration count reaches it. `fixed_trip_step` traces `mjx.step` and runs that one `while` as
`iterations` copies of its body, each followed by a select that keeps the state of every env whose
predicate was already false. A vmapped `while_loop` treats its finished envs the same way, so the
results agree to float rounding (tests/test_bounded_solver.py), and nothing goes to the host. What
it costs: once every env has converged, the copies left still run, where the loop would have stopped.
"""

from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp
from jax import lax
from jax.extend.core import Literal
from mujoco import mjx


def primitive_eqns(jaxpr, name: str) -> list:
    """The equations of a primitive in a jaxpr, nested jaxprs (scan bodies, cond branches, jit) included."""
    found = []
    for eqn in jaxpr.eqns:
        if eqn.primitive.name == name:
            found.append(eqn)
        for param in eqn.params.values():
            for sub in param if isinstance(param, (list, tuple)) else [param]:
                sub = getattr(sub, "jaxpr", sub)
                if hasattr(sub, "eqns"):
                    found += primitive_eqns(sub, name)
    return found


def _guarded_iterations(params: dict, args: list, bound: int) -> list:
    cond, body = params["cond_jaxpr"], params["body_jaxpr"]
    n_cond, n_body = params["cond_nconsts"], params["body_nconsts"]
    cond_consts, body_consts, carry = args[:n_cond], args[n_cond:n_cond + n_body], list(args[n_cond + n_body:])
    for _ in range(bound):
        (keep_going,) = jax.core.eval_jaxpr(cond.jaxpr, cond.consts, *cond_consts, *carry)
        stepped = jax.core.eval_jaxpr(body.jaxpr, body.consts, *body_consts, *carry)
        carry = [jnp.where(keep_going, new, old) for new, old in zip(stepped, carry)]
    return carry


def with_bounded_loop(fn: Callable[..., Any], bound: int) -> Callable[..., Any]:
    """`fn`, whose one while loop must end within `bound` iterations, with that loop unrolled into
    `bound` guarded iterations. Exact only if the bound holds: the caller vouches for it. A loop
    nested inside another construct, or a second loop, raises rather than be cut short."""

    def bounded(*args):
        closed, out_shape = jax.make_jaxpr(fn, return_shape=True)(*args)
        jaxpr = closed.jaxpr
        top_level = sum(eqn.primitive is lax.while_p for eqn in jaxpr.eqns)
        loops = len(primitive_eqns(jaxpr, lax.while_p.name))  # a scan is a primitive of its own
        if top_level > 1 or loops != top_level:
            raise NotImplementedError(
                f"{getattr(fn, '__name__', fn)} has {loops} while loops ({top_level} at its top level); "
                "with_bounded_loop bounds one top-level loop only")

        values = dict(zip(jaxpr.constvars, closed.consts))
        values.update(zip(jaxpr.invars, jax.tree.leaves(args)))

        def read(var):
            return var.val if isinstance(var, Literal) else values[var]

        for eqn in jaxpr.eqns:
            inputs = [read(v) for v in eqn.invars]
            if eqn.primitive is lax.while_p:
                outputs = _guarded_iterations(eqn.params, inputs, bound)
            else:
                bind_params = eqn.primitive.get_bind_params(eqn.params)
                # jax < 0.10 returned (subfuns, params); later versions return params alone.
                subfuns, params = bind_params if isinstance(bind_params, tuple) else ((), bind_params)
                with eqn.ctx.manager:
                    outputs = eqn.primitive.bind(*subfuns, *inputs, **params)
                outputs = outputs if eqn.primitive.multiple_results else [outputs]
            values.update(zip(eqn.outvars, outputs))
        return jax.tree.unflatten(jax.tree.structure(out_shape), [read(v) for v in jaxpr.outvars])

    return bounded


def fixed_trip_step(model: mjx.Model) -> Callable[[mjx.Data], mjx.Data]:
    """`mjx.step(model, data)` with no data-dependent loop (module docstring). For one env; vmap it."""
    # The solver's predicate includes `solver_niter >= m.opt.iterations`, so this is its bound.
    return with_bounded_loop(lambda data: mjx.step(model, data), int(model.opt.iterations))
