"""Offscreen pictures of a policy walking: PNG filmstrips and a video of one rollout.

    python -m retd3_jax.render RUN_DIR/policy.npz --out gait/          # filmstrip + video

A policy file (`retd3_jax.policy_file`) is rolled out deterministically in the MJX `LaikagoWalk` env
it was trained on (rebuilt from the file's spec), on the CPU, exactly as the evaluation does
(`retd3_jax.evaluation.make_evaluate`: the state freezes once the robot falls). `retd3_jax.evaluation.episode_key`
gives the key of a run's evaluation episodes, so the pictures show the very episode that `final_eval.npz`
(or a snapshot's `eval_return`) measured. Frames are rendered from the rollout's `qpos` with
MuJoCo's OpenGL renderer and a camera that follows the robot's base.

The GL context is made here rather than by `mujoco.Renderer`, because `mujoco` picks its backend
from MUJOCO_GL when it is first imported (by `retd3_jax` itself), and its default, GLFW, needs a
display. Backends are tried in the order MUJOCO_GL, then EGL, OSMesa, GLFW; `gl_unavailable()` says
why none works.

A video is an mp4 when an `ffmpeg` executable is on PATH, else an animated GIF (PIL).
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from retd3_jax import policy_file, robot

DEFAULT_SIZE = (320, 240)  # width, height of one frame
BACKENDS = ("egl", "osmesa", "glfw")


# ------------------------------------------------------------------------------------------------
# Rollout
# ------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Rollout:
    """One deterministic episode: qpos[0] is the reset state, qpos[t + 1] the state after step t."""

    qpos: np.ndarray  # (T + 1, nq)
    alive: np.ndarray  # (T,) 1 while the episode was running when step t was taken
    rewards: np.ndarray  # (T,) 0 after the episode ended
    dt: float  # control step, s

    @property
    def length(self) -> int:
        return int(self.alive.sum())

    @property
    def episode_return(self) -> float:
        return float(self.rewards.sum())


@functools.lru_cache(maxsize=8)
def _rollout_fn(env_config_json: str, steps: int):
    """A jitted (layers, key) -> (qpos0, qpos, alive, rewards) for one env config and length, so
    every policy of the same architecture shares one compilation."""
    import jax
    import jax.numpy as jnp

    from retd3_jax import envs

    env = envs.make("LaikagoWalk", **json.loads(env_config_json))

    def actor(layers, obs):
        x = obs
        for i, (kernel, bias) in enumerate(layers):
            x = x @ kernel + bias
            x = jax.nn.relu(x) if i < len(layers) - 1 else jnp.tanh(x)
        return x

    def episode(layers, key):
        def step(carry, _):
            state, running = carry
            stepped = env.step(state, actor(layers, state.obs))
            state = jax.tree.map(lambda new, old: jnp.where(running, new, old), stepped, state)
            trace = (state.pipeline_state.qpos, running, jnp.where(running, state.reward, 0.0))
            return (state, running * (1.0 - state.done)), trace

        state = env.reset(key)
        _, (qpos, alive, rewards) = jax.lax.scan(step, (state, jnp.ones((), jnp.float32)), None, length=steps)
        return state.pipeline_state.qpos, qpos, alive, rewards

    return jax.jit(episode), float(env.dt)


def rollout(policy: policy_file.NumpyPolicy | str | Path, key=None, steps: int | None = None) -> Rollout:
    """Roll `policy` out on the CPU in the env its spec describes; `steps` defaults to the episode
    length, `key` to PRNGKey(0) (pass `evaluation.episode_key(...)` for a run's evaluation episode)."""
    import jax

    if not isinstance(policy, policy_file.NumpyPolicy):
        policy = policy_file.load(policy)
    env_config = policy.spec["env_config"]
    steps = int(steps or policy.spec["episode_length"])
    try:
        cpu = jax.devices("cpu")[0]
    except RuntimeError:  # JAX_PLATFORMS without cpu: the default device then
        cpu = jax.devices()[0]
    with jax.default_device(cpu):
        fn, dt = _rollout_fn(json.dumps(env_config, sort_keys=True), steps)
        key = jax.random.PRNGKey(0) if key is None else jax.device_put(key, cpu)
        layers = [(np.asarray(k, np.float32), np.asarray(b, np.float32)) for k, b in policy.layers]
        qpos0, qpos, alive, rewards = jax.device_get(fn(layers, key))
    return Rollout(np.concatenate([qpos0[None], qpos]).astype(np.float64), np.asarray(alive), np.asarray(rewards), dt)


# ------------------------------------------------------------------------------------------------
# Rendering
# ------------------------------------------------------------------------------------------------


def _backend_order() -> list[str]:
    wanted = os.environ.get("MUJOCO_GL", "").lower().strip()
    order = [wanted] if wanted in BACKENDS else []
    return order + [b for b in BACKENDS if b not in order]


def _make_gl_context(width: int, height: int):
    """(context, backend) of the first backend that works; RuntimeError listing every failure."""
    errors = []
    for backend in _backend_order():
        try:
            if backend == "egl":
                from mujoco.egl import GLContext
            elif backend == "osmesa":
                from mujoco.osmesa import GLContext
            else:
                if sys.platform.startswith("linux") and not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
                    raise RuntimeError("no DISPLAY")
                from mujoco.glfw import GLContext
            ctx = GLContext(width, height)
            ctx.make_current()
            return ctx, backend
        except Exception as e:  # each backend fails in its own way (ImportError, OSError, GL errors)
            errors.append(f"{backend}: {type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}")
    raise RuntimeError("no OpenGL backend for offscreen rendering (" + "; ".join(errors) + ")")


@functools.lru_cache(maxsize=1)
def gl_unavailable() -> str | None:
    """None when an offscreen GL context can be made here, else the reason."""
    try:
        ctx, _ = _make_gl_context(16, 16)
        ctx.free()
        return None
    except RuntimeError as e:
        return str(e)


class OffscreenRenderer:
    """Renders the Laikago scene at given qpos, from a camera that follows the base."""

    def __init__(self, width: int = DEFAULT_SIZE[0], height: int = DEFAULT_SIZE[1], distance: float = 1.4,
                 azimuth: float = 120.0, elevation: float = -22.0):
        import mujoco

        self._mj = mujoco
        self.model = mujoco.MjModel.from_xml_path(str(robot.SCENE_XML))
        self.model.vis.global_.offwidth = max(int(self.model.vis.global_.offwidth), width)
        self.model.vis.global_.offheight = max(int(self.model.vis.global_.offheight), height)
        self.data = mujoco.MjData(self.model)
        self.width, self.height = width, height
        self._ctx, self.backend = _make_gl_context(width, height)
        self._scene = mujoco.MjvScene(self.model, maxgeom=2000)
        self._con = mujoco.MjrContext(self.model, mujoco.mjtFontScale.mjFONTSCALE_100)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._con)
        self._opt = mujoco.MjvOption()
        self._cam = mujoco.MjvCamera()
        self._cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        self._cam.distance, self._cam.azimuth, self._cam.elevation = distance, azimuth, elevation
        self._base = self.model.body(robot.BASE_LINK).id
        self._viewport = mujoco.MjrRect(0, 0, width, height)

    def render(self, qpos: np.ndarray) -> np.ndarray:
        """(height, width, 3) uint8 image of the robot at `qpos`."""
        mj = self._mj
        self._ctx.make_current()
        self.data.qpos[:] = qpos
        self.data.qvel[:] = 0.0
        mj.mj_forward(self.model, self.data)
        base = self.data.xpos[self._base]
        self._cam.lookat[:] = (base[0], base[1], max(base[2] - 0.15, 0.2))
        mj.mjv_updateScene(self.model, self.data, self._opt, None, self._cam, mj.mjtCatBit.mjCAT_ALL, self._scene)
        mj.mjr_render(self._viewport, self._scene, self._con)
        rgb = np.empty((self.height, self.width, 3), np.uint8)
        mj.mjr_readPixels(rgb, None, self._viewport, self._con)
        return np.flipud(rgb).copy()  # OpenGL's first row is the bottom

    def frames(self, qpos: np.ndarray) -> list[np.ndarray]:
        return [self.render(q) for q in qpos]

    def close(self) -> None:
        if self._ctx is not None:
            self._con.free()
            self._ctx.free()
            self._ctx = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# ------------------------------------------------------------------------------------------------
# Files
# ------------------------------------------------------------------------------------------------


def filmstrip(frames: Sequence[np.ndarray], path: str | Path, labels: Sequence[str] = (), title: str = "") -> Path:
    """Frames side by side in one PNG, each with its label underneath and `title` above."""
    from PIL import Image, ImageDraw

    path = Path(path)
    h, w = frames[0].shape[:2]
    top, bottom = (18 if title else 0), (16 if labels else 0)
    sheet = Image.new("RGB", (w * len(frames), h + top + bottom), "white")
    draw = ImageDraw.Draw(sheet)
    if title:
        draw.text((4, 3), title, fill="black")
    for i, frame in enumerate(frames):
        sheet.paste(Image.fromarray(frame), (i * w, top))
        if i < len(labels):
            draw.text((i * w + 4, top + h + 2), labels[i], fill="black")
    path.parent.mkdir(parents=True, exist_ok=True)
    sheet.save(path)
    return path


def write_video(frames: Sequence[np.ndarray], path_stem: str | Path, fps: float) -> Path:
    """`<stem>.mp4` through ffmpeg when it is installed, else `<stem>.gif`; returns the path written."""
    stem = Path(path_stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    ffmpeg = shutil.which("ffmpeg")
    if ffmpeg:
        path = stem.with_suffix(".mp4")
        h, w = frames[0].shape[:2]
        cmd = [ffmpeg, "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{w}x{h}",
               "-r", f"{fps:g}", "-i", "-", "-an", "-vcodec", "libx264", "-pix_fmt", "yuv420p",
               "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2", str(path)]
        proc = subprocess.run(cmd, input=b"".join(np.ascontiguousarray(f).tobytes() for f in frames),
                              capture_output=True)
        if proc.returncode == 0:
            return path
        print(f"ffmpeg failed ({proc.stderr.decode(errors='replace').strip()[:200]}); writing a GIF instead",
              file=sys.stderr)
    from PIL import Image

    path = stem.with_suffix(".gif")
    images = [Image.fromarray(f) for f in frames]
    images[0].save(path, save_all=True, append_images=images[1:], duration=max(20, round(1000 / fps)), loop=0)
    return path


def strip_indices(ro: Rollout, n_frames: int, seconds: float) -> list[int]:
    """`n_frames` qpos indices evenly spaced over the first `seconds` of the rollout (and no later
    than the step the episode ended at)."""
    last = min(len(ro.qpos) - 1, max(1, round(seconds / ro.dt)), max(ro.length, 1))
    return sorted(set(np.linspace(0, last, n_frames).round().astype(int).tolist()))


def render_filmstrip(policy_path: str | Path, path: str | Path, key=None, n_frames: int = 8, seconds: float = 1.0,
                     renderer: OffscreenRenderer | None = None, title: str | None = None) -> dict[str, Any]:
    """Filmstrip PNG of `policy_path`'s rollout; returns what was drawn (indices, times, return)."""
    policy = policy_file.load(policy_path)
    ro = rollout(policy, key)
    idx = strip_indices(ro, n_frames, seconds)
    own = renderer is None
    renderer = renderer or OffscreenRenderer()
    try:
        frames = renderer.frames(ro.qpos[idx])
    finally:
        if own:
            renderer.close()
    if title is None:
        title = f"{policy.spec.get('algo', '')} at {policy.spec.get('env_steps', '?'):,} env steps".strip()
    title = f"{title}: return {ro.episode_return:.1f}, {ro.length} steps"
    filmstrip(frames, path, [f"t={i * ro.dt:.2f}s" for i in idx], title)
    return {"path": str(path), "indices": idx, "times_s": [i * ro.dt for i in idx],
            "episode_return": ro.episode_return, "episode_length": ro.length}


def render_video(policy_path: str | Path, path_stem: str | Path, key=None, every: int = 2,
                 renderer: OffscreenRenderer | None = None) -> dict[str, Any]:
    """Video of the whole rollout (every `every`-th control step, in real time)."""
    ro = rollout(policy_file.load(policy_path), key)
    end = max(ro.length, 1) + 1  # the frozen frames after a fall add nothing
    own = renderer is None
    renderer = renderer or OffscreenRenderer()
    try:
        frames = renderer.frames(ro.qpos[:end:every])
    finally:
        if own:
            renderer.close()
    path = write_video(frames, path_stem, fps=1.0 / (ro.dt * every))
    return {"path": str(path), "frames": len(frames), "episode_return": ro.episode_return,
            "episode_length": ro.length}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("policy", type=Path, help="policy file or run directory (its policy.npz)")
    p.add_argument("--out", type=Path, default=Path("."), help="output folder (default .)")
    p.add_argument("--frames", type=int, default=8, help="frames in the filmstrip (default 8)")
    p.add_argument("--seconds", type=float, default=1.0, help="simulated time the filmstrip spans (default 1 s)")
    p.add_argument("--seed", type=int, default=0, help="reset key PRNGKey(SEED) (default 0)")
    args = p.parse_args(argv)
    reason = gl_unavailable()
    if reason:
        print(f"render: error: {reason}", file=sys.stderr)
        return 2
    import jax

    path = policy_file.resolve(args.policy)
    key = jax.random.PRNGKey(args.seed)
    with OffscreenRenderer() as r:
        strip = render_filmstrip(path, args.out / f"{path.stem}_filmstrip.png", key, args.frames, args.seconds, r)
        video = render_video(path, args.out / f"{path.stem}_rollout", key, renderer=r)
    print(f"{strip['path']}\n{video['path']}  (return {video['episode_return']:.1f}, {video['episode_length']} steps)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
