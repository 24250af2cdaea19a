"""Where the time of one training chunk goes: device kernel time per phase, and the idle gaps.

    python -m bench.profile_chunk --algo retd3 --num-envs 4096 --json OUT.json

Builds `train.py`'s jitted init and training chunk for the default parallel preset, runs chunks
until learning has started (the first also compiles), then records one more chunk with
`jax.profiler` and reads the Perfetto trace it writes. Each device kernel is put in the phase
whose `jax.named_scope` (see `training.py`: act, env_step, replay_insert, replay_sample,
critic_update, actor_update, learn, metrics) appears in its trace entry, the innermost first;
kernels with none are "other". Reported: the chunk's wall time, kernel time per phase, the
kernel count, how much of the wall time the device was busy, kernel time per XLA module (the
trace's `hlo_module`), and the costliest kernels. `bench/brax_peer.py --profile-report` uses the
same summary for a window of Brax's own training.
Runs on the CPU at toy size in the tests, where "device kernels" are XLA's CPU thunks, if the
trace has them at all; the numbers mean something only on the GPU.
"""

from __future__ import annotations

import argparse
import collections
import gzip
import json
import re
import tempfile
import time
from pathlib import Path

import jax

from bench.common import write_json
from retd3_jax import config, envs, evaluation, launch, runner

# Innermost first: a kernel of critic_update also carries "learn" in its name stack.
PHASES = ("critic_update", "actor_update", "replay_sample", "learn", "env_step", "replay_insert", "act", "metrics")


def process_names(events: list[dict]) -> dict:
    """{pid: the trace's name of that process}."""
    return {e["pid"]: e.get("args", {}).get("name", "") for e in events
            if e.get("ph") == "M" and e.get("name") == "process_name"}


def device_events(trace: dict) -> list[dict]:
    """The complete ('X') events of the device processes (GPU streams; on the CPU, XLA's host ones)."""
    events = trace["traceEvents"] if isinstance(trace, dict) else trace
    names = process_names(events)
    device_pids = {pid for pid, name in names.items() if "/device:" in name and "CPU" not in name.upper()[:12]}
    if not device_pids:  # CPU backend: XLA's thunks run in the host process
        device_pids = {pid for pid, name in names.items() if "/host:CPU" in name}
    return [e for e in events if e.get("ph") == "X" and e.get("pid") in device_pids and "dur" in e
            and not e.get("name", "").startswith("$")]  # "$file:line fn" are Python frames


def host_api_calls(trace: dict | list, top: int = 25) -> dict:
    """What the host threads spent their time on, by event name (CUDA API calls such as kernel and
    graph launches, stream synchronisations and copies, and XLA's own thunk events): the answer to
    whether the GPU waited on launches or on the host waiting for it. Python frames ("$...") and
    the device processes' events are left out; nested events count in full, each under its own name."""
    events = trace["traceEvents"] if isinstance(trace, dict) else trace
    device = {id(e) for e in device_events(trace)}
    device_pids = {pid for pid, name in process_names(events).items() if "/device:" in name}
    by_name = collections.defaultdict(lambda: [0.0, 0])
    for e in events:
        if (e.get("ph") != "X" or "dur" not in e or id(e) in device or e.get("pid") in device_pids
                or e.get("name", "").startswith("$")):
            continue
        entry = by_name[e["name"]]
        entry[0] += e["dur"]
        entry[1] += 1
    ranked = sorted(by_name.items(), key=lambda kv: -kv[1][0])
    return {"events": sum(n for _, n in by_name.values()),
            "top": [{"name": name, "total_ms": t / 1e3, "count": n} for name, (t, n) in ranked[:top]]}


def read_trace(trace_dir: str | Path) -> dict:
    """The Perfetto trace `jax.profiler` wrote under trace_dir."""
    trace_file = next(Path(trace_dir).rglob("perfetto_trace.json.gz"))
    with gzip.open(trace_file) as f:
        return json.load(f)


def read_trace_events(trace_dir: str | Path) -> list[dict]:
    """The device events of the Perfetto trace `jax.profiler` wrote under trace_dir."""
    return device_events(read_trace(trace_dir))


def hlo_op_names(hlo_text: str) -> dict[str, str]:
    """{instruction name: its op_name metadata, the JAX name stack} from compiled HLO text.

    Each name is also keyed as GPU kernels spell it, dots as underscores ("loop_fusion.3" runs as
    the kernel "loop_fusion_3").
    """
    names = {m.group(1): m.group(2) for m in re.finditer(r'%?([\w.\-]+) = [^\n]*?metadata=\{[^}]*?op_name="([^"]*)"', hlo_text)}
    return {**{k.replace(".", "_"): v for k, v in names.items()}, **names}


def phase_of(event: dict, op_names: dict[str, str]) -> str:
    """The event's phase, from its own name and arguments or else from its HLO instruction's name stack."""
    args = event.get("args", {})
    text = event.get("name", "") + " " + json.dumps(args)
    for key in ("hlo_op", "name", "long_name"):
        if isinstance(args.get(key), str):
            text += " " + op_names.get(args[key].split(" ")[0].lstrip("%"), "")
    text += " " + op_names.get(event.get("name", ""), "")
    return next((p for p in PHASES if p in text), "other")


def busy_time(events: list[dict]) -> float:
    """Length of the union of the events' intervals (us): time when at least one kernel ran."""
    total, end = 0.0, float("-inf")
    for start, stop in sorted((e["ts"], e["ts"] + e["dur"]) for e in events):
        if start > end:
            total += stop - start
            end = stop
        elif stop > end:
            total += stop - end
            end = stop
    return total


def idle_before(events: list[dict], phases: list[str]) -> dict[str, float]:
    """{phase: device idle time (us) that ends with a kernel of that phase}: each gap in which no
    kernel runs is charged to the kernel that ends it, i.e. to the phase the device was waiting to
    start (a host round trip, or launches slower than the kernels). phases[i] is events[i]'s."""
    idle = collections.defaultdict(float)
    end = None
    for start, stop, phase in sorted((e["ts"], e["ts"] + e["dur"], p) for e, p in zip(events, phases)):
        if end is not None and start > end:
            idle[phase] += start - end
        end = stop if end is None else max(end, stop)
    return dict(idle)


def other_after(events: list[dict], phases: list[str]) -> dict[str, int]:
    """{phase: how many unattributed ("other") kernels run next after a kernel of that phase}: where
    the kernels without a name (copies XLA inserts, cuBLAS's) sit in the timeline."""
    counts = collections.Counter()
    last = "start"
    for _, phase in sorted(((e["ts"], p) for e, p in zip(events, phases)), key=lambda tp: tp[0]):
        if phase == "other":
            counts[last] += 1
        else:
            last = phase
    return dict(counts)


def by_stream(events: list[dict], phases: list[str]) -> dict[str, dict]:
    """{stream: kernels, kernel time (s) and kernels per phase}, the trace's thread of each device
    event being its stream.
    graph_kernels counts those the GPU ran as nodes of a CUDA graph (XLA's command buffers), which
    the host launches a whole graph at a time rather than one by one."""
    streams = collections.defaultdict(lambda: {"kernels": 0, "graph_kernels": 0, "kernel_s": 0.0,
                                               "phases": collections.Counter()})
    for e, phase in zip(events, phases):
        s = streams[str(e.get("tid", "?"))]
        s["kernels"] += 1
        s["graph_kernels"] += "cuda_graph_id" in e.get("args", {})
        s["kernel_s"] += e["dur"] / 1e6
        s["phases"][phase] += 1
    return {k: {**v, "phases": dict(v["phases"].most_common())} for k, v in sorted(streams.items())}


def summarise(events: list[dict], wall_s: float, op_names: dict[str, str], top: int = 25) -> dict:
    by_phase = collections.defaultdict(lambda: [0.0, 0])
    by_name = collections.defaultdict(lambda: [0.0, 0, ""])
    by_module = collections.defaultdict(lambda: [0.0, 0])
    events = sorted(events, key=lambda e: e["ts"])  # once: busy_time, idle_before and other_after sort again, in O(n) on sorted input
    event_phases = [phase_of(e, op_names) for e in events]
    idle = idle_before(events, event_phases)
    for e, phase in zip(events, event_phases):
        module = by_module[e.get("args", {}).get("hlo_module", "?")]
        module[0] += e["dur"]
        module[1] += 1
        by_phase[phase][0] += e["dur"]
        by_phase[phase][1] += 1
        entry = by_name[e["name"]]
        entry[0] += e["dur"]
        entry[1] += 1
        entry[2] = phase
    kernel_s = sum(v[0] for v in by_phase.values()) / 1e6
    busy_s = busy_time(events) / 1e6
    return {
        "wall_s": wall_s,
        "kernel_s": kernel_s,
        "kernels": len(events),
        "busy_s": busy_s,
        "busy_fraction": busy_s / wall_s if wall_s else None,
        # Kernel time beyond the busy time: kernels that ran while another was running (streams).
        "concurrent_s": max(kernel_s - busy_s, 0.0),
        "streams": by_stream(events, event_phases),
        "phases": {p: {"kernel_s": t / 1e6, "kernels": n, "share": t / 1e6 / kernel_s if kernel_s else None,
                       "idle_before_s": idle.get(p, 0.0) / 1e6}
                   for p, (t, n) in sorted(by_phase.items(), key=lambda kv: -kv[1][0])},
        "other_after": other_after(events, event_phases),
        "modules": {m: {"kernel_s": t / 1e6, "kernels": n} for m, (t, n) in sorted(by_module.items(), key=lambda kv: -kv[1][0])},
        "top_kernels": [{"name": name, "total_ms": t / 1e3, "count": n, "phase": phase}
                        for name, (t, n, phase) in sorted(by_name.items(), key=lambda kv: -kv[1][0])[:top]],
        "example_args": [e.get("args", {}) for e in events[:3]],
    }


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--algo", default="retd3")
    p.add_argument("--num-envs", type=int, default=4096)
    p.add_argument("--buffer-size", type=int, default=None, help="smaller for toy runs")
    p.add_argument("--steps-per-chunk", type=int, default=None, help="default: the preset's")
    p.add_argument("--overlap-learning", action="store_true", help="train.py --overlap-learning")
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)
    if args.num_envs < 1:
        p.error("--num-envs must be positive")
    overrides = dict(algo=args.algo, num_envs=args.num_envs, seeds=[0], progress=False,
                     overlap_learning=args.overlap_learning)
    if args.buffer_size:
        overrides["buffer_size"] = args.buffer_size
    if args.steps_per_chunk:
        overrides["steps_per_chunk"] = args.steps_per_chunk
    cfg = config.resolve_config(overrides)
    init, chunk, per_chunk, _ = runner.make_functions(cfg, envs.make("LaikagoWalk", **cfg["env"]))
    keys, _ = evaluation.seed_keys(cfg["seeds"])
    ts = init(keys)
    compiled = chunk.lower(ts).compile(launch.chunk_compiler_options(None))
    op_names = hlo_op_names(compiled.as_text())
    chunks_before = 1 + -(-max(cfg["learning_starts"], cfg["batch_size"]) // per_chunk)
    for _ in range(chunks_before):  # warm up, and fill the buffer until every step learns
        ts, metrics = compiled(ts)
    jax.block_until_ready(ts)
    with tempfile.TemporaryDirectory() as trace_dir:
        with jax.profiler.trace(trace_dir, create_perfetto_trace=True):
            start = time.perf_counter()
            ts, metrics = compiled(ts)
            jax.block_until_ready((ts, metrics))
            wall_s = time.perf_counter() - start
        trace = read_trace(trace_dir)
        events = device_events(trace)
        host = host_api_calls(trace)
    out = {"algo": cfg["algo"], "num_envs": cfg["num_envs"], "batch_size": cfg["batch_size"],
           "updates_per_step": cfg["updates_per_step"], "steps_per_chunk": per_chunk // cfg["num_envs"],
           "updates_in_chunk": float(metrics["updates"][0]), "overlap_learning": cfg["overlap_learning"],
           "device": str(jax.devices()[0].device_kind), "jax": jax.__version__, **summarise(events, wall_s, op_names)}
    out["kernels_per_batched_step"] = out["kernels"] / out["steps_per_chunk"]
    out["host"] = host
    print(f"{out['algo']} {out['num_envs']} envs: chunk {wall_s * 1e3:.1f} ms, {out['kernels']} kernels, "
          f"busy {out['busy_s'] * 1e3:.1f} ms, {out['concurrent_s'] * 1e3:.1f} ms of it two kernels at once, "
          f"{len(out['streams'])} streams")
    for phase, v in out["phases"].items():
        print(f"  {phase:>14}: {v['kernel_s'] * 1e3:9.2f} ms in {v['kernels']:6d} kernels, "
              f"{v['idle_before_s'] * 1e3:8.2f} ms idle before them")
    write_json(args.json, out)
    return out


if __name__ == "__main__":
    main()
