"""Where a launch's wall clock goes: one bar per `train.py` run, from the process's start to its
summary, cut at the events of summary.json's "timeline_s" (runs from before the timeline existed
are drawn from their "seconds" phases, in order).

    python -m bench.plot_launch --out docs/launch_h200.png LABEL=RUN/summary.json ...

The segments are the critical path: what came before the run (imports, the accelerator), building
the env, tracing and lowering the training chunk (Python), compiling it (XLA), waiting for init and
the metrics log, training (with the evaluations inside the loop), and finishing. Markers show when
init and the evaluation, compiled side by side, were ready.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

SEGMENTS = (  # (label, timeline event that ends it, colour)
    ("build", "built", "#9e9e9e"),
    ("trace + lower the chunk", "chunk lowered", "#ffb74d"),
    ("compile the chunk", "chunk compiled", "#e53935"),
    ("wait for init and the log", "training starts", "#8e24aa"),
    ("train (and evaluate)", "training done", "#43a047"),
)
PHASES = (  # summary.json "seconds" -> (segment, colour), for runs without a timeline
    ("build", "build", "#9e9e9e"), ("compile", "compile the chunk", "#e53935"),
    ("init", "wait for init and the log", "#8e24aa"), ("train", "train (and evaluate)", "#43a047"),
    ("evaluate", "train (and evaluate)", "#43a047"), ("checkpoint", "checkpoint + finish", "#1e88e5"),
    ("finish", "checkpoint + finish", "#1e88e5"))


def segments_of(summary: dict) -> list[tuple[str, float, float, str]]:
    """(label, start, end, colour) in seconds from the process's start (0 if unknown)."""
    offset = summary.get("startup_s") or 0.0
    out = [("before the run", 0.0, offset, "#bdbdbd")] if offset else []
    timeline = summary.get("timeline_s")
    if timeline:
        start = 0.0
        for label, event, colour in SEGMENTS:
            out.append((label, offset + start, offset + timeline[event], colour))
            start = timeline[event]
        out.append(("checkpoint + finish", offset + start, offset + summary["wall_clock_s"], "#1e88e5"))
    else:
        start = 0.0  # "compile" then holds the chunk's tracing and lowering too
        for phase, label, colour in PHASES:
            length = summary["seconds"].get(phase, 0.0)
            out.append((label, offset + start, offset + start + length, colour))
            start += length
    return out


def plot(runs: list[tuple[str, dict]], out: Path, title: str, goal_s: float | None) -> None:
    from retd3_jax.figures import pyplot

    plt = pyplot()
    fig, ax = plt.subplots(figsize=(10, 0.5 * len(runs) + 2.6), dpi=110)
    seen = set()
    for row, (label, summary) in enumerate(runs):
        y = len(runs) - 1 - row
        for name, start, end, colour in segments_of(summary):
            ax.barh(y, end - start, left=start, color=colour, edgecolor="white", height=0.7,
                    label=None if name in seen else name)
            seen.add(name)
        offset = summary.get("startup_s") or 0.0
        for event, marker in (("init ran", "v"), ("evaluation compiled", "^")):
            t = (summary.get("timeline_s") or {}).get(event)
            if t is not None:
                ax.plot(offset + t, y + 0.42 * (1 if marker == "v" else -1), marker, color="black", ms=5,
                        label=None if event in seen else f"{event} (side thread)")
                seen.add(event)
        total = offset + summary["wall_clock_s"]
        ax.text(total + 0.3, y, f"{total:.1f} s", va="center", fontsize=8)
    if goal_s:
        ax.axvline(goal_s, color="black", ls="--", lw=1, label=f"{goal_s:.0f} s goal")
    ax.set_yticks(range(len(runs)), [label for label, _ in reversed(runs)], fontsize=8)
    ax.set_xlabel("seconds from the process's start")
    ax.set_title(title, fontsize=10)
    ax.grid(axis="x", alpha=0.3)
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=4, frameon=False)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+", metavar="LABEL=SUMMARY_JSON")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--title", default="1M RE-TD3 env steps at 4096 envs: where the launch goes")
    ap.add_argument("--goal", type=float, default=30.0, help="draw this many seconds as a line (0: none)")
    args = ap.parse_args(argv)
    runs = []
    for item in args.runs:
        label, sep, path = item.partition("=")
        if not sep or not label:
            ap.error(f"expected LABEL=SUMMARY_JSON, got {item!r}")
        try:
            summary = json.loads(Path(path).read_text())
        except (OSError, ValueError) as e:
            ap.error(f"{path}: {e}")
        if "seconds" not in summary or "wall_clock_s" not in summary:
            ap.error(f"{path}: not a train.py summary.json (no 'seconds' or 'wall_clock_s')")
        runs.append((label, summary))
    plot(runs, args.out, args.title, args.goal or None)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
