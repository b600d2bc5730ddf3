"""Renders the downward camera's frames of the simulated world with OpenCV.

What the camera sees (frames as in ``perception/geometry.py``; I is ENU):

- the ground z = 0: a procedural grass field with an asphalt road and painted lines, generated
  from the seed at start-up and tiled every ``TEXTURE_SIZE_PX * TEXTURE_M_PER_PX`` metres, and
  a plain sky (``SKY_BGR``) above the horizon should the camera ever see it;
- the target: a dark grey chassis (its box's footprint plus ``CHASSIS_MARGIN_M``) from the
  ground to half the box height, carrying the box (``box_size_m``, top at ``box_height_m`` = h)
  whose top is ``target_colour_bgr`` and whose sides are darker shades of it;
- the cable: a ``CABLE_THICKNESS_PX`` dark line (``CABLE_COLOUR_BGR``) from the vehicle's centre
  of mass to its lower end;
- the load: a filled disc of its projected radius in ``load_colour_bgr``.

The scene is drawn in painter's order (far to near) on an ideal pinhole canvas, slightly larger
than the image when the lens has barrel distortion, and then warped once through the camera's
distortion (``cv2.remap`` with maps built at start-up), so every line, polygon and the ground
texture are distorted exactly as ``CameraModel.project`` predicts. Then the sensor: motion blur
along the image motion during ``exposure_s``, a slowly drifting exposure gain and Gaussian noise.
Everything is seeded: the same seed and the same sequence of scenes give the same frames.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from enum import IntEnum
from typing import cast

import cv2
import numpy as np
from numpy.typing import NDArray

from uavdrop.config import SimCameraConfig
from uavdrop.perception.geometry import CameraModel

Vec = NDArray[np.float64]
Image = NDArray[np.uint8]
BGR = tuple[int, int, int]

TEXTURE_SIZE_PX = 2048
"""side of the square, seamlessly tiling ground texture [px]"""
TEXTURE_M_PER_PX = 0.02
"""ground size of one texel [m]"""
CHASSIS_MARGIN_M = (0.2, 0.15)
"""how much the UGV's chassis is longer and wider than its box [m]"""
CHASSIS_COLOUR_BGR: BGR = (62, 60, 58)
CABLE_COLOUR_BGR: BGR = (25, 25, 25)
SKY_BGR: BGR = (235, 210, 190)
CABLE_THICKNESS_PX = 2
BLUR_MIN_PX = 1.0
"""image motion during the exposure below which the frame is not blurred [px]"""
BLUR_MAX_PX = 8.0
"""motion blur is capped at this length [px]: the kernel costs its area on every pixel"""

_NEAR_M = 0.05  # nearest depth drawn; geometry closer to the camera plane is clipped
_SUBPIXEL_BITS = 4
_SUB = float(1 << _SUBPIXEL_BITS)
_NOISE_BANK = 4
_NOISE_PAD = 32
# canvas pixel -> pixel of the half-resolution canvas (pixel centres at integers in both)
_HALF = np.array([[0.5, 0.0, -0.25], [0.0, 0.5, -0.25], [0.0, 0.0, 1.0]])
_SUN_I = np.array([0.5, -0.3, 0.0]) / math.hypot(0.5, 0.3)  # horizontal direction towards the sun


class Segment(IntEnum):
    """Class ids of the segmentation label image."""

    GROUND = 0
    TARGET = 1
    CABLE = 2
    LOAD = 3


def _zeros3() -> Vec:
    return np.zeros(3)


@dataclass(frozen=True)
class SceneSnapshot:
    """The truth the camera photographs at one instant."""

    t: float
    """time of this state of the world [s, loop clock]"""
    p_I: Vec
    """vehicle's centre of mass, the cable's upper end, in I [m]"""
    R_I_B: Vec
    """vehicle attitude, body to I"""
    target_xy_I: Vec
    """target box centre, east and north [m]"""
    target_heading: float
    """direction of the box's length, ENU yaw (0 = east) [rad]"""
    box_size_m: tuple[float, float]
    """box length (along the heading) and width [m]"""
    box_height_m: float
    """height h of the box top above the ground [m]"""
    target_colour_bgr: BGR
    """colour of the box top (blue, green, red) [0-255]"""
    p_L_I: Vec | None = None
    """load centre in I [m]; None when there is no load to draw"""
    cable_end_I: Vec | None = None
    """the cable's lower end in I [m] (the load's position while it hangs); None: no cable"""
    v_I: Vec = field(default_factory=_zeros3)
    """vehicle velocity in I, for motion blur [m/s]"""
    omega_B: Vec = field(default_factory=_zeros3)
    """vehicle body rates in B, for motion blur [rad/s]"""


@dataclass(frozen=True)
class RenderLabels:
    """Ground truth of a rendered frame, for scoring detectors and training them."""

    load_px: tuple[float, float] | None
    """distorted pixel of the load centre, None when it is behind the camera or absent"""
    load_radius_px: float
    """projected load radius [px]; 0 when absent"""
    target_centre_px: tuple[float, float] | None
    """distorted pixel of the box-top centre (x_T, y_T, h); None when behind the camera"""
    box_rect: tuple[int, int, int, int] | None
    """(x, y, w, h) of the box's bounding rectangle clipped to the image, None when not in view"""
    segmentation: Image
    """(H, W) uint8 class ids (:class:`Segment`) after occlusion, no blur or noise"""

    @property
    def cable_mask(self) -> NDArray[np.bool_]:
        """(H, W) pixels where the cable is the visible surface."""
        mask: NDArray[np.bool_] = self.segmentation == Segment.CABLE
        return mask


@dataclass(frozen=True)
class RenderedFrame:
    """A rendered image and, when asked for, its labels."""

    image: Image
    """(H, W, 3) uint8 BGR"""
    labels: RenderLabels | None


@dataclass(frozen=True)
class _Poly:
    pts: Vec  # (k, 2) canvas pixels
    colour: BGR
    segment: Segment


@dataclass(frozen=True)
class _Disc:
    centre: Vec
    radius: float
    colour: BGR
    segment: Segment


@dataclass(frozen=True)
class _Line:
    a: Vec
    b: Vec
    colour: BGR
    segment: Segment


_Primitive = _Poly | _Disc | _Line


class Renderer:
    """Renders :class:`SceneSnapshot` objects as the camera ``camera`` would photograph them."""

    def __init__(self, camera: CameraModel, cfg: SimCameraConfig, *, seed: int) -> None:
        self.camera = camera
        self.cfg = cfg
        self.width = camera.width_px
        self.height = camera.height_px
        self._texture = ground_texture(seed)
        self._rng = np.random.default_rng(seed)
        self._gain_phases = self._rng.uniform(0.0, 2.0 * math.pi, size=2)
        self._setup_canvas()
        self._noise = self._noise_bank() if cfg.noise_std_dn > 0 else None
        self._fmean = 0.5 * float(camera.K[0, 0] + camera.K[1, 1])

    # --- set-up ----------------------------------------------------------------------------

    def _setup_canvas(self) -> None:
        """The ideal pinhole canvas that covers the distorted image, and the maps between them."""
        K = self.camera.K
        fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
        self._distorted = bool(np.any(self.camera.distortion != 0.0))
        if not self._distorted:
            self._K_canvas = K.copy()
            self._canvas_size = (self.width, self.height)
            self._map: NDArray[np.int16] | None = None
            return
        us, vs = np.meshgrid(np.arange(self.width), np.arange(self.height))
        grid = np.stack([us.ravel(), vs.ravel()], axis=1).astype(np.float64)
        xy = self.camera.normalized_from_pixels(grid)
        u_ideal, v_ideal = fx * xy[:, 0] + cx, fy * xy[:, 1] + cy
        ox = math.ceil(max(0.0, -float(u_ideal.min()))) + 2
        oy = math.ceil(max(0.0, -float(v_ideal.min()))) + 2
        w = 2 * math.ceil((math.ceil(float(u_ideal.max())) + ox + 3) / 2)  # even: see _ground
        h = 2 * math.ceil((math.ceil(float(v_ideal.max())) + oy + 3) / 2)
        if w > 3 * self.width or h > 3 * self.height:
            raise ValueError(
                "[camera] distortion: the lens model maps the image onto an implausibly large "
                f"field ({w}x{h} px ideal canvas); check the distortion coefficients"
            )
        self._K_canvas = np.array([[fx, 0.0, cx + ox], [0.0, fy, cy + oy], [0.0, 0.0, 1.0]])
        self._canvas_size = (w, h)
        map_x = (u_ideal + ox).reshape(self.height, self.width).astype(np.float32)
        map_y = (v_ideal + oy).reshape(self.height, self.width).astype(np.float32)
        # Nearest-neighbour maps: half the cost of bilinear, and the canvas is already smooth
        # at the pixel scale (anti-aliased drawing, a texture no finer than the pixels).
        self._map = cv2.convertMaps(map_x, map_y, cv2.CV_16SC2, nninterpolation=True)[0]

    def _noise_bank(self) -> Image:
        shape = (_NOISE_BANK, self.height + _NOISE_PAD, self.width + _NOISE_PAD, 3)
        noise = 128.0 + self._rng.normal(0.0, self.cfg.noise_std_dn, size=shape)
        bank: Image = np.clip(np.rint(noise), 0, 255).astype(np.uint8)
        return bank

    # --- per frame -------------------------------------------------------------------------

    def render(self, scene: SceneSnapshot, *, labels: bool = False) -> RenderedFrame:
        """The camera's image of ``scene`` (and its truth labels when ``labels``)."""
        c_I, R_I_C = self.camera.camera_pose_I(scene.p_I, scene.R_I_B)
        canvas = self._ground(c_I, R_I_C)
        prims = self._primitives(scene, c_I, R_I_C)
        _paint(canvas, prims, label=False)
        image = self._distort(canvas)
        image = self._motion_blur(image, scene, c_I, R_I_C)
        image = self._sensor(image, scene.t)
        return RenderedFrame(image=image, labels=self._labels(scene, prims) if labels else None)

    def _distort(self, canvas: Image) -> Image:
        """The camera's distorted image of the ideal pinhole canvas."""
        if self._map is None:
            return canvas
        out = cast(Image, cv2.remap(canvas, self._map, None, cv2.INTER_NEAREST))
        return out

    def gain(self, t: float) -> float:
        """Exposure gain at time ``t`` [s]: a slow drift within 1 +- ``gain_amplitude``."""
        w = 2.0 * math.pi * t / self.cfg.gain_period_s
        p1, p2 = self._gain_phases
        return 1.0 + self.cfg.gain_amplitude * (
            0.7 * math.sin(w + p1) + 0.3 * math.sin(w / 0.37 + p2)
        )

    def _ground(self, c_I: Vec, R_I_C: Vec) -> Image:
        """The textured plane z = 0 on the canvas, through the plane's homography.

        Sampled at half the canvas resolution and enlarged bilinearly: a quarter of the cost of
        sampling every pixel, and no loss, since a texel is no smaller than a pixel's footprint
        at tracking heights (2 cm against 1.2 cm at 5 m).
        """
        tile = TEXTURE_SIZE_PX * TEXTURE_M_PER_PX
        # Texel (col, row) is ground point (X0 + s col, Y0 - s row); the texture tiles, so X0, Y0
        # only keep the numbers small.
        X0 = tile * math.floor(float(c_I[0]) / tile)
        Y0 = tile * math.ceil(float(c_I[1]) / tile)
        s = TEXTURE_M_PER_PX
        A = np.array([[s, 0.0, X0], [0.0, -s, Y0], [0.0, 0.0, 1.0]])
        R_C_I = R_I_C.T
        plane = np.column_stack([R_C_I[:, 0], R_C_I[:, 1], -R_C_I @ c_I])
        H = _HALF @ self._K_canvas @ plane @ A
        w, h = self._canvas_size
        half = cv2.warpPerspective(
            self._texture, H, (w // 2, h // 2), flags=cv2.INTER_NEAREST, borderMode=cv2.BORDER_WRAP
        )
        canvas = cast(Image, cv2.resize(half, (w, h), interpolation=cv2.INTER_LINEAR))
        self._paint_sky(canvas, c_I, R_I_C)
        return canvas

    def _paint_sky(self, canvas: Image, c_I: Vec, R_I_C: Vec) -> None:
        """Cover the canvas where rays miss the ground (level or upwards) with sky."""
        w, h = self._canvas_size
        corners = np.array([[0.0, 0.0], [w, 0.0], [w, h], [0.0, h]])
        if c_I[2] <= 0.0:
            side = np.ones(4)
        else:
            # the ray of canvas pixel x rises when (R_I_C K^-1 x)_z >= 0, i.e. n . x >= 0
            n = np.linalg.solve(self._K_canvas.T, R_I_C[2, :])
            side = corners @ n[:2] + n[2]
        if np.all(side < 0.0):
            return
        sky = _clip_to_half_plane(corners, side)
        cv2.fillConvexPoly(
            canvas, np.rint(sky * _SUB).astype(np.int32), SKY_BGR, cv2.LINE_AA, _SUBPIXEL_BITS
        )

    def _to_canvas(self, pts_C: Vec) -> Vec:
        """Canvas pixels of camera-frame points with z_C > 0."""
        uvw = pts_C @ self._K_canvas.T
        out: Vec = uvw[:, :2] / uvw[:, 2:3]
        return out

    def _primitives(self, scene: SceneSnapshot, c_I: Vec, R_I_C: Vec) -> list[_Primitive]:
        """What to draw, far to near."""
        target = self._target_polys(scene, c_I, R_I_C)
        top_I = np.array([*scene.target_xy_I[:2], scene.box_height_m])
        d_target = float(np.linalg.norm(top_I - c_I))
        cable = self._cable(scene, c_I, R_I_C)
        load = self._load(scene, c_I, R_I_C)
        if load is None:
            return [*target, *cable]
        assert scene.p_L_I is not None
        if float(np.linalg.norm(scene.p_L_I - c_I)) < d_target:
            return [*target, *cable, load]
        # The load is further than the box top: the target hides it; the cable comes from above.
        return [load, *target, *cable]

    def _target_polys(self, scene: SceneSnapshot, c_I: Vec, R_I_C: Vec) -> list[_Poly]:
        length, width = scene.box_size_m
        h = scene.box_height_m
        z_chassis = 0.5 * h
        chassis = _cuboid(
            scene, length + CHASSIS_MARGIN_M[0], width + CHASSIS_MARGIN_M[1], 0.0, z_chassis
        )
        box = _cuboid(scene, length, width, z_chassis, h)
        polys: list[_Poly] = []
        for corners, top_colour in ((chassis, CHASSIS_COLOUR_BGR), (box, scene.target_colour_bgr)):
            pts_C = (corners - c_I) @ R_I_C
            for face, normal in _CUBOID_FACES:
                n_I = _face_normal_I(normal, scene.target_heading)
                centre = corners[list(face)].mean(axis=0)
                if float(n_I @ (c_I - centre)) <= 0.0:  # back face
                    continue
                if np.any(pts_C[list(face), 2] < _NEAR_M):
                    continue
                polys.append(
                    _Poly(
                        self._to_canvas(pts_C[list(face)]),
                        _shade(top_colour, n_I),
                        Segment.TARGET,
                    )
                )
        return polys

    def _cable(self, scene: SceneSnapshot, c_I: Vec, R_I_C: Vec) -> list[_Line]:
        if scene.cable_end_I is None:
            return []
        a, b = (np.vstack([scene.p_I, scene.cable_end_I]) - c_I) @ R_I_C
        if a[2] < _NEAR_M and b[2] < _NEAR_M:
            return []
        # clip the part of the segment in front of the near plane
        if a[2] < _NEAR_M:
            a = a + (b - a) * (_NEAR_M - a[2]) / (b[2] - a[2])
        elif b[2] < _NEAR_M:
            b = b + (a - b) * (_NEAR_M - b[2]) / (a[2] - b[2])
        ends = self._to_canvas(np.vstack([a, b]))
        return [_Line(ends[0], ends[1], CABLE_COLOUR_BGR, Segment.CABLE)]

    def _load(self, scene: SceneSnapshot, c_I: Vec, R_I_C: Vec) -> _Disc | None:
        if scene.p_L_I is None:
            return None
        p_C = (scene.p_L_I - c_I) @ R_I_C
        if p_C[2] < _NEAR_M + self.cfg.load_radius_m:
            return None
        centre = self._to_canvas(p_C.reshape(1, 3))[0]
        radius = self._fmean * self.cfg.load_radius_m / float(p_C[2])
        return _Disc(centre, radius, self.cfg.load_colour_bgr, Segment.LOAD)

    def _motion_blur(self, image: Image, scene: SceneSnapshot, c_I: Vec, R_I_C: Vec) -> Image:
        """Smear the frame along the image motion of the ground at the image centre."""
        if self.cfg.exposure_s <= 0.0:
            return image
        R_I_B = scene.R_I_B
        v_cam_I = scene.v_I + R_I_B @ np.cross(scene.omega_B, self.camera.p_C_B)
        v_C = R_I_C.T @ v_cam_I
        w_C = self.camera.R_B_C.T @ scene.omega_B
        axis_z = float(R_I_C[2, 2])
        depth = -float(c_I[2]) / axis_z if axis_z < -1e-3 and c_I[2] > 0 else math.inf
        fx, fy = float(self.camera.K[0, 0]), float(self.camera.K[1, 1])
        du = fx * (-float(v_C[0]) / depth - float(w_C[1]))
        dv = fy * (-float(v_C[1]) / depth + float(w_C[0]))
        bx, by = du * self.cfg.exposure_s, dv * self.cfg.exposure_s
        length = math.hypot(bx, by)
        if length < BLUR_MIN_PX:
            return image
        if length > BLUR_MAX_PX:
            bx, by = bx * BLUR_MAX_PX / length, by * BLUR_MAX_PX / length
        kernel = _line_kernel(round(bx * 4) / 4, round(by * 4) / 4)
        return cast(Image, cv2.filter2D(image, -1, kernel, borderType=cv2.BORDER_REFLECT))

    def _sensor(self, image: Image, t: float) -> Image:
        """Exposure gain and sensor noise, saturating at 0 and 255."""
        g = self.gain(t)
        if self._noise is None:
            if g == 1.0:
                return image
            return cast(Image, cv2.convertScaleAbs(image, alpha=g))
        k = int(self._rng.integers(_NOISE_BANK))
        ox, oy = (int(i) for i in self._rng.integers(_NOISE_PAD, size=2))
        noise = self._noise[k, oy : oy + self.height, ox : ox + self.width]
        return cast(Image, cv2.addWeighted(image, g, noise, 1.0, -128.0))

    def _labels(self, scene: SceneSnapshot, prims: list[_Primitive]) -> RenderLabels:
        w, h = self._canvas_size
        seg_canvas = np.zeros((h, w), dtype=np.uint8)
        _paint(seg_canvas, prims, label=True)
        segmentation = self._distort(seg_canvas)
        top = np.array([*scene.target_xy_I[:2], scene.box_height_m])
        length, width = scene.box_size_m
        box = _cuboid(scene, length, width, 0.5 * scene.box_height_m, scene.box_height_m)
        points = [top, *box]
        if scene.p_L_I is not None:
            points.append(scene.p_L_I)
        proj = self.camera.project(np.vstack(points), scene.p_I, scene.R_I_B)
        target_centre = _pixel(proj.pixels[0]) if proj.in_front[0] else None
        corners = proj.pixels[1:9][proj.in_front[1:9]]
        load_px: tuple[float, float] | None = None
        load_radius = 0.0
        if scene.p_L_I is not None and proj.in_front[-1]:
            load_px = _pixel(proj.pixels[-1])
            depth = float(self.camera.points_in_camera(scene.p_L_I, scene.p_I, scene.R_I_B)[0, 2])
            load_radius = self._fmean * self.cfg.load_radius_m / depth
        return RenderLabels(
            load_px=load_px,
            load_radius_px=load_radius,
            target_centre_px=target_centre,
            box_rect=self._clipped_rect(corners),
            segmentation=segmentation,
        )

    def _clipped_rect(self, corners: Vec) -> tuple[int, int, int, int] | None:
        if len(corners) == 0:
            return None
        x0 = max(0, math.floor(float(corners[:, 0].min())))
        y0 = max(0, math.floor(float(corners[:, 1].min())))
        x1 = min(self.width, math.ceil(float(corners[:, 0].max())) + 1)
        y1 = min(self.height, math.ceil(float(corners[:, 1].max())) + 1)
        if x1 <= x0 or y1 <= y0:
            return None
        return (x0, y0, x1 - x0, y1 - y0)


# --- drawing helpers ---------------------------------------------------------------------------

# Corners 0-3 at the bottom, 4-7 above them, counter-clockwise seen from above, starting at the
# rear right; faces with their outward normals in the target's frame (x along its heading).
# Visible faces of a convex body never overlap, so only shared edges depend on this order.
_CUBOID_SIGNS = ((-1, -1), (1, -1), (1, 1), (-1, 1))
_CUBOID_FACES: tuple[tuple[tuple[int, ...], tuple[float, float, float]], ...] = (
    ((0, 1, 5, 4), (0.0, -1.0, 0.0)),
    ((1, 2, 6, 5), (1.0, 0.0, 0.0)),
    ((2, 3, 7, 6), (0.0, 1.0, 0.0)),
    ((3, 0, 4, 7), (-1.0, 0.0, 0.0)),
    ((4, 5, 6, 7), (0.0, 0.0, 1.0)),  # the top last: its anti-aliased rim stays whole
)


def _cuboid(scene: SceneSnapshot, length: float, width: float, z0: float, z1: float) -> Vec:
    """(8, 3) corners in I of a cuboid centred on the target, aligned with its heading."""
    c, s = math.cos(scene.target_heading), math.sin(scene.target_heading)
    x, y = float(scene.target_xy_I[0]), float(scene.target_xy_I[1])
    corners = []
    for z in (z0, z1):
        for sx, sy in _CUBOID_SIGNS:
            dx, dy = 0.5 * length * sx, 0.5 * width * sy
            corners.append((x + c * dx - s * dy, y + s * dx + c * dy, z))
    return np.array(corners)


def _face_normal_I(normal: tuple[float, float, float], heading: float) -> Vec:
    c, s = math.cos(heading), math.sin(heading)
    nx, ny, nz = normal
    return np.array([c * nx - s * ny, s * nx + c * ny, nz])


def _shade(colour: BGR, n_I: Vec) -> BGR:
    """The top keeps its colour; sides are darker, less so when they face the sun."""
    if n_I[2] > 0.5:
        return colour
    k = 0.45 + 0.25 * max(0.0, float(n_I @ _SUN_I))
    b, g, r = colour
    return (round(b * k), round(g * k), round(r * k))


def _paint(canvas: Image, prims: list[_Primitive], *, label: bool) -> None:
    """Draw ``prims`` in order; with ``label``, in class ids and without anti-aliasing."""
    line_type = cv2.LINE_8 if label else cv2.LINE_AA
    for prim in prims:
        colour: BGR | int = int(prim.segment) if label else prim.colour
        if isinstance(prim, _Poly):
            pts = np.rint(prim.pts * _SUB).astype(np.int32)
            cv2.fillConvexPoly(canvas, pts, colour, line_type, _SUBPIXEL_BITS)
        elif isinstance(prim, _Disc):
            centre = (round(prim.centre[0] * _SUB), round(prim.centre[1] * _SUB))
            cv2.circle(
                canvas, centre, round(prim.radius * _SUB), colour, -1, line_type, _SUBPIXEL_BITS
            )
        else:
            a = (round(prim.a[0] * _SUB), round(prim.a[1] * _SUB))
            b = (round(prim.b[0] * _SUB), round(prim.b[1] * _SUB))
            cv2.line(canvas, a, b, colour, CABLE_THICKNESS_PX, line_type, _SUBPIXEL_BITS)


def _clip_to_half_plane(polygon: Vec, side: Vec) -> Vec:
    """The part of a convex polygon (k, 2) where the affine function with values ``side`` at its
    vertices is >= 0 (one Sutherland-Hodgman step)."""
    out = []
    k = len(polygon)
    for i in range(k):
        j = (i + 1) % k
        if side[i] >= 0.0:
            out.append(polygon[i])
        if (side[i] >= 0.0) != (side[j] >= 0.0):
            f = side[i] / (side[i] - side[j])
            out.append(polygon[i] + f * (polygon[j] - polygon[i]))
    return np.array(out)


def _pixel(uv: Vec) -> tuple[float, float]:
    return (float(uv[0]), float(uv[1]))


@functools.lru_cache(maxsize=64)
def _line_kernel(bx: float, by: float) -> NDArray[np.float32]:
    """A normalised blur kernel: a line of extent (bx, by) [px] centred on the kernel's centre."""
    half_w = math.ceil(abs(bx) / 2) + 1
    half_h = math.ceil(abs(by) / 2) + 1
    kernel = np.zeros((2 * half_h + 1, 2 * half_w + 1), dtype=np.float64)
    n = max(2, math.ceil(4 * math.hypot(bx, by)))
    t = np.linspace(-0.5, 0.5, n)
    xs, ys = half_w + t * bx, half_h + t * by
    x0, y0 = np.floor(xs).astype(int), np.floor(ys).astype(int)
    fx, fy = xs - x0, ys - y0
    # bilinear splat of points along the line
    np.add.at(kernel, (y0, x0), (1 - fx) * (1 - fy))
    np.add.at(kernel, (y0, x0 + 1), fx * (1 - fy))
    np.add.at(kernel, (y0 + 1, x0), (1 - fx) * fy)
    np.add.at(kernel, (y0 + 1, x0 + 1), fx * fy)
    # crop to the taps in use (the cost is per tap); the splat is symmetric, so is the crop
    rows, cols = np.nonzero(kernel > 1e-9)
    dy = min(int(rows.min()), 2 * half_h - int(rows.max()))
    dx = min(int(cols.min()), 2 * half_w - int(cols.max()))
    kernel = kernel[dy : 2 * half_h + 1 - dy, dx : 2 * half_w + 1 - dx]
    out: NDArray[np.float32] = (kernel / kernel.sum()).astype(np.float32)
    return out


# --- the ground ------------------------------------------------------------------------------

_GRASS_BGR = np.array([45.0, 125.0, 70.0], dtype=np.float32)
_DRY_GRASS_BGR = np.array([60.0, 115.0, 115.0], dtype=np.float32)
_DIRT_BGR = np.array([70.0, 100.0, 128.0], dtype=np.float32)
_ASPHALT_BGR = np.array([92.0, 92.0, 96.0], dtype=np.float32)
_PAINT_BGR = (225, 228, 228)


@functools.lru_cache(maxsize=2)
def ground_texture(seed: int, size_px: int = TEXTURE_SIZE_PX) -> Image:
    """A seamlessly tiling (size_px, size_px, 3) BGR ground: grass, dirt, a road, lines.

    Rows run south (image row 0 is the north edge of the tile), columns east.
    """
    rng = np.random.default_rng(seed)
    coarse_px = 256

    def smooth_noise(cells: int) -> NDArray[np.float32]:
        """Periodic smooth noise of unit-ish amplitude, ``cells`` features per side, coarse."""
        return _periodic_resize(rng.standard_normal((cells, cells)).astype(np.float32), coarse_px)

    dry_coarse = 1.0 / (1.0 + np.exp(-2.5 * (0.6 * smooth_noise(8) + 0.4 * smooth_noise(32))))
    dirt_coarse = np.clip(smooth_noise(16) - 1.2, 0.0, 1.0)
    dry = _periodic_resize(dry_coarse.astype(np.float32), size_px)
    dirt = _periodic_resize(dirt_coarse.astype(np.float32), size_px)
    tufts = _periodic_resize(rng.standard_normal((256, 256)).astype(np.float32), size_px)
    fine = rng.standard_normal((size_px, size_px)).astype(np.float32)
    shade = 1.0 + 0.12 * tufts + 0.06 * fine
    channels = []
    for c in range(3):
        ch = _GRASS_BGR[c] + (_DRY_GRASS_BGR[c] - _GRASS_BGR[c]) * dry
        ch += (_DIRT_BGR[c] - ch) * dirt
        ch *= shade
        channels.append(np.clip(ch, 0, 255).astype(np.uint8))
    img = cast(Image, cv2.merge(channels))

    # an east-west road of 6 m with edge lines and a dashed centre line
    s = TEXTURE_M_PER_PX
    road_w = round(6.0 / s)
    r0 = int(rng.integers(size_px // 8, size_px // 2))
    asphalt = _ASPHALT_BGR * (1.0 + 0.05 * fine[r0 : r0 + road_w, :, None])
    img[r0 : r0 + road_w] = np.clip(asphalt, 0, 255).astype(np.uint8)
    line_px = max(1, round(0.12 / s))
    for row in (r0 + line_px, r0 + road_w - 2 * line_px):
        img[row : row + line_px] = _PAINT_BGR
    period = size_px // max(1, round(size_px * s / 6.0))  # ~3 m dashes, ~3 m gaps, tiling
    mid = r0 + road_w // 2
    for col in range(0, size_px, period):
        img[mid : mid + line_px, col : col + period // 2] = _PAINT_BGR
    # a few thin painted field lines, north-south, spanning the tile so that it still tiles
    for col in rng.integers(0, size_px, size=3):
        img[:, col : col + max(1, round(0.05 / s))] = _PAINT_BGR
    return img


def _periodic_resize(a: NDArray[np.float32], size_px: int) -> NDArray[np.float32]:
    """Bicubic upscaling of a periodic square array to ``size_px`` that stays periodic."""
    pad = 2
    scale = size_px // a.shape[0]
    padded = np.pad(a, pad, mode="wrap")
    big = cast(
        NDArray[np.float32],
        cv2.resize(
            padded,
            (padded.shape[1] * scale, padded.shape[0] * scale),
            interpolation=cv2.INTER_CUBIC,
        ),
    )
    out: NDArray[np.float32] = big[
        pad * scale : pad * scale + size_px, pad * scale : pad * scale + size_px
    ]
    return out
