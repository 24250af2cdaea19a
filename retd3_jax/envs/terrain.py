"""Ground for LaikagoWalk: flat (the paper's), a rough heightfield, low steps across the path, a slope.

A `Terrain` holds the surface as data made from the env config alone (seeded NumPy, no files, no
downloads): a grid of heights for `rough`, a list of boxes for `steps` and `slope`. Everything else
is built from that one data:

* the MJX scene: `add_to_spec` adds the geoms to the MjSpec of `models/laikago_mjcf/scene.xml` at
  `make()` time (an hfield for `rough`, boxes for `steps` and `slope`); `laikago.write_scene` saves the
  result as MJCF to look at;
* the PyBullet world (`retd3_jax.pybullet_sim`): the same heights through `p.GEOM_HEIGHTFIELD`,
  the same boxes through `p.GEOM_BOX`;
* `height(xy)`, the ground height under any point, in NumPy and under `jit`: the foot-contact
  observation and the fall rule measure from it, so both simulators keep the flat-ground rules
  relative to the local ground.

The course runs from x = -2 m to 30 m, y = -3 m to 3 m: 600 control steps at 2.4 m/s, the fastest
bound a learner found on flat ground (docs/training.md), end inside it. By default the robot starts
at the origin on flat ground at height 0 (a flat patch of `rough.flat_start` m radius; steps and
slope begin ahead of it: the feet reach 0.3 m ahead), so the `home` keyframe stands as on the
plane. Wherever the start lies over uneven ground (a smaller patch, a course that starts under the
robot, a moved terrain), the env lifts the robot until the toe over the highest ground touches it.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
from ml_collections import config_dict

KINDS = ("flat", "rough", "steps", "slope")
COURSE_X = (-2.0, 30.0)
COURSE_Y = (-3.0, 3.0)
MAX_RELIEF = 0.10  # m
MAX_STEP_HEIGHT = 0.08  # m
MAX_SLOPE = 10.0  # degrees
# How far boxes reach below the floor: a box of any height, zero included, has a positive size.
BOX_FOOTING = 0.05
SLOPE_THICKNESS = 0.5  # m, of the two slope boxes
HFIELD_BASE = 0.1  # m, MuJoCo's hfield prism depth below the lowest point
# The floor's contact parameters (scene.xml), for every terrain geom.
GROUND_FRICTION = (1.0, 0.005, 0.0001)


def default_config() -> config_dict.ConfigDict:
    return config_dict.create(
        kind="flat",  # one of KINDS
        seed=0,  # of the random heights and boxes
        # m. Each episode moves the whole terrain by a uniform offset in [-shift, shift] in x and y
        # (a randomised model field), so that a policy cannot learn one course by heart from the
        # base position in its observation. 0: the same course in every episode.
        shift=0.0,
        rough=config_dict.create(
            relief=0.05,  # m, highest minus lowest point of the course
            wavelength=0.5,  # m, typical distance between bumps (Gaussian smoothing of white noise)
            cell=0.05,  # m, grid spacing
            flat_start=0.5,  # m, radius of the flat patch the robot starts on
        ),
        steps=config_dict.create(
            count=12,
            height=(0.02, 0.05),  # m, each box's height drawn uniformly from this range
            depth=(0.2, 0.5),  # m, along the path
            gap=(0.4, 0.8),  # m, flat ground between boxes
            start=1.0,  # m along x, where the first box begins
        ),
        slope=config_dict.create(
            angle=5.0,  # degrees, positive uphill along +x, negative downhill
            start=0.75,  # m along x, where the incline begins
        ),
    )


def _range(cfg, key: str, lo: float, hi: float, name: str) -> tuple[float, float]:
    value = tuple(float(v) for v in cfg[key])
    if len(value) != 2 or not lo <= value[0] <= value[1] <= hi:
        raise ValueError(f"LaikagoWalk config '{name}.{key}' must be a range (low, high) with "
                         f"{lo} <= low <= high <= {hi}, got {cfg[key]}")
    return value


def validate(cfg: config_dict.ConfigDict, name: str = "terrain") -> None:
    """Raise ValueError naming the offending `terrain.*` key."""
    if cfg.kind not in KINDS:
        raise ValueError(f"LaikagoWalk config '{name}.kind' must be one of {list(KINDS)}, got {cfg.kind!r}")
    if not cfg.shift >= 0:
        raise ValueError(f"LaikagoWalk config '{name}.shift' must be >= 0, got {cfg.shift}")
    r = cfg.rough
    if not 0 <= r.relief <= MAX_RELIEF:
        raise ValueError(f"LaikagoWalk config '{name}.rough.relief' must be in [0, {MAX_RELIEF}] m, got {r.relief}")
    for key in ("wavelength", "cell"):
        if not r[key] > 0:
            raise ValueError(f"LaikagoWalk config '{name}.rough.{key}' must be positive, got {r[key]}")
    if r.cell > 0.1:
        raise ValueError(f"LaikagoWalk config '{name}.rough.cell' must be at most 0.1 m (toe radius 0.03 m), got {r.cell}")
    if not r.flat_start >= 0:
        raise ValueError(f"LaikagoWalk config '{name}.rough.flat_start' must be >= 0, got {r.flat_start}")
    s = cfg.steps
    if not (isinstance(s.count, int) and s.count >= 1):
        raise ValueError(f"LaikagoWalk config '{name}.steps.count' must be a positive integer, got {s.count!r}")
    _range(s, "height", 0.0, MAX_STEP_HEIGHT, f"{name}.steps")
    _range(s, "depth", 0.05, 5.0, f"{name}.steps")
    _range(s, "gap", 0.0, 5.0, f"{name}.steps")
    if not math.isfinite(s.start):
        raise ValueError(f"LaikagoWalk config '{name}.steps.start' must be a finite distance, got {s.start}")
    sl = cfg.slope
    if not abs(sl.angle) <= MAX_SLOPE:
        raise ValueError(f"LaikagoWalk config '{name}.slope.angle' must be in [-{MAX_SLOPE}, {MAX_SLOPE}] degrees, got {sl.angle}")
    if not math.isfinite(sl.start):
        raise ValueError(f"LaikagoWalk config '{name}.slope.start' must be a finite distance, got {sl.start}")


@dataclasses.dataclass(frozen=True, eq=False)
class Terrain:
    """The surface of one terrain config, as data.

    kind: one of KINDS. heights: (ny, nx) metres, row i at y = y0 + i * cell, column j at x = x0 +
    j * cell (rough only; exactly what MuJoCo's float32 hfield holds). boxes: (n, 7) centre xyz,
    half sizes xyz, pitch about +y in radians (steps and slope). floor: the scene keeps its plane.
    """

    kind: str
    floor: bool
    heights: np.ndarray | None = None
    x0: float = 0.0
    y0: float = 0.0
    cell: float = 1.0
    boxes: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 7)))
    slope_start: float = 0.0
    slope_tan: float = 0.0

    @property
    def flat(self) -> bool:
        return self.kind == "flat"

    # --- the ground height under a point ----------------------------------------------------------
    def height(self, xy, offset=None, xp=np):
        """Ground height (m) under the points `xy` (..., 2), the terrain moved by `offset` (2,).

        For `rough` the surface is MuJoCo's: each grid cell split into two triangles along its
        (x0, y0)-(x1, y1) diagonal (MJX's `_hfield_collision` prisms); outside the grid, the height of
        the nearest edge. For `steps`, the top of the box under the point, else the floor (0).
        """
        if offset is not None:
            xy = xy - offset
        x, y = xy[..., 0], xy[..., 1]
        if self.kind == "rough":
            h = xp.asarray(self.heights)
            ny, nx = self.heights.shape
            u = xp.clip((x - self.x0) / self.cell, 0.0, nx - 1.0)
            v = xp.clip((y - self.y0) / self.cell, 0.0, ny - 1.0)
            c = xp.clip(xp.floor(u), 0, nx - 2).astype(np.int32)
            r = xp.clip(xp.floor(v), 0, ny - 2).astype(np.int32)
            fu, fv = u - c, v - r
            h00, h10, h01, h11 = h[r, c], h[r, c + 1], h[r + 1, c], h[r + 1, c + 1]
            upper = h00 + fu * (h11 - h01) + fv * (h01 - h00)  # fv >= fu: triangle (00, 11, 01)
            lower = h00 + fu * (h10 - h00) + fv * (h11 - h10)  # fv < fu: triangle (00, 10, 11)
            return xp.where(fv >= fu, upper, lower)
        if self.kind == "steps":
            b = xp.asarray(self.boxes)
            inside = ((xp.abs(x[..., None] - b[:, 0]) <= b[:, 3]) & (xp.abs(y[..., None] - b[:, 1]) <= b[:, 4]))
            top = b[:, 2] + b[:, 5]
            return xp.maximum(xp.max(xp.where(inside, top, 0.0), axis=-1), 0.0)
        if self.kind == "slope":
            return xp.maximum(x - self.slope_start, 0.0) * self.slope_tan
        return xp.zeros_like(x)

    # --- the MuJoCo scene -------------------------------------------------------------------------
    def add_to_spec(self, spec: mujoco.MjSpec) -> list[str]:
        """Add this terrain's geoms to a scene spec (its floor removed where the terrain replaces
        it); returns the names of every world geom the toes can touch."""
        names = ["floor"] if self.floor else []
        if not self.floor:
            spec.delete(spec.geom("floor"))
        common = dict(contype=0, conaffinity=1, condim=3, friction=list(GROUND_FRICTION), material="grid")
        if self.kind == "rough":
            ny, nx = self.heights.shape
            lo, hi = float(self.heights.min()), float(self.heights.max())
            sx, sy = 0.5 * self.cell * (nx - 1), 0.5 * self.cell * (ny - 1)
            spec.add_hfield(name="terrain", nrow=ny, ncol=nx, size=[sx, sy, max(hi - lo, 1e-6), HFIELD_BASE],
                            userdata=self._normalised_heights()[0].reshape(-1).tolist())
            spec.worldbody.add_geom(name="terrain", type=mujoco.mjtGeom.mjGEOM_HFIELD, hfieldname="terrain",
                                    pos=[self.x0 + sx, self.y0 + sy, lo], **common)
            names.append("terrain")
        for i, box in enumerate(self.boxes):
            name = f"{self.kind}_{i}"
            pitch = float(box[6])
            spec.worldbody.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_BOX, pos=box[:3].tolist(), size=box[3:6].tolist(),
                                    quat=[math.cos(pitch / 2), 0.0, math.sin(pitch / 2), 0.0], **common)
            names.append(name)
        return names

    def _normalised_heights(self) -> tuple[np.ndarray, float, float]:
        lo, hi = float(self.heights.min()), float(self.heights.max())
        span = hi - lo
        data = ((self.heights - lo) / span if span > 0 else np.zeros_like(self.heights)).astype(np.float32)
        return data, lo, span

    def model(self) -> mujoco.MjModel:
        from retd3_jax import robot

        spec = mujoco.MjSpec.from_file(str(robot.SCENE_XML))
        self.add_to_spec(spec)
        return spec.compile()


def build(cfg: config_dict.ConfigDict | dict[str, Any]) -> Terrain:
    """The terrain of a `terrain` config group (validated by the env)."""
    cfg = cfg if isinstance(cfg, config_dict.ConfigDict) else config_dict.ConfigDict(cfg)
    rng = np.random.default_rng(int(cfg.seed))
    if cfg.kind == "rough":
        return _rough(cfg.rough, rng)
    if cfg.kind == "steps":
        return _steps(cfg.steps, rng)
    if cfg.kind == "slope":
        return _slope(cfg.slope)
    return Terrain(kind="flat", floor=True)


def _rough(cfg, rng: np.random.Generator) -> Terrain:
    cell = float(cfg.cell)
    nx = int(round((COURSE_X[1] - COURSE_X[0]) / cell)) + 1
    ny = int(round((COURSE_Y[1] - COURSE_Y[0]) / cell)) + 1
    # White noise smoothed by a Gaussian of sigma = wavelength / 4 (in the frequency domain, so the
    # course is periodic and the same for any grid size), scaled to [0, 1].
    noise = rng.standard_normal((ny, nx))
    ky = np.fft.fftfreq(ny, d=cell)[:, None]
    kx = np.fft.fftfreq(nx, d=cell)[None, :]
    sigma = float(cfg.wavelength) / 4.0
    smooth = np.real(np.fft.ifft2(np.fft.fft2(noise) * np.exp(-2.0 * (np.pi * sigma) ** 2 * (kx**2 + ky**2))))
    smooth = (smooth - smooth.min()) / max(smooth.max() - smooth.min(), 1e-12)
    x = COURSE_X[0] + cell * np.arange(nx)[None, :]
    y = COURSE_Y[0] + cell * np.arange(ny)[:, None]
    # The start patch: the level of the surface at the origin, blended into the bumps over 0.25 m.
    level = smooth[int(round(-COURSE_Y[0] / cell)), int(round(-COURSE_X[0] / cell))]
    t = np.clip((np.hypot(x, y) - float(cfg.flat_start)) / 0.25, 0.0, 1.0)
    blend = t * t * (3.0 - 2.0 * t)
    heights = float(cfg.relief) * (level + blend * (smooth - level) - level)
    terrain = Terrain(kind="rough", floor=False, heights=heights, x0=COURSE_X[0], y0=COURSE_Y[0], cell=cell)
    # Keep exactly what the float32 hfield will hold, so both simulators and `height` agree.
    data, lo, span = terrain._normalised_heights()
    return dataclasses.replace(terrain, heights=lo + data.astype(np.float64) * span)


def _steps(cfg, rng: np.random.Generator) -> Terrain:
    half_width = 0.5 * (COURSE_Y[1] - COURSE_Y[0])
    boxes, x = [], float(cfg.start)
    for _ in range(int(cfg.count)):
        depth = rng.uniform(*cfg.depth)
        height = rng.uniform(*cfg.height)
        boxes.append([x + depth / 2, 0.0, (height - BOX_FOOTING) / 2, depth / 2, half_width, (height + BOX_FOOTING) / 2, 0.0])
        x += depth + rng.uniform(*cfg.gap)
    return Terrain(kind="steps", floor=True, boxes=np.array(boxes, dtype=np.float64))


def _slope(cfg) -> Terrain:
    angle = math.radians(float(cfg.angle))
    start, t, half_width = float(cfg.start), SLOPE_THICKNESS / 2, 0.5 * (COURSE_Y[1] - COURSE_Y[0]) + 2.0
    flat_half = 0.5 * (start - (COURSE_X[0] - 10.0))
    ramp_half = 0.5 * ((COURSE_X[1] + 10.0 - start) / math.cos(angle))
    along = np.array([math.cos(angle), 0.0, math.sin(angle)])
    normal = np.array([-math.sin(angle), 0.0, math.cos(angle)])
    ramp_centre = np.array([start, 0.0, 0.0]) + ramp_half * along - t * normal
    # A box pitched by -angle about +y has its x axis along `along`.
    boxes = np.array([
        [start - flat_half, 0.0, -t, flat_half, half_width, t, 0.0],
        [*ramp_centre, ramp_half, half_width, t, -angle],
    ])
    return Terrain(kind="slope", floor=False, boxes=boxes, slope_start=start, slope_tan=math.tan(angle))
