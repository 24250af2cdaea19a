"""A run's launch: compiling init, the training chunk and the evaluation side by side, and the
record of where the launch's wall clock went.

XLA compiles outside the GIL, so on one device init, the chunk and the evaluation compile side by
side from shapes alone (docs/benchmarks.md, "Where the compile time goes"). Tracing holds the GIL,
so the chunk, needed first, is traced alone before the others start, and training does not wait
for the evaluation: it finishes compiling during the first chunks. init also runs in its thread
as soon as it is compiled: its first run on a GPU pays for loading the solver libraries' kernels
(seconds on an H100), which then overlaps the chunk's compilation. On several devices the sharded
state's layouts are known only from init's output, so init runs first.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import dataclasses
import time
from typing import Any, Callable

import jax

from retd3_jax.training import CONCURRENT_GRAPHS

# Measured on an H100 (docs/benchmarks.md, "Compile options"): the training chunk compiles in
# about 10 s less without XLA's Triton GEMM autotuning, and then trains about 7 % slower.
FAST_COMPILE_OPTIONS = {"xla_gpu_enable_triton_gemm": False}
# init runs once and the evaluation's 600 sequential small steps took the same 2.0 s with GPU
# autotuning off as with it on (H200, docs/benchmarks.md "The 30 s goal"), so they skip autotuning
# entirely; the training chunk keeps it, as untuned it trained 2.9 times slower.
FAST_COMPILE_SIDE_OPTIONS = {**FAST_COMPILE_OPTIONS, "xla_gpu_autotune_level": 0}
# The phases of summary.json "seconds"; "build" holds the env, the functions, the checkpoint
# manager and the first device work (the keys).
PHASES = ("build", "init", "compile", "train", "evaluate", "checkpoint")


def chunk_compiler_options(options: dict[str, Any] | None) -> dict[str, Any]:
    """The training chunk's XLA options: `options`, and CUDA graphs that run independent kernels at once."""
    return {**(options or {}), **CONCURRENT_GRAPHS}


class Clock:
    """Where a process's wall clock went (`seconds`, per phase: the 1M-steps-in-30-s goal of
    docs/benchmarks.md is decided by these, not by the training rate) and when each step of the
    launch finished (`timeline`, seconds from the start): compiling and init overlap in threads,
    so only the order of events shows what waited for what."""

    def __init__(self):
        self.start = time.time()
        self.timeline: dict[str, float] = {}
        self.seconds = dict.fromkeys(PHASES, 0.0)

    def mark(self, event: str) -> None:
        self.timeline[event] = round(time.time() - self.start, 3)

    @contextlib.contextmanager
    def timed(self, phase: str):
        """Adds the time spent inside the block to seconds[phase]."""
        start = time.time()
        try:
            yield
        finally:
            self.seconds[phase] += time.time() - start

    def ready(self, fn_or_future):
        """The compiled function, waiting for it if it is still compiling in a thread (a Future);
        the wait counts as compile time, so that the phases never overlap."""
        if not isinstance(fn_or_future, concurrent.futures.Future):
            return fn_or_future
        with self.timed("compile"):
            return fn_or_future.result()


@dataclasses.dataclass
class Compiled:
    """What `compile_side_by_side` started: the chunk, compiled; init's output (sharded: already
    there), the log and the evaluation, as futures until they are needed."""

    train_chunk: Callable
    initialised: Any  # a Future of init's output, or the state itself
    log: concurrent.futures.Future
    evaluate: concurrent.futures.Future


def compile_side_by_side(clock: Clock, init, train_chunk, evaluate, keys, eval_keys, shapes, sharded: bool,
                         open_log: Callable[[], Any], fast_compile: bool, side_work: Callable[[], Any]) -> Compiled:
    """Trace and compile the chunk here while threads compile and run init, open the metrics log
    (`open_log`), compile the evaluation and do `side_work` (an import needed at the end).

    Two workers: init and the metrics log are what training waits for, so they start first. The
    evaluation is first needed after a chunk or more; it is traced only once the log is open, as
    both hold the GIL: with a warm cache, tracing it beside the log's import delayed training by
    4.3 s (H100, docs/benchmarks.md, "The 30 s launch on four H100s"). `side_work` takes the next
    free worker. `fast_compile`: FAST_COMPILE_OPTIONS for the chunk, FAST_COMPILE_SIDE_OPTIONS for
    the others (the maths is the same).
    """
    pool = concurrent.futures.ThreadPoolExecutor(2)
    options, side_options = (FAST_COMPILE_OPTIONS, FAST_COMPILE_SIDE_OPTIONS) if fast_compile else (None, None)

    def compile_and_run_init():
        compiled = init.lower(keys).compile(side_options)
        clock.mark("init compiled")
        out = jax.block_until_ready(compiled(keys))
        clock.mark("init ran")
        return out

    def opened_log():
        log = open_log()
        clock.mark("metrics log opened")
        return log

    def compile_evaluate():
        log.result()
        lowered = evaluate.lower(shapes.agent.actor_params, eval_keys)
        clock.mark("evaluation lowered")
        compiled = lowered.compile(side_options)
        clock.mark("evaluation compiled")
        return compiled

    try:
        with clock.timed("compile"):
            lowered_chunk = train_chunk.lower(shapes)
            clock.mark("chunk lowered")
            initialised = shapes if sharded else pool.submit(compile_and_run_init)
            # Opening the log imports TensorBoard's writer: 3-4 s on the H200's host, on the critical
            # path when it followed the compilation (docs/benchmarks.md, "The launch, step by step").
            log = pool.submit(opened_log)
            evaluated = pool.submit(compile_evaluate)
            pool.submit(side_work)
            chunk = lowered_chunk.compile(chunk_compiler_options(options))
            clock.mark("chunk compiled")
    except BaseException:  # a stop (KeyboardInterrupt) while compiling: start nothing more
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown(wait=False)
    return Compiled(chunk, initialised, log, evaluated)


def state_shapes(clock: Clock, init, keys, sharded: bool):
    """The training state's shapes, from shapes alone on one device; on several, init's output
    itself (its layouts are known only from it)."""
    with clock.timed("compile"):
        return jax.block_until_ready(init(keys)) if sharded else jax.eval_shape(init, keys)
