"""One batched env step of two training loops, side by side, from their profiles: the env step's
kernels and the GPU's idle time waiting for them, and the same for everything else (the learner,
acting, replay, and the kernels without a name).

    python -m bench.plot_profile --out docs/profile_h200.png "ours RE-TD3=ours_prof.json" "Brax SAC=brax_prof.json"

Reads `bench/profile_chunk.py`'s JSON (a chunk of our training) or `bench/brax_peer.py
--profile-report`'s (its "training_epoch"). Idle time is charged to the phase of the kernel that ends
it (`profile_chunk.idle_before`), so each bar is the device's timeline from its first kernel to its
last, per batched env step. Times are under the profiler, which slows both loops.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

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
                         "times (session 28 on): it needs batched env steps and an env_step phase")
    env, rest = phases["env_step"], [v for p, v in phases.items() if p != "env_step"]
    ms = [env["kernel_s"], env["idle_before_s"],
          sum(v["kernel_s"] for v in rest), sum(v["idle_before_s"] for v in rest)]
    return {label: 1e3 * s / steps for (label, _), s in zip(PARTS, ms)}


def main(argv: list[str] | None = None) -> dict[str, dict[str, float]]:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("profiles", nargs="+", metavar="LABEL=JSON")
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args(argv)
    bars = {}
    for spec in args.profiles:
        label, sep, path = spec.rpartition("=")
        if not sep or not Path(path).is_file():
            p.error(f"{spec!r}: expected LABEL=PATH to a profile JSON")
        bars[label] = per_step(json.loads(Path(path).read_text()))

    from retd3_jax.figures import pyplot

    plt = pyplot()
    fig, ax = plt.subplots(figsize=(9, 1.5 + 0.6 * len(bars)))
    for row, (label, parts) in enumerate(bars.items()):
        left = 0.0
        for (part, colour) in PARTS:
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
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=120)
    plt.close(fig)
    return bars


if __name__ == "__main__":
    main()
