"""Session 41 probe, second part: the in-loop update with group targets (the committed code,
`current`) against the same code with each target computed on its own (`unbatched_targets`, as
many kernels as before group targets), and Brax SAC's update, at batch 256 (or $BATCH); call2/probe41.py's
timing loop and kernel table.

    python3 docs/data/gpu_2026-12-23_s41/probe41b.py OUT.json current unbatched_targets brax_sac
"""
import importlib.util
import os
import pathlib

import jax

from retd3_jax.agents import off_policy

spec = importlib.util.spec_from_file_location("probe41", pathlib.Path(__file__).parent / "call2" / "probe41.py")
probe41 = importlib.util.module_from_spec(spec)
spec.loader.exec_module(probe41)
probe41.BATCH = int(os.environ.get("BATCH", 256))  # read by probe41.main when it runs
GROUP_TARGETS = off_policy.group_targets


def unbatched_targets(state, batches, target_draws):
    one = lambda i: jax.tree.map(lambda x: x[i:i + 1], (batches, target_draws))  # noqa: E731
    return jax.numpy.concatenate([GROUP_TARGETS(state, *one(i)) for i in range(batches.reward.shape[0])])


if __name__ == "__main__":
    import sys
    targets = {"current": GROUP_TARGETS, "unbatched_targets": unbatched_targets}
    names = sys.argv[2:]
    out_path = pathlib.Path(sys.argv[1])
    for i, name in enumerate(names):  # one main() per variant so that each patch holds while it is traced
        print(f"== variant {name}", flush=True)
        off_policy.group_targets = targets.get(name, GROUP_TARGETS)
        sys.argv = [sys.argv[0], str(out_path.with_suffix(f".{name}.json" if names.count(name) == 1 else f".{name}.{i}.json")), "brax_sac" if name == "brax_sac" else "current"]
        probe41.main()
