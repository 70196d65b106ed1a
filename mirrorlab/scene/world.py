"""The world around a rig: room, calibration board, LEDs and flat targets (plain data).

World frame: ``z`` up, the floor at ``z = 0``; mm and radians inside.

Everything in the world is *self-lit* (an emitter with a black BSDF) by default:
path traced diffuse lighting needs about 1000 spp for 5 % noise on this kind of
machine, self-lit textures give clean corners at 16 spp, and noise realism
comes from the sensor model instead.  ``[render] lighting = "lit"`` makes the
same surfaces diffuse (the self-lit values become albedos) under the
:class:`AreaLight` lamps of ``lights`` (none given: :func:`default_lights`).

Board frame (OpenCV's convention): origin at inner corner ``(row 0, col 0)``,
``x`` along a row (``cols`` corners), ``y`` down the rows, the printed face
looks towards ``-z``.  Corner ``k = i * cols + j`` sits at
``(j * square_mm, i * square_mm, 0)``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import InputError
from ..frames import make_T, rotation_from_rotvec

__all__ = ["Room", "BoardSpec", "BoardPlacement", "PlacementBand", "Led", "FlatTarget", "AreaLight", "World", "board_pose_facing",
           "default_lights", "DEFAULT_LAMP_RADIANCE", "Sequence", "SequenceFrame", "SEQUENCE_VIEWS"]

#: radiance of a lamp without its own (the self-lit unit: a radiance of 1 fills ``sensor.exposure``
#: of the full well); chosen so that the default ceiling panels light the tiny test scene's board
#: with its white squares at about the brightness they have self-lit (see scenes/README.md)
DEFAULT_LAMP_RADIANCE = 18.0


@dataclass(frozen=True)
class Room:
    """Axis-aligned room ``size_mm`` (x, y, z) with its floor centre at ``centre_xy_mm``.

    Walls, floor and ceiling carry seeded multi-scale noise textures (grey
    levels in ``shade``) with features down to ``feature_mm`` so that stereo
    matching has something to match.
    """

    size_mm: tuple[float, float, float] = (4000.0, 3000.0, 2600.0)
    centre_xy_mm: tuple[float, float] = (0.0, 0.0)
    texture_seed: int = 0
    feature_mm: float = 8.0
    shade: tuple[float, float] = (0.12, 0.8)
    texels: int = 2048

    def __post_init__(self) -> None:
        if min(self.size_mm) <= 0:
            raise InputError("room size must be positive", field="size_mm")
        if not (0.0 <= self.shade[0] < self.shade[1]):
            raise InputError("shade must be [low, high] with 0 <= low < high", field="shade")

    @property
    def lo(self) -> np.ndarray:
        return np.array([self.centre_xy_mm[0] - self.size_mm[0] / 2, self.centre_xy_mm[1] - self.size_mm[1] / 2, 0.0])

    @property
    def hi(self) -> np.ndarray:
        return np.array([self.centre_xy_mm[0] + self.size_mm[0] / 2, self.centre_xy_mm[1] + self.size_mm[1] / 2, self.size_mm[2]])

    def contains(self, p: np.ndarray, margin: float = 0.0) -> np.ndarray:
        p = np.asarray(p, float)
        return np.all((p >= self.lo + margin) & (p <= self.hi - margin), axis=-1)


@dataclass(frozen=True)
class BoardSpec:
    """Checkerboard: ``cols`` x ``rows`` inner corners, squares of ``square_mm``, white margin."""

    cols: int = 8
    rows: int = 6
    square_mm: float = 25.0
    margin_mm: float = 15.0
    thickness_mm: float = 5.0
    black: float = 0.03
    white: float = 0.9

    def __post_init__(self) -> None:
        if self.cols < 2 or self.rows < 2:
            raise InputError("a board needs at least 2 x 2 inner corners", field="cols")
        if self.square_mm <= 0:
            raise InputError("must be > 0", field="square_mm")

    def corners_board(self) -> np.ndarray:
        """``(rows * cols, 3)`` inner corners in the board frame, row-major (mm)."""
        j, i = np.meshgrid(np.arange(self.cols), np.arange(self.rows))
        return np.stack([j.ravel() * self.square_mm, i.ravel() * self.square_mm, np.zeros(j.size)], axis=-1)

    def centre_board(self) -> np.ndarray:
        return np.array([(self.cols - 1) * self.square_mm / 2, (self.rows - 1) * self.square_mm / 2, 0.0])

    def outline_board(self) -> np.ndarray:
        """``(4, 3)`` outer corners of the board including the margin (mm)."""
        e = self.square_mm + self.margin_mm
        x0, x1 = -e, (self.cols - 1) * self.square_mm + e
        y0, y1 = -e, (self.rows - 1) * self.square_mm + e
        return np.array([[x0, y0, 0.0], [x1, y0, 0.0], [x1, y1, 0.0], [x0, y1, 0.0]])


def board_pose_facing(spec: BoardSpec, centre_world: np.ndarray, towards_world: np.ndarray, *,
                      yaw: float = 0.0, pitch: float = 0.0, roll: float = 0.0) -> np.ndarray:
    """``T_world_board`` with the board centre at ``centre_world`` and its face towards ``towards_world``
    (a point), then turned by ``yaw`` (about world z), ``pitch`` (about the board's x) and ``roll``
    (about its normal), radians.  Board ``y`` points down (world ``-z``) before the turns."""
    c = np.asarray(centre_world, float)
    look = np.asarray(towards_world, float) - c
    look[2] = 0.0 if np.linalg.norm(look[:2]) > 1e-9 else look[2]
    zb = -look / np.linalg.norm(look)          # board z points away from the viewer
    yb = np.array([0.0, 0.0, -1.0])
    yb = yb - np.dot(yb, zb) * zb
    yb /= np.linalg.norm(yb)
    xb = np.cross(yb, zb)
    R = np.stack([xb, yb, zb], axis=1)
    R = rotation_from_rotvec(np.array([0.0, 0.0, yaw])) @ R
    R = R @ rotation_from_rotvec(np.array([pitch, 0.0, 0.0])) @ rotation_from_rotvec(np.array([0.0, 0.0, roll]))
    t = c - R @ spec.centre_board()
    return make_T(R, t)


@dataclass(frozen=True)
class PlacementBand:
    """One part of a calibration protocol: ``share`` of the frames (relative to the other bands') drawn at
    ``distance_mm`` and ``elevation_deg``, with the turn limits given here (None: the placement's).

    ``detector_noise_px``: the corner noise per image coordinate of this band's boards on the default
    renders, for the planner (None: the scene's ``[calibration] detector_noise_px``).  It does not change
    the images, so it is not part of a dataset's configuration hash."""

    distance_mm: tuple[float, float]
    elevation_deg: tuple[float, float]
    share: float = 1.0
    yaw_deg: float | None = None
    pitch_deg: float | None = None
    roll_deg: float | None = None
    detector_noise_px: float | None = None

    def __post_init__(self) -> None:
        if not (0 < self.distance_mm[0] <= self.distance_mm[1]):
            raise InputError("need 0 < min <= max", field="distance_mm")
        if not self.elevation_deg[0] <= self.elevation_deg[1]:
            raise InputError("need min <= max", field="elevation_deg")
        if not self.share > 0:
            raise InputError(f"must be > 0, got {self.share}", field="share")
        if self.detector_noise_px is not None and not self.detector_noise_px > 0:
            raise InputError(f"must be > 0, got {self.detector_noise_px}", field="detector_noise_px")


@dataclass(frozen=True)
class BoardPlacement:
    """How ground-truth board poses are drawn (seeded) around the rig.

    Centre at a horizontal distance in ``distance_mm`` from the rig axis and
    an elevation in ``elevation_deg`` seen from ``elevation_origin_mm`` (rig
    frame), facing the axis, then turned by up to ``yaw_deg``, ``pitch_deg``
    and ``roll_deg``.  A pose is kept when at least ``min_visible_fraction``
    of the corners are visible in *every* camera with image squares of at
    least ``min_square_px`` (at full resolution); after ``max_tries`` draws
    without one, the dataset is refused with the reasons counted (40 by default: the seed rigs' datasets
    needed at most 6; a rig that cannot see a whole board should fail in seconds, not minutes).

    ``bands``: a protocol of several distance / elevation bands (e.g. near boards at 0.2-0.45 m over
    the whole stereo band beside far ones); frame ``k`` is drawn in band :meth:`band_index` ``(k)``,
    which keeps every prefix of the frames as close to the bands' shares as whole frames allow (so
    the first N frames of a longer dataset follow the protocol too).  With bands, ``distance_mm`` and
    ``elevation_deg`` of the placement itself are not used.
    """

    distance_mm: tuple[float, float] = (400.0, 1000.0)
    elevation_deg: tuple[float, float] = (-20.0, 10.0)
    elevation_origin_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    azimuth_deg: tuple[float, float] = (-180.0, 180.0)
    yaw_deg: float = 25.0
    pitch_deg: float = 25.0
    roll_deg: float = 20.0
    min_visible_fraction: float = 1.0
    min_square_px: float = 6.0
    max_tries: int = 40
    bands: tuple[PlacementBand, ...] = ()

    def __post_init__(self) -> None:
        if not (0 < self.distance_mm[0] <= self.distance_mm[1]):
            raise InputError("need 0 < min <= max", field="distance_mm")
        if not (0.0 < self.min_visible_fraction <= 1.0):
            raise InputError("must be in (0, 1]", field="min_visible_fraction")
        if self.max_tries < 1:
            raise InputError("must be >= 1", field="max_tries")

    def distance_range_mm(self) -> tuple[float, float]:
        """``(min, max)`` distance of the boards this placement draws (over its bands, if any)."""
        if not self.bands:
            return self.distance_mm
        return (min(b.distance_mm[0] for b in self.bands), max(b.distance_mm[1] for b in self.bands))

    def band_index(self, frame: int) -> int:
        """The band frame ``frame`` is drawn in (0 without bands): at each frame the band furthest below
        its share of the frames so far (ties: the first)."""
        if not self.bands:
            return 0
        w = np.array([b.share for b in self.bands], float)
        w /= w.sum()
        count = np.zeros(len(w))
        b = 0
        for k in range(int(frame) + 1):
            b = int(np.argmax(w * (k + 1) - count))
            count[b] += 1
        return b

    def for_frame(self, frame: int) -> "BoardPlacement":
        """The placement frame ``frame`` is drawn with: this one without bands, else its band's distance,
        elevation and turn limits."""
        if not self.bands:
            return self
        b = self.bands[self.band_index(frame)]
        return dataclasses.replace(self, distance_mm=b.distance_mm, elevation_deg=b.elevation_deg, bands=(),
                                   yaw_deg=self.yaw_deg if b.yaw_deg is None else b.yaw_deg,
                                   pitch_deg=self.pitch_deg if b.pitch_deg is None else b.pitch_deg,
                                   roll_deg=self.roll_deg if b.roll_deg is None else b.roll_deg)

    @staticmethod
    def rng(seed: int, frame: int) -> np.random.Generator:
        """The generator frame ``frame``'s board draws come from (``render dataset --seed``, the planner)."""
        return np.random.default_rng(np.random.SeedSequence([seed, frame, 0xB0A2D]))

    def draw(self, spec: BoardSpec, rng: np.random.Generator, T_world_rig: np.ndarray) -> np.ndarray:
        """One candidate ``T_world_board`` ``(4, 4)``."""
        az = math.radians(rng.uniform(*self.azimuth_deg))
        el = math.radians(rng.uniform(*self.elevation_deg))
        dist = rng.uniform(*self.distance_mm)
        o_rig = np.array(self.elevation_origin_mm, float)
        c_rig = o_rig + np.array([dist * math.cos(az), dist * math.sin(az), dist * math.tan(el)])
        c = T_world_rig[:3, :3] @ c_rig + T_world_rig[:3, 3]
        axis_pt = T_world_rig[:3, :3] @ np.array([0.0, 0.0, c_rig[2]]) + T_world_rig[:3, 3]
        yaw, pitch, roll = (math.radians(rng.uniform(-v, v)) for v in (self.yaw_deg, self.pitch_deg, self.roll_deg))
        return board_pose_facing(spec, c, axis_pt, yaw=yaw, pitch=pitch, roll=roll)


@dataclass(frozen=True)
class Led:
    """A small coloured emitter (sphere) at ``position_mm`` (world); ``colour`` RGB radiance."""

    name: str
    position_mm: tuple[float, float, float]
    colour: tuple[float, float, float] = (1.0, 0.1, 0.1)
    radius_mm: float = 4.0
    intensity: float = 4.0

    def __post_init__(self) -> None:
        if self.radius_mm <= 0:
            raise InputError("must be > 0", field="radius_mm")


@dataclass(frozen=True)
class FlatTarget:
    """A flat textured target (Ozawa et al.'s cardboard) facing the rig axis.

    Its centre is ``distance_mm`` from the rig axis at ``azimuth_deg`` and at
    height ``height_mm`` above the floor; ``size_mm`` (width, height).
    """

    name: str
    distance_mm: float
    azimuth_deg: float = 0.0
    height_mm: float = 1000.0
    size_mm: tuple[float, float] = (600.0, 450.0)
    texture_seed: int = 1
    feature_mm: float = 6.0
    yaw_deg: float = 0.0          # turn about the vertical through its centre (0: faces the axis)

    def __post_init__(self) -> None:
        if self.distance_mm <= 0 or min(self.size_mm) <= 0:
            raise InputError("distance and size must be > 0", field="distance_mm")

    def outline_target(self, n: int = 8) -> np.ndarray:
        """Points ``(4 n, 3)`` along the edge of the target, target frame (mm)."""
        w, h = self.size_mm
        t = np.linspace(-0.5, 0.5, n, endpoint=False)
        edges = [np.stack([t * w, np.full(n, -h / 2)], 1), np.stack([np.full(n, w / 2), t * h], 1),
                 np.stack([-t * w, np.full(n, h / 2)], 1), np.stack([np.full(n, -w / 2), -t * h], 1)]
        e = np.concatenate(edges)
        return np.concatenate([e, np.zeros((len(e), 1))], 1)

    def T_world_target(self, T_world_rig: np.ndarray) -> np.ndarray:
        """Target frame: origin at its centre, ``z`` towards the rig axis, ``y`` down."""
        az = math.radians(self.azimuth_deg)
        c_rig = np.array([self.distance_mm * math.cos(az), self.distance_mm * math.sin(az), 0.0])
        c = T_world_rig[:3, :3] @ c_rig + T_world_rig[:3, 3]
        c[2] = self.height_mm
        axis = T_world_rig[:3, 3].copy()
        axis[2] = self.height_mm
        z = axis - c
        z /= np.linalg.norm(z)
        if self.yaw_deg:
            cy, sy = math.cos(math.radians(self.yaw_deg)), math.sin(math.radians(self.yaw_deg))
            z = np.array([cy * z[0] - sy * z[1], sy * z[0] + cy * z[1], z[2]])
        y = np.array([0.0, 0.0, -1.0])
        x = np.cross(y, z)
        return make_T(np.stack([x, y, z], axis=1), c)


#: what a :class:`Sequence` renders of each view: ``led-windows``, a window around each LED's image (the rest of the
#: frame holds nothing for an LED detector); ``target-windows``, the image of the mirror and its holder once per
#: background, with a window around each target's image rendered again at the frame's own target poses
SEQUENCE_VIEWS = ("led-windows", "target-windows")


@dataclass(frozen=True)
class SequenceFrame:
    """One frame of a :class:`Sequence`: what it shows besides the world's own content.

    ``leds``: emitters (world, mm), with ``led_seeds`` the seed of each one's windows (empty: derived from the
    dataset's seed, the frame and the LED); ``targets``: flat targets of the world's ``targets`` (by name) at this
    frame's poses; ``background_targets``: the same at the poses the frame's background is rendered with (frames
    with equal backgrounds share one render of it; empty: the frame's own poses).  ``sampler_seed``: the base seed
    of the renderer's sampler for this frame (Mitsuba adds each render's seed to it; None: the dataset's seed)."""

    leds: tuple[Led, ...] = ()
    led_seeds: tuple[int, ...] = ()
    targets: tuple[FlatTarget, ...] = ()
    background_targets: tuple[FlatTarget, ...] = ()
    sampler_seed: int | None = None

    def __post_init__(self) -> None:
        if self.led_seeds and len(self.led_seeds) != len(self.leds):
            raise InputError(f"{len(self.led_seeds)} seeds for {len(self.leds)} LEDs", field="led_seeds")
        names = [x.name for x in self.leds]
        if len(set(names)) != len(names):
            raise InputError("two LEDs of one frame share a name", field="leds")


@dataclass(frozen=True)
class Sequence:
    """An experiment's frames as world content: frame ``k`` of a dataset shows ``frames[k]`` (instead of a drawn
    board), and each view of it is rendered as ``views`` says (:data:`SEQUENCE_VIEWS`) by ``cameras`` (empty: every
    camera): LED windows of ``window_px`` around each LED's image through the mirror's ``region`` (``stereo`` or
    ``rim``), at ``spp`` samples per pixel (0: the scene's window spp).  ``experiment`` names what made it and
    ``parameters`` its parameters (recorded, so the dataset says what it is)."""

    frames: tuple[SequenceFrame, ...]
    views: str = "led-windows"
    cameras: tuple[str, ...] = ()
    window_px: int = 64
    region: str = "stereo"
    spp: int = 0
    experiment: str = ""
    parameters: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.frames:
            raise InputError("a sequence needs at least one frame", field="frames")
        if self.views not in SEQUENCE_VIEWS:
            raise InputError(f"must be one of {', '.join(SEQUENCE_VIEWS)}, got {self.views!r}", field="views")
        if self.region not in ("stereo", "rim"):
            raise InputError(f"must be stereo or rim, got {self.region!r}", field="region")
        if self.window_px < 8:
            raise InputError(f"must be >= 8, got {self.window_px}", field="window_px")
        if self.spp < 0:
            raise InputError(f"must be >= 0, got {self.spp}", field="spp")


@dataclass(frozen=True)
class AreaLight:
    """A rectangular lamp of the lit world (``[render] lighting = "lit"``): centre ``position_mm``
    (world), ``size_mm`` (along world x and y before it is turned), emitting ``radiance`` (RGB, the
    unit of the self-lit radiances) from its face along ``normal`` (default down); its back is black.
    Not rendered in the self-lit world."""

    name: str
    position_mm: tuple[float, float, float]
    size_mm: tuple[float, float] = (600.0, 600.0)
    radiance: tuple[float, float, float] = (DEFAULT_LAMP_RADIANCE,) * 3
    normal: tuple[float, float, float] = (0.0, 0.0, -1.0)

    def __post_init__(self) -> None:
        if min(self.size_mm) <= 0:
            raise InputError("must be > 0", field="size_mm")
        if min(self.radiance) < 0:
            raise InputError("must be >= 0", field="radiance")
        if float(np.linalg.norm(self.normal)) < 1e-9:
            raise InputError("must not be zero", field="normal")

    def to_world(self) -> np.ndarray:
        """``to_world`` of Mitsuba's ``rectangle`` ([-1, 1]^2, emitting along its +z) for this lamp."""
        n = np.asarray(self.normal, float)
        n = n / np.linalg.norm(n)
        ref = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        u = ref - np.dot(ref, n) * n
        u /= np.linalg.norm(u)
        v = np.cross(n, u)
        T = np.eye(4)
        T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = u * self.size_mm[0] / 2, v * self.size_mm[1] / 2, n, self.position_mm
        return T


def default_lights(room: Room) -> tuple[AreaLight, ...]:
    """The lamps of a lit world without ``[[world.lights]]``: four ceiling panels, each a fifth of
    the room's width and depth, on a 2 x 2 grid at the quarter points, 20 mm below the ceiling."""
    lo, hi = room.lo, room.hi
    sx, sy = (hi[0] - lo[0]) / 5.0, (hi[1] - lo[1]) / 5.0
    out = []
    for i, fx in enumerate((0.25, 0.75)):
        for j, fy in enumerate((0.25, 0.75)):
            p = (float(lo[0] + fx * (hi[0] - lo[0])), float(lo[1] + fy * (hi[1] - lo[1])), float(hi[2] - 20.0))
            out.append(AreaLight(f"ceiling_{i}{j}", p, (sx, sy)))
    return tuple(out)


@dataclass(frozen=True)
class World:
    """Room, calibration board (``boards = false``: none, e.g. for depth-only datasets), LEDs, targets.

    ``placements``: named board placements (protocols) a render may select instead of ``placement``
    (``render dataset --placement NAME``); ``placement_name`` says which one ``placement`` is (empty:
    the file's own ``[world.placement]``).  In a scene file ``[world] placement = "NAME"`` selects a
    named one as the default.  ``reference_placement``: the named placement of the paper the scene
    reproduces (empty: none); the reports that compare with the paper render with it
    (:meth:`~mirrorlab.scene.scene.Scene.with_reference_placement`).
    Lamps of the lit world: ``lights`` (none given: :func:`default_lights`)."""

    room: Room = field(default_factory=Room)
    board: BoardSpec = field(default_factory=BoardSpec)
    placement: BoardPlacement = field(default_factory=BoardPlacement)
    leds: tuple[Led, ...] = ()
    targets: tuple[FlatTarget, ...] = ()
    boards: bool = True
    placements: dict[str, BoardPlacement] = field(default_factory=dict)
    placement_name: str = ""
    reference_placement: str = ""
    sequence: Sequence | None = None

    def __post_init__(self) -> None:
        if self.sequence is not None:
            known = {t.name: t for t in self.targets}
            for k, fr in enumerate(self.sequence.frames):
                for t in fr.targets + fr.background_targets:
                    if t.name not in known:
                        raise InputError(f"frame {k} places target {t.name!r}, which [[world.targets]] does not have",
                                         field=f"world.sequence.frames[{k}].targets")
                    if (t.size_mm, t.texture_seed, t.feature_mm) != (known[t.name].size_mm, known[t.name].texture_seed,
                                                                      known[t.name].feature_mm):
                        raise InputError(f"frame {k}: target {t.name!r} differs from the world's in size or texture "
                                         "(a frame moves a target, it does not make another)",
                                         field=f"world.sequence.frames[{k}].targets")
        if self.reference_placement and self.reference_placement not in self.placements:
            known = ", ".join(sorted(self.placements)) or "none"
            raise InputError(f"names placement {self.reference_placement!r}, which [world.placements] does not have "
                             f"(it has: {known})", field="world.reference_placement")

    def with_placement(self, name: str) -> "World":
        """This world with its board placement replaced by the named one of :attr:`placements`."""
        if name not in self.placements:
            known = ", ".join(sorted(self.placements)) or "none"
            raise InputError(f"no placement {name!r} (this scene's named placements: {known})", field="world.placements")
        return dataclasses.replace(self, placement=self.placements[name], placement_name=name)
    lights: tuple[AreaLight, ...] = ()

    def lamps(self) -> tuple[AreaLight, ...]:
        """The lamps a lit render uses: ``lights``, or :func:`default_lights` when there are none."""
        return self.lights or default_lights(self.room)
