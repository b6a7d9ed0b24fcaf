"""Ray-cast the left camera's view of a scene of oriented 3D boxes over a ground plane.

Per frame: exact depth (z, metres), the instance map (index of the nearest
box hit, -1 for the static background), and for every box its unoccluded
silhouette area, visible area, projected 2D box and truncation.  Optical flow
between two frames follows each pixel's 3D point: object pixels move with
their box, everything else is static in the world and moves with the camera.

Conventions (KITTI): a box's ``location`` is its bottom centre in the camera
frame, ``dimensions`` are (h, w, l), the box spans x in [-l/2, l/2], y in
[-h, 0], z in [-w/2, w/2] of its own frame, rotated by ``rotation_y`` about
the camera's y axis.  Pixel (u, v) is the centre of column u, row v; its ray
is ``K^-1 (u, v, 1)``, whose z component is 1, so the ray parameter of a hit
is its depth.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Depth of the far background (sky, distant buildings), metres.
FAR_DEPTH = 100.0
#: KITTI's camera height above the road, metres.
CAMERA_HEIGHT = 1.65
_NEAR = 0.05


@dataclass(frozen=True)
class Box3D:
    """An oriented 3D box in one frame's camera coordinates (KITTI label convention).

    ``track_id`` is the object's identity across frames; static background
    geometry (``kind="Building"``) has ``track_id = -1``.
    """

    track_id: int
    kind: str  # KITTI type ("Car", "Pedestrian", "Van", ...) or "Building"
    dimensions: tuple[float, float, float]  # h, w, l
    location: tuple[float, float, float]  # bottom centre, camera frame
    rotation_y: float

    @property
    def is_background(self) -> bool:
        return self.kind == "Building"

    def rotation(self) -> np.ndarray:
        c, s = np.cos(self.rotation_y), np.sin(self.rotation_y)
        return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])

    def corners(self) -> np.ndarray:
        """(8, 3) corners in the camera frame."""
        h, w, l = self.dimensions
        x = np.array([1, 1, -1, -1, 1, 1, -1, -1]) * l / 2
        y = np.array([0, 0, 0, 0, -1, -1, -1, -1]) * h
        z = np.array([1, -1, -1, 1, 1, -1, -1, 1]) * w / 2
        return np.stack([x, y, z], 1) @ self.rotation().T + np.asarray(self.location)

    def to_local(self, points: np.ndarray) -> np.ndarray:
        """Camera-frame points in the box's own frame."""
        return (points - np.asarray(self.location)) @ self.rotation()

    def from_local(self, local: np.ndarray) -> np.ndarray:
        return local @ self.rotation().T + np.asarray(self.location)


class PinholeCamera:
    """The left colour camera: intrinsics from KITTI's P2 and the image size."""

    def __init__(self, P2: np.ndarray, image_size: tuple[int, int]):
        self.fx, self.fy = float(P2[0, 0]), float(P2[1, 1])
        self.cx, self.cy = float(P2[0, 2]), float(P2[1, 2])
        # the camera centre of P2 in the rectified reference frame of the labels
        self.offset = np.linalg.solve(P2[:, :3], P2[:, 3])
        self.height, self.width = image_size
        u = (np.arange(self.width) - self.cx) / self.fx
        v = (np.arange(self.height) - self.cy) / self.fy
        self.rays = np.stack(np.broadcast_arrays(u[None, :], v[:, None], 1.0), -1).astype(np.float64)

    def project(self, points: np.ndarray) -> np.ndarray:
        z = points[..., 2]
        return np.stack([self.fx * points[..., 0] / z + self.cx, self.fy * points[..., 1] / z + self.cy], -1)


@dataclass(frozen=True, eq=False)
class FrameRender:
    """The exact view of one frame."""

    depth: np.ndarray  # (h, w) float32, z of the nearest surface
    instance: np.ndarray  # (h, w) int16, index into the frame's boxes, -1 background
    full_area: np.ndarray  # (n,) pixels each box covers when alone
    visible_area: np.ndarray  # (n,) pixels where it is the nearest surface
    box2d: np.ndarray  # (n, 4) x1 y1 x2 y2 of the projected box, clipped to the image
    truncation: np.ndarray  # (n,) fraction of the projected box outside the image

    def points(self, camera: PinholeCamera) -> np.ndarray:
        """(h, w, 3) camera-frame 3D point of every pixel."""
        return camera.rays * self.depth[..., None]


def ray_box_depth(rays: np.ndarray, box: Box3D) -> np.ndarray:
    """Depth of the first hit of each ray (from the camera centre) with the box; inf if none."""
    R = box.rotation()
    origin = -np.asarray(box.location) @ R  # R^T (0 - location)
    direction = rays @ R  # R^T d per ray
    h, w, l = box.dimensions
    lo = np.array([-l / 2, -h, -w / 2])
    hi = np.array([l / 2, 0.0, w / 2])
    safe = np.where(np.abs(direction) < 1e-12, 1e-12, direction)
    t1 = (lo - origin) / safe
    t2 = (hi - origin) / safe
    t_near = np.max(np.minimum(t1, t2), axis=-1)
    t_far = np.min(np.maximum(t1, t2), axis=-1)
    hit = (t_far >= t_near) & (t_near > _NEAR)
    return np.where(hit, t_near, np.inf)


def image_crop(box: Box3D, camera: PinholeCamera) -> tuple[int, int, int, int, float] | None:
    """Pixel rectangle (u0, v0, u1, v1) that can see the box, and its truncation."""
    corners = box.corners()
    if np.all(corners[:, 2] <= _NEAR):
        return None
    if np.any(corners[:, 2] <= _NEAR):  # straddles the camera plane: search everywhere
        return 0, 0, camera.width, camera.height, 1.0
    uv = camera.project(corners)
    x1, y1 = uv.min(0)
    x2, y2 = uv.max(0)
    cx1, cy1 = max(x1, 0.0), max(y1, 0.0)
    cx2, cy2 = min(x2, camera.width - 1.0), min(y2, camera.height - 1.0)
    if cx2 < cx1 or cy2 < cy1:
        return None
    full = max((x2 - x1) * (y2 - y1), 1e-9)
    truncation = 1.0 - (cx2 - cx1) * (cy2 - cy1) / full
    return int(np.floor(cx1)), int(np.floor(cy1)), int(np.ceil(cx2)) + 1, int(np.ceil(cy2)) + 1, float(truncation)


def _slab(lo: float, hi: float, origin: float, direction: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    safe = np.where(np.abs(direction) < 1e-12, 1e-12, direction)
    t1, t2 = (lo - origin) / safe, (hi - origin) / safe
    return np.minimum(t1, t2), np.maximum(t1, t2)


def box_depth_in_crop(box: Box3D, camera: PinholeCamera, crop: tuple[int, int, int, int]) -> np.ndarray:
    """`ray_box_depth` for the camera's pixel rays inside ``crop``, separably.

    A box rotates only about y and every pixel ray is ``(a_u, b_v, 1)``, so in
    the box frame the x and z slab parameters depend on the column alone and the
    y slab's on the row alone: the per-pixel work is one max and one min of a
    row and a column vector.
    """
    u0, v0, u1, v1 = crop[:4]
    a = camera.rays[0, u0:u1, 0]  # (x / z) per column
    b = camera.rays[v0:v1, 0, 1]  # (y / z) per row
    c, s = np.cos(box.rotation_y), np.sin(box.rotation_y)
    lx, ly, lz = box.location
    h, w, l = box.dimensions
    # box-frame origin R^T (0 - location) and ray directions R^T (a, b, 1)
    ox, oy, oz = -(c * lx - s * lz), -ly, -(s * lx + c * lz)
    x_near, x_far = _slab(-l / 2, l / 2, ox, c * a - s)
    z_near, z_far = _slab(-w / 2, w / 2, oz, s * a + c)
    y_near, y_far = _slab(-h, 0.0, oy, b)
    col_near, col_far = np.maximum(x_near, z_near), np.minimum(x_far, z_far)
    t_near = np.maximum(col_near[None, :], y_near[:, None])
    t_far = np.minimum(col_far[None, :], y_far[:, None])
    return np.where((t_far >= t_near) & (t_near > _NEAR), t_near, np.inf)


def render_frame(boxes: list[Box3D], camera: PinholeCamera, ground_y: float = CAMERA_HEIGHT, far: float = FAR_DEPTH) -> FrameRender:
    """Depth and instance map of one frame; ``ground_y`` is the road's height in the camera frame."""
    rays_y = camera.rays[:, 0, 1]
    with np.errstate(divide="ignore"):
        ground_rows = np.where(rays_y > 1e-9, ground_y / np.maximum(rays_y, 1e-9), np.inf)
    depth = np.broadcast_to(np.minimum(ground_rows, far)[:, None], (camera.height, camera.width)).copy()
    instance = np.full(depth.shape, -1, np.int16)
    n = len(boxes)
    full_area = np.zeros(n, np.int64)
    box2d = np.zeros((n, 4))
    truncation = np.ones(n)
    for k, box in enumerate(boxes):
        crop = image_crop(box, camera)
        if crop is None:
            continue
        u0, v0, u1, v1, truncation[k] = crop
        t = box_depth_in_crop(box, camera, crop)
        hit = np.isfinite(t)
        if not hit.any():
            continue
        full_area[k] = int(hit.sum())
        cols, rows = np.flatnonzero(hit.any(0)), np.flatnonzero(hit.any(1))
        box2d[k] = (u0 + cols[0], v0 + rows[0], u0 + cols[-1] + 1, v0 + rows[-1] + 1)
        region = depth[v0:v1, u0:u1]
        nearer = t < region
        region[nearer] = t[nearer]
        instance[v0:v1, u0:u1][nearer] = -1 if box.is_background else k
    visible = np.bincount(instance[instance >= 0].ravel(), minlength=n)[:n] if n else np.zeros(0, np.int64)
    return FrameRender(depth.astype(np.float32), instance, full_area, visible, box2d, truncation)


def _rigid_flow(depth, a, b, Q, q, camera, u0, v0):
    """Flow of the pixels of a crop whose 3D points move by ``X -> Q X + q``.

    The crop's points are ``z (a_u, b_v, 1)``, so ``Q X`` separates into column
    and row terms; returns ``(flow (h, w, 2), in_front (h, w))``.
    """
    moved = [depth * (Q[i, 0] * a[None, :] + Q[i, 1] * b[:, None] + Q[i, 2]) + q[i] for i in range(3)]
    in_front = moved[2] > _NEAR
    z = np.where(in_front, moved[2], 1.0)
    cols = np.arange(u0, u0 + depth.shape[1], dtype=np.float32)[None, :]
    rows = np.arange(v0, v0 + depth.shape[0], dtype=np.float32)[:, None]
    du = camera.fx * moved[0] / z + camera.cx - cols
    dv = camera.fy * moved[1] / z + camera.cy - rows
    return np.stack([du, dv], -1), in_front


def scene_flow(
    render: FrameRender,
    boxes: list[Box3D],
    boxes_next: list[Box3D],
    camera: PinholeCamera,
    T_world_cam: np.ndarray,
    T_world_cam_next: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Exact optical flow from this frame to another: ``(flow (h, w, 2), valid (h, w))``.

    Object pixels move with their box (matched by track id in ``boxes_next``;
    invalid where the object is gone); the rest is static in the world.
    Every pixel's 3D point moves rigidly, ``X -> Q X + q``: the camera motion
    for the background, ``R' R^T (X - c) + c'`` for a box moving from pose
    (R, c) to (R', c').
    """
    depth = render.depth.astype(np.float64)
    a, b = camera.rays[0, :, 0], camera.rays[:, 0, 1]
    T_rel = np.linalg.solve(T_world_cam_next, T_world_cam)  # this camera -> next camera
    flow, valid = _rigid_flow(depth, a, b, T_rel[:3, :3], T_rel[:3, 3], camera, 0, 0)
    by_track = {bx.track_id: bx for bx in boxes_next if bx.track_id >= 0}
    for k, box in enumerate(boxes):
        if box.is_background or render.visible_area[k] == 0:
            continue
        u0, v0, u1, v1 = (int(v) for v in render.box2d[k])
        pix = render.instance[v0:v1, u0:u1] == k
        nxt = by_track.get(box.track_id)
        if nxt is None:
            valid[v0:v1, u0:u1][pix] = False
            continue
        Q = nxt.rotation() @ box.rotation().T
        q = np.asarray(nxt.location) - Q @ np.asarray(box.location)
        f, front = _rigid_flow(depth[v0:v1, u0:u1], a[u0:u1], b[v0:v1], Q, q, camera, u0, v0)
        flow[v0:v1, u0:u1][pix] = f[pix]
        valid[v0:v1, u0:u1][pix] = front[pix]
    return np.where(valid[..., None], flow, 0.0).astype(np.float32), valid
