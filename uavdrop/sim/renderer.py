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

The ground is sampled through the lens: every pixel of a half-resolution image looks up the
texel its undistorted ray meets (rays precomputed at start-up, the plane's homography per
frame), so the texture is distorted exactly as ``CameraModel.project`` predicts; it is blurred
there and enlarged bilinearly. The target, cable and load are then drawn in painter's order (far
to near) as anti-aliased outlines whose edges are cut into short straight pieces and put
through the camera's distortion, so straight edges bend as the lens bends them. Then the
sensor: a slowly drifting exposure gain and Gaussian noise.

Motion blur smears the ground along its image motion during ``exposure_s``. The target, cable
and load are drawn sharp: the load and cable move with the camera, and the camera follows the
target, so their image motion is small next to the ground's.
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
_PIECE_PX = 48.0  # outlines are cut into straight pieces no longer than this before the lens
# (the shipped lens bends a 48 px piece by < 0.05 px)
_DISC_STEP_PX = 3.0  # spacing of the load disc's outline points
_ZERO3 = np.zeros(3)
_SUN_I = np.array([0.5, -0.3, 0.0]) / math.hypot(0.5, 0.3)  # horizontal direction towards the sun


class Segment(IntEnum):
    """Class ids of the segmentation label image."""

    GROUND = 0
    TARGET = 1
    """the target's chassis and the box's sides"""
    CABLE = 2
    LOAD = 3
    TARGET_TOP = 4
    """the box's top face, where the load is to land"""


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
class _Shape:
    """An outline to draw, in undistorted normalised image coordinates (x_C/z_C, y_C/z_C)."""

    xy: Vec  # (k, 2), already clipped to the lens's field and subdivided
    colour: BGR
    segment: Segment
    closed: bool  # True: a filled polygon; False: the cable, an open polyline


class Renderer:
    """Renders :class:`SceneSnapshot` objects as the camera ``camera`` would photograph them."""

    def __init__(self, camera: CameraModel, cfg: SimCameraConfig, *, seed: int) -> None:
        self.camera = camera
        self.cfg = cfg
        self.width = camera.width_px
        self.height = camera.height_px
        self._texture = _doubled_texture(seed)
        self._rng = np.random.default_rng(seed)
        self._gain_phases = self._rng.uniform(0.0, 2.0 * math.pi, size=2)
        K = camera.K
        self._fx, self._fy = float(K[0, 0]), float(K[1, 1])
        self._fmean = 0.5 * (self._fx + self._fy)
        self._setup_lens()
        self._noise = self._noise_bank() if cfg.noise_std_dn > 0 else None
        self._sky = np.empty((self.height, self.width, 3), dtype=np.uint8)
        self._sky[:] = SKY_BGR

    # --- set-up ----------------------------------------------------------------------------

    def _setup_lens(self) -> None:
        """The undistorted rays of the half-resolution ground grid, and the field they cover."""
        w, h = self.width, self.height
        hw, hh = (w + 1) // 2, (h + 1) // 2
        # full-resolution pixel of each half-resolution pixel centre, as cv2.resize samples them
        us = (np.arange(hw) + 0.5) * (w / hw) - 0.5
        vs = (np.arange(hh) + 0.5) * (h / hh) - 0.5
        grid_u, grid_v = np.meshgrid(us, vs)
        xy = self.camera.normalized_from_pixels(np.column_stack([grid_u.ravel(), grid_v.ravel()]))
        self._grid_x = np.ascontiguousarray(xy[:, 0].reshape(hh, hw), dtype=np.float32)
        self._grid_y = np.ascontiguousarray(xy[:, 1].reshape(hh, hw), dtype=np.float32)
        # The field: the rays of the image's border, a little beyond it. Outlines are clipped to
        # it before they go through the lens model, which is only trusted near the image.
        border = np.vstack(
            [
                np.column_stack([np.arange(-1.0, w + 1.0), np.full(w + 2, -1.0)]),
                np.column_stack([np.arange(-1.0, w + 1.0), np.full(w + 2, float(h))]),
                np.column_stack([np.full(h + 2, -1.0), np.arange(-1.0, h + 1.0)]),
                np.column_stack([np.full(h + 2, float(w)), np.arange(-1.0, h + 1.0)]),
            ]
        )
        b = self.camera.normalized_from_pixels(border)
        pad_x, pad_y = 2.0 / self._fx, 2.0 / self._fy
        x0, x1 = float(b[:, 0].min()) - pad_x, float(b[:, 0].max()) + pad_x
        y0, y1 = float(b[:, 1].min()) - pad_y, float(b[:, 1].max()) + pad_y
        if (x1 - x0) * self._fx > 3 * w or (y1 - y0) * self._fy > 3 * h:
            raise ValueError(
                "[camera] distortion: the lens model maps the image onto an implausibly large "
                f"field ({(x1 - x0) * self._fx:.0f}x{(y1 - y0) * self._fy:.0f} px ideal "
                "image); check the distortion coefficients"
            )
        self._field = (x0, y0, x1, y1)
        self._field_polygon = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])

    def _noise_bank(self) -> Image:
        shape = (_NOISE_BANK, self.height + _NOISE_PAD, self.width + _NOISE_PAD, 3)
        noise = 128.0 + self._rng.normal(0.0, self.cfg.noise_std_dn, size=shape)
        bank: Image = np.clip(np.rint(noise), 0, 255).astype(np.uint8)
        return bank

    # --- per frame -------------------------------------------------------------------------

    def render(self, scene: SceneSnapshot, *, labels: bool = False) -> RenderedFrame:
        """The camera's image of ``scene`` (and its truth labels when ``labels``)."""
        c_I, R_I_C = self.camera.camera_pose_I(scene.p_I, scene.R_I_B)
        image = self._ground(c_I, R_I_C, self._blur_kernel(scene, c_I, R_I_C))
        shapes = self._primitives(scene, c_I, R_I_C)
        outlines = self._outlines_px(shapes)
        _paint(image, shapes, outlines, label=False)
        image = self._sensor(image, scene.t)
        frame_labels = self._labels(scene, shapes, outlines) if labels else None
        return RenderedFrame(image=image, labels=frame_labels)

    def gain(self, t: float) -> float:
        """Exposure gain at time ``t`` [s]: a slow drift within 1 +- ``gain_amplitude``."""
        w = 2.0 * math.pi * t / self.cfg.gain_period_s
        p1, p2 = self._gain_phases
        return 1.0 + self.cfg.gain_amplitude * (
            0.7 * math.sin(w + p1) + 0.3 * math.sin(w / 0.37 + p2)
        )

    def _ground(self, c_I: Vec, R_I_C: Vec, blur: NDArray[np.float32] | None) -> Image:
        """The textured plane z = 0 as the camera sees it, motion-blurred by ``blur``, and sky.

        Each pixel of a half-resolution image looks up the texel its (undistorted) ray meets,
        through the plane's homography; the image is blurred and then enlarged bilinearly. A
        quarter of the cost of sampling every pixel, and no loss, since a texel is no smaller
        than a pixel's footprint at tracking heights (2 cm against 1.2 cm at 5 m).
        """
        if c_I[2] <= 0.0:  # at or under the ground: nothing but sky
            return self._sky.copy()
        tile = TEXTURE_SIZE_PX * TEXTURE_M_PER_PX
        # Texel (col, row) of the doubled texture is ground point (X0 + s col, Y0 - s row). The
        # texture tiles, so X0, Y0 only keep the numbers small: they put the camera in the middle
        # half of the doubled texture, where the view rarely reaches past its edges (a lookup
        # there wraps, seamlessly but at several times the cost).
        half_tile = 0.5 * tile
        X0 = tile * math.floor(float(c_I[0]) / tile) - half_tile
        Y0 = tile * math.ceil(float(c_I[1]) / tile) + half_tile
        s = TEXTURE_M_PER_PX
        A = np.array([[s, 0.0, X0], [0.0, -s, Y0], [0.0, 0.0, 1.0]])
        R_C_I = R_I_C.T
        plane = np.column_stack([R_C_I[:, 0], R_C_I[:, 1], -R_C_I @ c_I])
        # (col, row, 1) ~ M (x, y, 1) for the normalised image point (x, y) of a ground point
        M = np.linalg.inv(plane @ A)
        gx, gy = self._grid_x, self._grid_y
        den = cv2.addWeighted(gx, M[2, 0], gy, M[2, 1], M[2, 2])
        col = cv2.divide(cv2.addWeighted(gx, M[0, 0], gy, M[0, 1], M[0, 2]), den)
        row = cv2.divide(cv2.addWeighted(gx, M[1, 0], gy, M[1, 1], M[1, 2]), den)
        half = cv2.remap(self._texture, col, row, cv2.INTER_NEAREST, borderMode=cv2.BORDER_WRAP)
        if blur is not None:
            half = cv2.filter2D(half, -1, blur, borderType=cv2.BORDER_REFLECT)
        image = cast(
            Image, cv2.resize(half, (self.width, self.height), interpolation=cv2.INTER_LINEAR)
        )
        self._paint_sky(image, R_I_C)
        return image

    def _paint_sky(self, image: Image, R_I_C: Vec) -> None:
        """Cover the image where rays miss the ground (level or upwards) with sky."""
        # the ray of the normalised point (x, y) rises when (R_I_C (x, y, 1))_z >= 0
        n = R_I_C[2, :]
        side = self._field_polygon @ n[:2] + n[2]
        if np.all(side < 0.0):
            return
        sky = _clip_to_half_plane(self._field_polygon, side)
        if len(sky) < 3:
            return
        pts = self._outlines_px([_Shape(self._densify(sky, True), SKY_BGR, Segment.GROUND, True)])
        cv2.fillPoly(image, pts, SKY_BGR, cv2.LINE_AA, _SUBPIXEL_BITS)

    def _densify(self, xy: Vec, closed: bool) -> Vec:
        """``xy`` (k, 2) with its edges cut into pieces of at most ``_PIECE_PX`` in the image."""
        if closed:
            return self._densify_polygons(xy[None])[0]
        return np.vstack([self._cut(xy[:-1], xy[1:] - xy[:-1]), xy[-1:]])

    def _densify_polygons(self, polygons: Vec) -> list[Vec]:
        """:meth:`_densify` of n closed polygons of k vertices each, (n, k, 2), in one go."""
        n, k, _ = polygons.shape
        d = np.roll(polygons, -1, axis=1) - polygons
        return np.split(
            self._cut(polygons.reshape(-1, 2), d.reshape(-1, 2)),
            np.cumsum(self._pieces(d.reshape(-1, 2)).reshape(n, k).sum(axis=1))[:-1],
        )

    def _pieces(self, d: Vec) -> NDArray[np.intp]:
        """How many pieces each edge (m, 2) of extent ``d`` is cut into."""
        length_px = np.hypot(d[:, 0] * self._fx, d[:, 1] * self._fy)
        return np.maximum(1, np.ceil(length_px / _PIECE_PX)).astype(np.intp)

    def _cut(self, starts: Vec, d: Vec) -> Vec:
        """The points cutting edges ``starts`` + [0, 1) ``d`` (m, 2) into pieces, in order."""
        pieces = self._pieces(d)
        if np.all(pieces == 1):
            return starts
        edge = np.repeat(np.arange(len(starts)), pieces)
        first = np.repeat(np.cumsum(pieces) - pieces, pieces)
        frac = (np.arange(len(edge)) - first) / np.repeat(pieces, pieces)
        out: Vec = starts[edge] + d[edge] * frac[:, None]
        return out

    def _outlines_px(self, shapes: list[_Shape]) -> list[NDArray[np.int32]]:
        """The shapes' outlines through the lens: distorted pixels, fixed point for drawing."""
        if not shapes:
            return []
        xy = np.vstack([shape.xy for shape in shapes])
        rays = np.column_stack([xy, np.ones(len(xy))]).reshape(-1, 1, 3)
        uv, _ = cv2.projectPoints(rays, _ZERO3, _ZERO3, self.camera.K, self.camera.distortion)
        fixed = np.rint(uv.reshape(-1, 2) * _SUB).astype(np.int32)
        cuts = np.cumsum([len(shape.xy) for shape in shapes])[:-1]
        return list(np.split(fixed, cuts))

    def _in_field(self, xy: Vec) -> bool:
        x0, y0, x1, y1 = self._field
        lo, hi = xy.min(axis=0), xy.max(axis=0)
        return bool(lo[0] >= x0 and lo[1] >= y0 and hi[0] <= x1 and hi[1] <= y1)

    def _polygon(self, xy: Vec, colour: BGR, segment: Segment) -> _Shape | None:
        """A filled polygon of normalised points, clipped to the field; None when outside it."""
        if not self._in_field(xy):
            x0, y0, x1, y1 = self._field
            lo, hi = xy.min(axis=0), xy.max(axis=0)
            if hi[0] < x0 or hi[1] < y0 or lo[0] > x1 or lo[1] > y1:
                return None
            xy = _clip_to_rect(xy, self._field)
            if len(xy) < 3:
                return None
        return _Shape(self._densify(xy, True), colour, segment, True)

    def _primitives(self, scene: SceneSnapshot, c_I: Vec, R_I_C: Vec) -> list[_Shape]:
        """What to draw, far to near."""
        target = self._target_polys(scene, c_I, R_I_C)
        cable = self._cable(scene, c_I, R_I_C)
        load = self._load(scene, c_I, R_I_C)
        if load is None:
            return [*target, *cable]
        assert scene.p_L_I is not None
        top_I = (float(scene.target_xy_I[0]), float(scene.target_xy_I[1]), scene.box_height_m)
        if math.dist(scene.p_L_I, c_I) < math.dist(top_I, c_I):
            return [*target, *cable, load]
        # The load is further than the box top: the target hides it; the cable comes from above.
        return [load, *target, *cable]

    def _target_polys(self, scene: SceneSnapshot, c_I: Vec, R_I_C: Vec) -> list[_Shape]:
        """The visible faces of the chassis and the box, far (chassis) to near, top last."""
        corners_T, centres_T = _target_model(tuple(scene.box_size_m), float(scene.box_height_m))
        to_I = _rot_z_T(scene.target_heading)
        offset = (float(scene.target_xy_I[0]), float(scene.target_xy_I[1]), 0.0)
        normals_I = _TARGET_NORMALS @ to_I
        facing = np.einsum("ij,ij->i", normals_I, c_I - (centres_T @ to_I + offset)) > 0.0
        quads_C = ((corners_T @ to_I + offset - c_I) @ R_I_C)[_TARGET_FACE_IDX]
        visible = np.flatnonzero(facing & (quads_C[:, :, 2].min(axis=1) >= _NEAR_M))
        if len(visible) == 0:
            return []
        quads = quads_C[visible, :, :2] / quads_C[visible, :, 2:3]
        x0, y0, x1, y1 = self._field
        lo, hi = quads.min(axis=1), quads.max(axis=1)
        inside = (lo[:, 0] >= x0) & (lo[:, 1] >= y0) & (hi[:, 0] <= x1) & (hi[:, 1] <= y1)
        apart = (hi[:, 0] < x0) | (hi[:, 1] < y0) | (lo[:, 0] > x1) | (lo[:, 1] > y1)
        outlines = iter(self._densify_polygons(quads[inside]))
        top = scene.target_colour_bgr
        shapes: list[_Shape] = []
        for k, face in enumerate(visible):
            if apart[k]:
                continue
            base = CHASSIS_COLOUR_BGR if face < len(_CUBOID_FACE_IDX) else top
            colour = _shade(base, normals_I[face])
            segment = Segment.TARGET_TOP if face == _BOX_TOP_FACE else Segment.TARGET
            if inside[k]:
                shapes.append(_Shape(next(outlines), colour, segment, True))
            elif (shape := self._polygon(quads[k], colour, segment)) is not None:
                shapes.append(shape)
        return shapes

    def _cable(self, scene: SceneSnapshot, c_I: Vec, R_I_C: Vec) -> list[_Shape]:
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
        ends = _clip_segment(a[:2] / a[2], b[:2] / b[2], self._field)
        if ends is None:
            return []
        xy = self._densify(np.vstack(ends), False)
        return [_Shape(xy, CABLE_COLOUR_BGR, Segment.CABLE, False)]

    def _load(self, scene: SceneSnapshot, c_I: Vec, R_I_C: Vec) -> _Shape | None:
        """The load's disc (its outline every ``_DISC_STEP_PX``, no need to cut it further)."""
        if scene.p_L_I is None:
            return None
        p_C = (scene.p_L_I - c_I) @ R_I_C
        z = float(p_C[2])
        if z < _NEAR_M + self.cfg.load_radius_m:
            return None
        radius_px = self._fmean * self.cfg.load_radius_m / z
        circle = _unit_circle(max(16, math.ceil(2.0 * math.pi * radius_px / _DISC_STEP_PX)))
        scale = np.array([radius_px / self._fx, radius_px / self._fy])
        xy = p_C[:2] / z + circle * scale
        colour = self.cfg.load_colour_bgr
        if self._in_field(xy):
            return _Shape(xy, colour, Segment.LOAD, True)
        return self._polygon(xy, colour, Segment.LOAD)

    def _blur_kernel(
        self, scene: SceneSnapshot, c_I: Vec, R_I_C: Vec
    ) -> NDArray[np.float32] | None:
        """The half-resolution kernel of the ground's image motion at the image centre during
        the exposure; None when it moves less than ``BLUR_MIN_PX``."""
        if self.cfg.exposure_s <= 0.0:
            return None
        R_I_B = scene.R_I_B
        v_cam_I = scene.v_I + R_I_B @ np.cross(scene.omega_B, self.camera.p_C_B)
        v_C = R_I_C.T @ v_cam_I
        w_C = self.camera.R_B_C.T @ scene.omega_B
        axis_z = float(R_I_C[2, 2])
        depth = -float(c_I[2]) / axis_z if axis_z < -1e-3 and c_I[2] > 0 else math.inf
        du = self._fx * (-float(v_C[0]) / depth - float(w_C[1]))
        dv = self._fy * (-float(v_C[1]) / depth + float(w_C[0]))
        bx, by = du * self.cfg.exposure_s, dv * self.cfg.exposure_s
        length = math.hypot(bx, by)
        if length < BLUR_MIN_PX:
            return None
        if length > BLUR_MAX_PX:
            bx, by = bx * BLUR_MAX_PX / length, by * BLUR_MAX_PX / length
        # half the extent at half resolution, in quarters of a (half-resolution) pixel
        return _line_kernel(round(bx * 2) / 4, round(by * 2) / 4)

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

    def _labels(
        self, scene: SceneSnapshot, shapes: list[_Shape], outlines: list[NDArray[np.int32]]
    ) -> RenderLabels:
        segmentation = np.zeros((self.height, self.width), dtype=np.uint8)
        _paint(segmentation, shapes, outlines, label=True)
        top = np.array([*scene.target_xy_I[:2], scene.box_height_m])
        points = [top, *_target_corners(scene)[8:]]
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
_CUBOID_FACE_IDX = np.array(
    [(0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7), (4, 5, 6, 7)]
)  # the top last: its anti-aliased rim stays whole
_CUBOID_NORMALS = np.array(
    [(0.0, -1.0, 0.0), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (-1.0, 0.0, 0.0), (0.0, 0.0, 1.0)]
)
_CUBOID_XY = np.array(_CUBOID_SIGNS * 2, dtype=float)
# chassis faces (corners 0-7), then the box's (8-15): painted in this order
_TARGET_FACE_IDX = np.vstack([_CUBOID_FACE_IDX, _CUBOID_FACE_IDX + 8])
_TARGET_NORMALS = np.vstack([_CUBOID_NORMALS, _CUBOID_NORMALS])
_BOX_TOP_FACE = len(_TARGET_FACE_IDX) - 1


@functools.lru_cache(maxsize=8)
def _target_model(box_size_m: tuple[float, float], box_height_m: float) -> tuple[Vec, Vec]:
    """The target in its own frame (x along its heading, origin on the ground under the box
    centre) [m]: (16, 3) corners, the chassis (0-7, ground to h/2) then the box on it (8-15),
    and the (10, 3) centres of their faces (``_TARGET_FACE_IDX``)."""
    length, width = box_size_m
    h = box_height_m

    def cuboid(length: float, width: float, z0: float, z1: float) -> Vec:
        xy = 0.5 * _CUBOID_XY * (length, width)
        return np.column_stack([xy, np.repeat([z0, z1], 4)])

    corners = np.vstack(
        [
            cuboid(length + CHASSIS_MARGIN_M[0], width + CHASSIS_MARGIN_M[1], 0.0, 0.5 * h),
            cuboid(length, width, 0.5 * h, h),
        ]
    )
    centres = corners[_TARGET_FACE_IDX].mean(axis=1)
    corners.setflags(write=False)
    centres.setflags(write=False)
    return corners, centres


def _target_corners(scene: SceneSnapshot) -> Vec:
    """(16, 3) corners in I of :func:`_target_model` placed at the scene's target."""
    corners_T, _ = _target_model(tuple(scene.box_size_m), float(scene.box_height_m))
    offset = (float(scene.target_xy_I[0]), float(scene.target_xy_I[1]), 0.0)
    out: Vec = corners_T @ _rot_z_T(scene.target_heading) + offset
    return out


@functools.lru_cache(maxsize=32)
def _unit_circle(k: int) -> Vec:
    """(k, 2) points of the unit circle."""
    a = np.linspace(0.0, 2.0 * math.pi, k, endpoint=False)
    return np.column_stack([np.cos(a), np.sin(a)])


def _rot_z_T(heading: float) -> Vec:
    """Transpose of the rotation by ``heading`` about z: row vectors times it are rotated."""
    c, s = math.cos(heading), math.sin(heading)
    return np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])


def _shade(colour: BGR, n_I: Vec) -> BGR:
    """The top keeps its colour; sides are darker, less so when they face the sun."""
    if n_I[2] > 0.5:
        return colour
    k = 0.45 + 0.25 * max(0.0, float(n_I @ _SUN_I))
    b, g, r = colour
    return (round(b * k), round(g * k), round(r * k))


def _paint(
    canvas: Image, shapes: list[_Shape], outlines: list[NDArray[np.int32]], *, label: bool
) -> None:
    """Draw ``shapes`` in order; with ``label``, in class ids and without anti-aliasing."""
    line_type = cv2.LINE_8 if label else cv2.LINE_AA
    for shape, pts in zip(shapes, outlines, strict=True):
        colour: BGR | int = int(shape.segment) if label else shape.colour
        if shape.closed:
            cv2.fillPoly(canvas, [pts], colour, line_type, _SUBPIXEL_BITS)
        else:
            cv2.polylines(
                canvas, [pts], False, colour, CABLE_THICKNESS_PX, line_type, _SUBPIXEL_BITS
            )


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
    return np.array(out).reshape(-1, 2)


def _clip_to_rect(polygon: Vec, rect: tuple[float, float, float, float]) -> Vec:
    """The part of a convex polygon (k, 2) inside the rectangle (x0, y0, x1, y1)."""
    x0, y0, x1, y1 = rect
    for axis, bound, sign in ((0, x0, 1.0), (0, x1, -1.0), (1, y0, 1.0), (1, y1, -1.0)):
        if len(polygon) == 0:
            break
        polygon = _clip_to_half_plane(polygon, sign * (polygon[:, axis] - bound))
    return polygon


def _clip_segment(
    a: Vec, b: Vec, rect: tuple[float, float, float, float]
) -> tuple[Vec, Vec] | None:
    """The part of the segment a-b inside the rectangle (x0, y0, x1, y1) (Liang-Barsky)."""
    x0, y0, x1, y1 = rect
    d = b - a
    t0, t1 = 0.0, 1.0
    for p, q in ((-d[0], a[0] - x0), (d[0], x1 - a[0]), (-d[1], a[1] - y0), (d[1], y1 - a[1])):
        if p == 0.0:
            if q < 0.0:
                return None
            continue
        t = float(q / p)
        if p < 0.0:
            t0 = max(t0, t)
        else:
            t1 = min(t1, t)
        if t0 > t1:
            return None
    return a + t0 * d, a + t1 * d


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
def _doubled_texture(seed: int) -> Image:
    """Two by two tiles of :func:`ground_texture`, shifted half a tile: texel (c, r) of it is
    texel (c - n/2, r - n/2) mod n of the texture (n = ``TEXTURE_SIZE_PX``)."""
    half = TEXTURE_SIZE_PX // 2
    # rolling one tile and tiling it is the same as rolling the tiles: a quarter of the copying
    doubled: Image = np.tile(np.roll(ground_texture(seed), (half, half), axis=(0, 1)), (2, 2, 1))
    return doubled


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
