"""Where XLA's compile time goes inside one module: HLO passes and XLA's scoped timers, summed
from XLA's own log.

    TF_CPP_MIN_LOG_LEVEL=0 TF_CPP_VMODULE=hlo_pass_pipeline=1,gpu_compiler=1,nvptx_compiler=1 \\
        python -m bench.compile_time --num-envs 4096 --seeds 0 2> xla.log
    python -m bench.xla_pass_times xla.log --module jit_multi_chunk --json OUT.json

`hlo_pass_pipeline=1` makes XLA log each HLO pass's time ("HLO pass: NAME time: ..."); the compiler
files (`cpu_compiler`, `gpu_compiler`, `nvptx_compiler`) log their scoped timers ("... time: ...",
e.g. "Running HLO passes on [MODULE]"). Lines are tied to a module through the thread that logged
them: a timer's label names its module where it has one; otherwise the logging thread's latest
"on module NAME" or "[NAME]" decides (XLA's kernel-compiling threads name none: their timers count
where their label names the module). The sums tell whether a compile
is spent optimising HLO or emitting and assembling kernels (docs/benchmarks.md, "The launch").
A nested pipeline (such as "simplification") is logged as a pass of its own as well as its passes,
so pass times overlap; the timers ("Running HLO passes on [...]") give the totals.
"""

from __future__ import annotations

import argparse
import collections
import gzip
import re

from bench.common import write_json

# glog: "I1221 20:56:38.435033   16590 file.cc:176] message"
LINE = re.compile(r"^[IWEF]\d{4} [\d:.]+\s+(\d+) (\S+?):\d+\] (.*)$")
PASS = re.compile(r"^HLO pass: (\S+) time: [^(]*\((\d+) us\)")
TIMER = re.compile(r"^(.*?) time: [^(]*\((\d+) us\)")
MODULE = re.compile(r"on module (\S+?):|\[(\S+?)\]")
# a timer's label may name its module: "Compiling [MODULE] for CPU", "GpuCompiler::RunBackend for MODULE"
LABEL_MODULE = re.compile(r"\[([^\]]+)\]| for (?!CPU\b)(\S+)$")


def summarize(lines, module: str | None = None, top: int = 25) -> dict:
    """Pass and timer totals (seconds) of `module` (every module if None), largest first."""
    current: dict[str, str] = {}  # thread -> module it last named
    passes, timers = collections.Counter(), collections.Counter()
    pass_calls, timer_calls = collections.Counter(), collections.Counter()
    for raw in lines:
        m = LINE.match(raw.rstrip("\n"))
        if not m:
            continue
        thread, source, text = m.groups()
        p = PASS.match(text)
        t = None if p or source == "hlo_pass_pipeline.cc" else TIMER.match(text)
        labelled = LABEL_MODULE.search(t.group(1)) if t else None
        if labelled:
            owner = labelled.group(1) or labelled.group(2)
        else:
            named = MODULE.search(text)
            if named:
                current[thread] = named.group(1) or named.group(2)
            owner = current.get(thread)
        if module is not None and owner != module:
            continue
        if p:
            passes[p.group(1)] += int(p.group(2))
            pass_calls[p.group(1)] += 1
        elif t:
            # the label without its module name groups the timers of repeated steps
            label = LABEL_MODULE.sub(lambda g: "[]" if g.group(1) else "", t.group(1)).strip()
            timers[label] += int(t.group(2))
            timer_calls[label] += 1
    return {
        "module": module,
        "passes": [{"name": k, "seconds": v / 1e6, "calls": pass_calls[k]} for k, v in passes.most_common(top)],
        # a timer run by several threads at once (one kernel each) sums to more than its wall clock
        "timers": [{"label": k, "seconds": v / 1e6, "calls": timer_calls[k]} for k, v in timers.most_common(top)],
    }


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("log", help="stderr of a process run with TF_CPP_VMODULE as above (may be .gz)")
    ap.add_argument("--module", default=None, help="only this HLO module (e.g. jit_multi_chunk)")
    ap.add_argument("--top", type=int, default=25)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    if args.top < 1:
        ap.error("--top must be >= 1")
    opener = gzip.open if args.log.endswith(".gz") else open
    with opener(args.log, "rt", errors="replace") as f:
        result = summarize(f, args.module, args.top)
    if not result["passes"] and not result["timers"]:
        raise SystemExit(f"{args.log}: no XLA pass or timer lines{' for ' + args.module if args.module else ''}; "
                         "was TF_CPP_VMODULE set as the docstring says?")
    print("HLO passes (nested pipelines overlap their passes):")
    for p in result["passes"]:
        print(f"  {p['seconds']:8.3f} s  {p['calls']:4d} x  {p['name']}")
    print("timers:")
    for t in result["timers"]:
        print(f"  {t['seconds']:8.3f} s  {t['calls']:4d} x  {t['label'][:120]}")
    if args.json:
        write_json(args.json, result)
    return result


if __name__ == "__main__":
    main()
