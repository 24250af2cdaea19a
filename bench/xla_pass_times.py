"""Where XLA's compile time goes inside one module: HLO passes and XLA's scoped timers, summed
from XLA's own log.

    TF_CPP_MIN_LOG_LEVEL=0 TF_CPP_VMODULE=hlo_pass_pipeline=1,gpu_compiler=1,nvptx_compiler=1 \\
        python -m bench.compile_time --num-envs 4096 --seeds 0 2> xla.log
    python -m bench.xla_pass_times xla.log --module jit_multi_chunk --json OUT.json

`hlo_pass_pipeline=1` makes XLA log each HLO pass's time ("HLO pass: NAME time: ..."); the compiler
files (`cpu_compiler`, `gpu_compiler`, `nvptx_compiler`) log their scoped timers ("... time: ...",
e.g. "Running HLO passes on [MODULE]"). Lines are tied to a module through the thread that logged
them: each thread's latest "on module NAME" or "[NAME]" decides. The sums tell whether a compile
is spent optimising HLO or emitting and assembling kernels (docs/benchmarks.md, "The launch").
A nested pipeline (such as "simplification") is logged as a pass of its own as well as its passes,
so pass times overlap; the timers ("Running HLO passes on [...]") give the totals.
"""

from __future__ import annotations

import argparse
import collections
import re

from bench.common import write_json

# glog: "I1221 20:56:38.435033   16590 file.cc:176] message"
LINE = re.compile(r"^[IWEF]\d{4} [\d:.]+\s+(\d+) (\S+?):\d+\] (.*)$")
PASS = re.compile(r"^HLO pass: (\S+) time: [^(]*\((\d+) us\)")
TIMER = re.compile(r"^(.*?) time: [^(]*\((\d+) us\)")
MODULE = re.compile(r"on module (\S+?):|\[(\S+?)\]")


def summarize(lines, module: str | None = None, top: int = 25) -> dict:
    """Pass and timer totals (seconds) of `module` (every module if None), largest first."""
    current: dict[str, str] = {}  # thread -> module it last named
    passes, calls, timers = collections.Counter(), collections.Counter(), collections.Counter()
    for raw in lines:
        m = LINE.match(raw.rstrip("\n"))
        if not m:
            continue
        thread, source, text = m.groups()
        named = MODULE.search(text)
        if named:
            current[thread] = named.group(1) or named.group(2)
        if module is not None and current.get(thread) != module:
            continue
        p = PASS.match(text)
        if p:
            passes[p.group(1)] += int(p.group(2))
            calls[p.group(1)] += 1
            continue
        t = TIMER.match(text)
        if t and source != "hlo_pass_pipeline.cc":
            # a timer's label may name its module; the label without it groups repeated timers
            timers[MODULE.sub("[]", t.group(1)).strip()] += int(t.group(2))
    return {
        "module": module,
        "passes": [{"name": k, "seconds": v / 1e6, "calls": calls[k]} for k, v in passes.most_common(top)],
        "timers": [{"label": k, "seconds": v / 1e6} for k, v in timers.most_common(top)],
    }


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("log", help="stderr of a process run with TF_CPP_VMODULE as above")
    ap.add_argument("--module", default=None, help="only this HLO module (e.g. jit_multi_chunk)")
    ap.add_argument("--top", type=int, default=25)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    if args.top < 1:
        ap.error("--top must be >= 1")
    with open(args.log, errors="replace") as f:
        result = summarize(f, args.module, args.top)
    if not result["passes"] and not result["timers"]:
        raise SystemExit(f"{args.log}: no XLA pass or timer lines{' for ' + args.module if args.module else ''}; "
                         "was TF_CPP_VMODULE set as the docstring says?")
    print("HLO passes (nested pipelines overlap their passes):")
    for p in result["passes"]:
        print(f"  {p['seconds']:8.3f} s  {p['calls']:4d} x  {p['name']}")
    print("timers:")
    for t in result["timers"]:
        print(f"  {t['seconds']:8.3f} s  {t['label'][:120]}")
    if args.json:
        write_json(args.json, result)
    return result


if __name__ == "__main__":
    main()
