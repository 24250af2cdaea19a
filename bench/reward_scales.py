"""Per-term reward sizes of three reference behaviours, literal SI units versus our scales.

    python -m bench.reward_scales [--json OUT.json]

Behaviours, one 600-step episode each from the `home` pose (no joint noise):
  gait   - zero action: the trajectory generator's own trot;
  stand  - the generator switched off (amplitudes 0): PD holds the standing pose;
  fall   - every residual at -1: the robot collapses and the episode terminates.
Prints, per behaviour, the mean per-step value of each weighted term and the episode return, both
with the paper's literal units (all scales 1: metres, joules) and with the config's scales.
"""

from __future__ import annotations

import argparse
import json

import jax
import jax.numpy as jnp
import numpy as np

from retd3_jax import envs, robot

TERMS = ("reward_velocity", "reward_orientation", "reward_energy")


def episode(env, action_value: float) -> dict[str, float]:
    wrapped = envs.wrap_for_training(env, robot.EPISODE_STEPS)

    @jax.jit
    def run(key):
        state = wrapped.reset(key[None])

        def body(state, _):
            state = wrapped.step(state, jnp.full((1, 12), action_value))
            return state, (state.reward[0], state.done[0], {k: state.metrics[k][0] for k in (*TERMS, "forward_distance", "energy")})

        return jax.lax.scan(body, state, None, length=robot.EPISODE_STEPS)[1]

    reward, done, metrics = jax.tree.map(np.asarray, run(jax.random.PRNGKey(0)))
    end = int(np.flatnonzero(done)[0]) + 1
    out = {"steps": end, "return": float(reward[:end].sum())}
    out.update({k: float(metrics[k][:end].mean()) for k in TERMS})
    out["forward_distance_m"] = float(metrics["forward_distance"][end - 1])
    out["energy_J_per_step"] = float(metrics["energy"][:end].mean())
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", default=None, help="write the table as JSON here")
    args = parser.parse_args()
    # The unit scales are the question here, so both rows take the paper's r_v (no cap, no drift term).
    papers_rv = {"velocity_cap": 0.0, "drift_penalty": 0.0}
    literal = {"velocity_scale": 1.0, "orientation_scale": 1.0, "energy_scale": 1.0, **papers_rv}
    off = {"swing_amplitude": 0.0, "knee_lift": 0.0}
    results = {}
    for units, reward in (("literal SI", literal), ("scaled (default)", papers_rv)):
        for name, gen, action in (("gait", {}, 0.0), ("stand", off, 0.0), ("fall", {}, -1.0)):
            env = envs.make("LaikagoWalk", init_joint_noise=0.0, action_scale=0.25, reward=reward,
                            generator={"frequency": 2.0, **gen})
            results[f"{units} / {name}"] = episode(env, action)
    header = f"{'units / behaviour':28s} {'steps':>5s} {'0.3*r_v':>9s} {'0.5*r_o':>9s} {'0.2*r_e':>9s} {'return':>9s} {'dist m':>7s} {'E J/step':>8s}"
    print(header)
    for key, r in results.items():
        print(f"{key:28s} {r['steps']:5d} {r['reward_velocity']:9.4f} {r['reward_orientation']:9.4f} "
              f"{r['reward_energy']:9.4f} {r['return']:9.1f} {r['forward_distance_m']:7.2f} {r['energy_J_per_step']:8.3f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"device": str(jax.devices()[0]), "results": results}, f, indent=2)


if __name__ == "__main__":
    main()
