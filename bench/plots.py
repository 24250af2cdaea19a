"""Figures from the benchmarks' JSON: throughput against num_envs, where a launch's time goes, and
one batched env step of two training loops from their profiles.

    python -m bench.plots throughput --out docs/figures/throughput.png JSON [JSON ...]
    python -m bench.plots launch --out docs/figures/launch.png LABEL=RUN/summary.json [...]
    python -m bench.plots profile --out docs/figures/profile.png "ours RE-TD3=ours.json" "Brax SAC=brax.json"
    python -m bench.plots time-to-walk --out docs/figures/time_to_walk.png ttw.jsonl [...]

throughput  One line with markers per series, log-scale env steps/s (y) against num_envs (x, log2
            ticks labelled 128, 1024, ...); when every point has the same num_envs, one labelled
            bar per series instead. Reads
              bench/env_throughput.py    {"meta", "results": [{num_envs, env, raw}]} -> "LaikagoWalk env"
                                         and "raw mjx.step" (control steps/s, i.e. env steps/s, no learning)
              bench/train_throughput.py  [{num_envs, env_steps_per_s, algo, overlap_learning}] ->
                                         "ours RE-TD3 N=4 (train)", "ours RE-TD3 N=4 (train, overlap)", ...
              bench/brax_peer.py         {algo: "brax_sac"|"brax_ppo", num_envs, env_steps_per_s} (or a list)
            Points with the same series label from different files merge into one line; points
            without a rate (a failed size, a Brax run too short for a steady rate) are skipped with a
            note. A CSV with columns series,num_envs,env_steps_per_s,source_file is written next to
            the PNG (same stem). The title names the device; files from different devices are still
            drawn, titled "mixed devices", with a warning.
launch      One bar per `train.py` run, from the process's start to its summary, cut at the events
            of summary.json's "timeline_s" (a summary without one is cut at its "seconds" phases, in
            order): the time before the run (imports), building the env, tracing and lowering the
            training chunk (Python), compiling it (XLA), waiting for init and the metrics log,
            training (with the evaluations inside the loop), and finishing. Markers show when init
            and the evaluation, compiled side by side, were ready.
profile     Per loop, ms per batched env step: the env step's kernels and the GPU's idle time
            waiting for them, and the same for everything else (the learner, acting, replay, the
            kernels without a name), from bench/profile_chunk.py's JSON (a chunk of our training) or
            bench/brax_peer.py --profile-report's (its "training_epoch"). Idle time is charged to
            the phase of the kernel that ends it (`profile_chunk.idle_before`). Times are under the
            profiler, which slows both loops.
time-to-walk
            The scaling of bench/time_to_walk.py's results (its JSON lines, or the .summary.json
            beside them) against num_envs, one line per learner and mode: time to walk, env steps
            to walk (median over seeds, bars from the fastest to the slowest seed; a bar that runs
            off the top means a seed never walked, a median that never walked is drawn as a cross at
            the top), and peak GPU memory. Each point is labelled with the seeds that walked. Runs
            at a num_envs not recorded (train.py's default, in results written before records
            carried it) are drawn at `--default-envs`. A CSV of the
            plotted numbers is written beside the PNG.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
from pathlib import Path
from typing import Any

from retd3_jax.figures import DISPLAY


def pyplot():
    """matplotlib.pyplot on the Agg backend (files only), imported when a figure is drawn."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save(fig, out: Path, dpi: int = 120) -> None:
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi)
    pyplot().close(fig)


def load_json(path: Path) -> Any:
    """A benchmark's JSON; SystemExit naming the file if it is missing or not JSON."""
    if not path.is_file():
        raise SystemExit(f"{path}: no such file")
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise SystemExit(f"{path}: invalid JSON ({e})")


def labelled(items: list[str]) -> list[tuple[str, Path]]:
    """LABEL=PATH arguments as (label, path); the label may hold "=", the path may not."""
    out = []
    for item in items:
        label, sep, path = item.rpartition("=")
        if not sep or not label:
            raise SystemExit(f"expected LABEL=JSON, got {item!r}")
        out.append((label, Path(path)))
    return out


def si(y: float, _pos=None) -> str:
    """300000 -> '300k', 1e6 -> '1M' (tick and bar labels)."""
    for scale, suffix in ((1e9, "G"), (1e6, "M"), (1e3, "k")):
        if y >= scale:
            return f"{y / scale:g}{suffix}"
    return f"{y:g}"


# --- throughput ------------------------------------------------------------------------------------

def train_label(r: dict) -> str:
    algo = r.get("algo") or "retd3"  # a record without "algo" is of the default learner
    if algo.startswith("brax_"):  # a rate derived from report times, not measured directly, says so
        return f"Brax {algo[5:].upper()} (train{', estimated' if r.get('estimated') else ''})"
    name = DISPLAY.get(algo, algo)
    if algo == "retd3":
        name += f" N={r.get('n_critics', 4)}"  # 4: the preset's
    # --overlap-learning is a different loop (the updates beside the env step): its own line
    return f"ours {name} (train{', overlap' if r.get('overlap_learning') else ''})"


def read_points(path: Path) -> tuple[list[dict], str | None]:
    """(points, device) of one file; a point is {series, num_envs, env_steps_per_s, source_file}."""
    data = load_json(path)
    rows: list[tuple[str, object, object]] = []  # (series, num_envs, rate)
    if isinstance(data, dict) and isinstance(data.get("results"), list) and isinstance(data.get("meta"), dict):
        device = data["meta"].get("device_kind") or data["meta"].get("device")
        for r in data["results"]:
            for key, label in (("env", "LaikagoWalk env"), ("raw", "raw mjx.step")):
                rows.append((label, r.get("num_envs"), (r.get(key) or {}).get("control_steps_per_s")))
    else:
        records = [data] if isinstance(data, dict) else data
        if not (isinstance(records, list) and records and all(
                isinstance(r, dict) and "num_envs" in r and ("env_steps_per_s" in r or "error" in r) for r in records)):
            raise SystemExit(f"{path}: unrecognised JSON shape (expected env_throughput, train_throughput "
                             "or brax_peer output)")
        devices = {r["device"] for r in records if r.get("device")}
        device = ", ".join(sorted(devices)) or None
        rows = [(train_label(r), r["num_envs"], r.get("env_steps_per_s")) for r in records]
    points = []
    for series, n, rate in rows:
        if not isinstance(rate, (int, float)) or not math.isfinite(rate) or not isinstance(n, int) or n <= 0:
            print(f"note: {path}: skipping {series} at num_envs={n} (no env_steps_per_s: {rate!r})")
            continue
        points.append({"series": series, "num_envs": n, "env_steps_per_s": float(rate), "source_file": str(path)})
    return points, device


def throughput_lines(points: list[dict], title: str, out: Path) -> None:
    from matplotlib.ticker import FuncFormatter

    fig, ax = pyplot().subplots(figsize=(7, 4.5))
    for series in dict.fromkeys(p["series"] for p in points):
        pts = sorted((p["num_envs"], p["env_steps_per_s"]) for p in points if p["series"] == series)
        ax.plot([x for x, _ in pts], [y for _, y in pts], marker="o", label=series)
    ax.set_xscale("log", base=2)
    ax.set_yscale("log")
    xs = [p["num_envs"] for p in points]
    lo, hi = math.floor(math.log2(min(xs))), math.ceil(math.log2(max(xs)))
    ticks = [2**k for k in range(lo, hi + 1)]
    ax.set_xticks(ticks, [str(t) for t in ticks])
    ax.set_xlim(2**lo / 1.3, 2**hi * 1.3)
    ax.yaxis.set_major_formatter(FuncFormatter(si))
    # minor ticks: label 2, 3, 5 x 10^k only, so a plot spanning several decades stays legible
    ax.yaxis.set_minor_formatter(FuncFormatter(lambda y, _: si(y) if f"{y:.0e}"[0] in "235" else ""))
    ax.set_xlabel("num_envs (parallel environments)")
    ax.set_ylabel("env steps/s")
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    save(fig, out)


def throughput_bars(points: list[dict], title: str, out: Path) -> None:
    """All points at one num_envs: one labelled horizontal bar per series, linear scale from 0."""
    from matplotlib.ticker import FuncFormatter

    fig, ax = pyplot().subplots(figsize=(7, 0.9 + 0.5 * len(points)))
    labels = [p["series"] for p in points][::-1]  # first series on top
    rates = [p["env_steps_per_s"] for p in points][::-1]
    bars = ax.barh(labels, rates, color=["tab:red" if lab.startswith("Brax") else "tab:blue" for lab in labels])
    ax.bar_label(bars, labels=[si(round(r, -3)) for r in rates], padding=3)
    ax.set_xlim(0, max(rates) * 1.15)
    ax.xaxis.set_major_formatter(FuncFormatter(si))
    ax.set_xlabel(f"env steps/s at {points[0]['num_envs']} envs")
    ax.set_title(title, fontsize=10)
    ax.grid(True, axis="x", alpha=0.3)
    fig.tight_layout()
    save(fig, out)


def throughput(args) -> list[dict]:
    points, devices = [], {}
    for path in args.json:
        file_points, device = read_points(path)
        points += file_points
        if device:
            devices.setdefault(device, []).append(str(path))
    if not points:
        raise SystemExit("no points with an env_steps_per_s in " + ", ".join(map(str, args.json)))
    title = "Throughput: env steps/s vs num_envs"
    if len(devices) > 1:
        print("warning: files come from different devices; their lines are not side by side: "
              + "; ".join(f"{d}: {', '.join(f)}" for d, f in devices.items()))
        title += " (mixed devices)"
    elif devices:
        title += f" ({next(iter(devices))})"
    order = {s: i for i, s in enumerate(dict.fromkeys(q["series"] for q in points))}  # first seen first
    points.sort(key=lambda q: (order[q["series"]], q["num_envs"]))
    one_size = len({q["num_envs"] for q in points}) == 1  # nothing to draw against: bars, not lines
    if one_size:
        throughput_bars(points, title.replace(" vs num_envs", ""), args.out)
    else:
        throughput_lines(points, title, args.out)
    csv_path = args.out.with_suffix(".csv")
    with csv_path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=["series", "num_envs", "env_steps_per_s", "source_file"])
        writer.writeheader()
        writer.writerows(points)
    print(f"wrote {args.out} ({'bars' if one_size else 'lines'}) and {csv_path} ({len(points)} points)")
    return points


# --- launch ----------------------------------------------------------------------------------------

SEGMENTS = (  # (label, timeline event that ends it, colour)
    ("build", "built", "#9e9e9e"),
    ("trace + lower the chunk", "chunk lowered", "#ffb74d"),
    ("compile the chunk", "chunk compiled", "#e53935"),
    ("wait for init and the log", "training starts", "#8e24aa"),
    ("train (and evaluate)", "training done", "#43a047"),
)
PHASES = (  # summary.json "seconds" -> (segment, colour), for a summary without a timeline
    ("build", "build", "#9e9e9e"), ("compile", "compile the chunk", "#e53935"),
    ("init", "wait for init and the log", "#8e24aa"), ("train", "train (and evaluate)", "#43a047"),
    ("evaluate", "train (and evaluate)", "#43a047"), ("checkpoint", "checkpoint + finish", "#1e88e5"),
    ("finish", "checkpoint + finish", "#1e88e5"))


def segments_of(summary: dict) -> list[tuple[str, float, float, str]]:
    """(label, start, end, colour) in seconds from the process's start (0 if unknown)."""
    offset = summary.get("startup_s") or 0.0
    out = [("before the run", 0.0, offset, "#bdbdbd")] if offset else []
    timeline = summary.get("timeline_s")
    start = 0.0
    if timeline:
        for label, event, colour in SEGMENTS:
            out.append((label, offset + start, offset + timeline[event], colour))
            start = timeline[event]
        out.append(("checkpoint + finish", offset + start, offset + summary["wall_clock_s"], "#1e88e5"))
    else:  # "compile" then holds the chunk's tracing and lowering too
        for phase, label, colour in PHASES:
            length = summary["seconds"].get(phase, 0.0)
            out.append((label, offset + start, offset + start + length, colour))
            start += length
    return out


def launch(args) -> list[tuple[str, dict]]:
    runs = []
    for label, path in labelled(args.runs):
        summary = load_json(path)
        if not isinstance(summary, dict) or "seconds" not in summary or "wall_clock_s" not in summary:
            raise SystemExit(f"{path}: not a train.py summary.json (no 'seconds' or 'wall_clock_s')")
        runs.append((label, summary))
    fig, ax = pyplot().subplots(figsize=(10, 0.5 * len(runs) + 2.6), dpi=110)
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
    if args.goal:
        ax.axvline(args.goal, color="black", ls="--", lw=1, label=f"{args.goal:.0f} s goal")
    ax.set_yticks(range(len(runs)), [label for label, _ in reversed(runs)], fontsize=8)
    ax.set_xlabel("seconds from the process's start")
    ax.set_title(args.title, fontsize=10)
    ax.grid(axis="x", alpha=0.3)
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=4, frameon=False)
    fig.tight_layout()
    save(fig, args.out, dpi=110)
    print(f"wrote {args.out}")
    return runs


# --- profile ---------------------------------------------------------------------------------------

PARTS = (  # (label, colour)
    ("env step: kernels", "#1565c0"),
    ("env step: GPU idle", "#90caf9"),
    ("the rest: kernels", "#e65100"),
    ("the rest: GPU idle", "#ffcc80"),
)


def per_step(profile: dict) -> dict[str, float]:
    """ms per batched env step of each part of PARTS."""
    if "training_epoch" in profile:  # Brax's window: its training epoch's module alone
        phases, steps = profile["training_epoch"].get("phases", {}), profile.get("batched_env_steps_in_window", 0)
    else:
        phases, steps = profile.get("phases", {}), profile.get("steps_per_chunk", 0)
    if steps < 1 or "env_step" not in phases or "idle_before_s" not in phases["env_step"]:
        raise SystemExit("not a profile of bench/profile_chunk.py or brax_peer.py --profile-report with idle "
                         "times: it needs batched env steps and an env_step phase with idle_before_s")
    env, rest = phases["env_step"], [v for p, v in phases.items() if p != "env_step"]
    ms = [env["kernel_s"], env["idle_before_s"],
          sum(v["kernel_s"] for v in rest), sum(v["idle_before_s"] for v in rest)]
    return {label: 1e3 * s / steps for (label, _), s in zip(PARTS, ms)}


def profile(args) -> dict[str, dict[str, float]]:
    bars = {label: per_step(load_json(path)) for label, path in labelled(args.profiles)}
    fig, ax = pyplot().subplots(figsize=(9, 1.5 + 0.6 * len(bars)))
    for row, (label, parts) in enumerate(bars.items()):
        left = 0.0
        for part, colour in PARTS:
            ax.barh(row, parts[part], left=left, color=colour, label=part if row == 0 else None)
            left += parts[part]
        ax.text(left, row, f" {left:.1f} ms", va="center")
        print(f"{label:>20}: " + ", ".join(f"{k} {v:.2f}" for k, v in parts.items()) + f"; in all {left:.2f} ms")
    ax.set_yticks(range(len(bars)), list(bars))
    ax.invert_yaxis()
    ax.set_xlabel("ms per batched env step (under the profiler)")
    ax.set_xlim(0, 1.15 * max(sum(v.values()) for v in bars.values()))
    ax.legend(ncol=4, fontsize=8, loc="lower center", bbox_to_anchor=(0.5, 1.0), frameon=False)
    fig.tight_layout()
    save(fig, args.out)
    return bars


# --- time to walk against num_envs -----------------------------------------------------------------

PEERS = {"brax_ppo": "Brax PPO", "brax_sac": "Brax SAC"}
TTW_PANELS = (("walk_s", "time to walk (s)"), ("env_steps_to_walk", "env steps to walk"),
              ("peak_gpu_gb", "peak GPU memory (GiB)"))


def ttw_rows(path: Path, default_envs: int) -> list[dict]:
    """Summary rows of one time_to_walk output (JSON lines or its .summary.json), num_envs filled in."""
    from bench import time_to_walk

    if path.suffix == ".jsonl":
        if not path.is_file():
            raise SystemExit(f"{path}: no such file")
        try:
            rows = time_to_walk.summarize(time_to_walk.read_results(path))
        except (json.JSONDecodeError, KeyError) as e:
            raise SystemExit(f"{path}: not bench/time_to_walk.py's JSON lines ({e})")
    else:
        rows = load_json(path)
        if not (isinstance(rows, list) and all(isinstance(r, dict) and "walk_s" in r and "learner" in r for r in rows)):
            raise SystemExit(f"{path}: not a bench/time_to_walk.py summary (expected a list of rows with learner, walk_s)")
    return [dict(r, num_envs=r.get("num_envs") or r.get("num_envs_run") or default_envs, source_file=str(path)) for r in rows]


def time_to_walk_plot(args) -> list[dict]:
    from matplotlib.ticker import FuncFormatter

    rows = [r for path in args.results for r in ttw_rows(path, args.default_envs)]
    if not rows:
        raise SystemExit("no time-to-walk results in " + " ".join(map(str, args.results)))
    plt = pyplot()
    fig, axes = plt.subplots(1, len(TTW_PANELS), figsize=(5.2 * len(TTW_PANELS), 4.2))
    # One line per learner, mode and card: time to walk depends on the card.
    series = list(dict.fromkeys((r["learner"], r["mode"], r.get("device")) for r in rows))
    several_devices = len({d for _, _, d in series}) > 1
    for ax, (key, title) in zip(axes, TTW_PANELS):
        spread = key != "peak_gpu_gb"
        values = [v for r in rows for v in (r[key].values() if spread else (r[key],)) if v is not None]
        top = 1.15 * max(values) if values else 1.0
        for i, (learner, mode, device) in enumerate(series):
            mine = sorted((r for r in rows if (r["learner"], r["mode"], r.get("device")) == (learner, mode, device)),
                          key=lambda r: r["num_envs"])
            xs = [r["num_envs"] for r in mine]
            colour = f"C{i}"
            label = ((PEERS.get(learner) or DISPLAY.get(learner, learner)) + ("" if mode == "cold" else f" ({mode})")
                     + (f", {device}" if several_devices else ""))
            if not spread:
                ax.plot(xs, [math.nan if r[key] is None else r[key] for r in mine], "-o", color=colour, label=label)
                continue
            medians = [math.nan if r[key]["median"] is None else r[key]["median"] for r in mine]
            ax.plot(xs, medians, "-o", color=colour, label=label)
            for x, r, m in zip(xs, mine, medians):
                low, high = r[key]["min"], r[key]["max"]
                if low is not None:  # a slowest seed that never walked: the bar runs off the top
                    ax.vlines(x, low, top if high is None else high, color=colour, alpha=0.5)
                if not math.isfinite(m):
                    m = 0.97 * top
                    ax.plot(x, m, "x", color=colour, ms=9)
                ax.annotate(f"{r['walked']}/{r['seeds']}", (x, m), textcoords="offset points", xytext=(5, 4),
                            fontsize=7, color=colour)
        ax.set_ylim(0, top)
        ax.set_xscale("log", base=2)
        ax.set_xticks(sorted({r["num_envs"] for r in rows}))
        ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _p: f"{int(v):,}"))
        if key == "env_steps_to_walk":
            ax.yaxis.set_major_formatter(FuncFormatter(si))
        ax.set(xlabel="num_envs", title=title)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize="small")
    devices = sorted({r["device"] for r in rows if r.get("device")})
    fig.suptitle(f"time to walk against num_envs ({', '.join(devices) or 'device not recorded'}; median and "
                 "range over seeds; labels: seeds that walked; x: a median seed that never walked)", fontsize="medium")
    fig.tight_layout()
    save(fig, args.out)
    with args.out.with_suffix(".csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["learner", "mode", "num_envs", "seeds", "walked", "walk_s_median", "walk_s_min", "walk_s_max",
                    "env_steps_to_walk_median", "env_steps_to_walk_min", "env_steps_to_walk_max", "peak_gpu_gb",
                    "device", "source_file"])
        for r in rows:
            w.writerow([r["learner"], r["mode"], r["num_envs"], r["seeds"], r["walked"],
                        *(r[k][q] for k in ("walk_s", "env_steps_to_walk") for q in ("median", "min", "max")),
                        r["peak_gpu_gb"], r.get("device") or "", r["source_file"]])
    print(f"{args.out} (numbers: {args.out.with_suffix('.csv')})")
    return rows


def main(argv: list[str] | None = None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="figure", required=True)
    t = sub.add_parser("throughput", help="env steps/s against num_envs")
    t.add_argument("json", type=Path, nargs="+", help="env_throughput, train_throughput or brax_peer JSON files")
    t.set_defaults(draw=throughput)
    la = sub.add_parser("launch", help="where each train.py launch's wall clock went")
    la.add_argument("runs", nargs="+", metavar="LABEL=SUMMARY_JSON")
    la.add_argument("--title", default="1M RE-TD3 env steps at 4096 envs: where the launch goes")
    la.add_argument("--goal", type=float, default=30.0, help="draw this many seconds as a line (0: none)")
    la.set_defaults(draw=launch)
    pr = sub.add_parser("profile", help="one batched env step of each loop, env step and the rest")
    pr.add_argument("profiles", nargs="+", metavar="LABEL=JSON")
    pr.set_defaults(draw=profile)
    tw = sub.add_parser("time-to-walk", help="time to walk, env steps to walk and memory against num_envs")
    tw.add_argument("results", type=Path, nargs="+", help="bench/time_to_walk.py JSON lines (.jsonl) or .summary.json")
    tw.add_argument("--default-envs", type=int, default=512,
                    help="the num_envs of runs at train.py's default (default 512)")
    tw.set_defaults(draw=time_to_walk_plot)
    for s in (t, la, pr, tw):
        s.add_argument("--out", type=Path, required=True, help="PNG to write")
    args = p.parse_args(argv)
    return args.draw(args)


if __name__ == "__main__":
    main()
