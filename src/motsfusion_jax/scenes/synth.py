"""The built-in synthetic street: no data files, seeded and deterministic.

The street is laid out in its own frame (x right, y down, z along the road,
road flat at y = 1.65 m); the poses are re-based so that, as with ORB-SLAM, the
world is the first camera frame.  The ego car drives forward at about 10 m/s (1 m per frame at
10 Hz) with a gentle weave, past

* a lead car in its lane, parked cars and vans on the right kerb,
* a slow truck in the left lane and oncoming cars beyond it, which pass behind
  the truck (long occlusions),
* a car overtaking in the left lane,
* pedestrians on both pavements, some passing behind the parked vans, and one
  crossing the street behind the lead car,
* buildings on both sides,

and the simulated detector is scripted to drop some objects for a few frames.
The seed jitters positions, speeds and gaps; the structure, and so the kinds of
events, stays.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..host.formats.kitti import Calibration
from .render import CAMERA_HEIGHT, Box3D
from .scene import Scene

IMAGE_SIZE = (375, 1242)
CAR_DIMS = (1.53, 1.63, 3.88)  # h, w, l (KITTI means)
VAN_DIMS = (2.2, 1.9, 5.0)
TRUCK_DIMS = (3.2, 2.5, 10.0)
PED_DIMS = (1.76, 0.66, 0.84)

#: A KITTI-like stereo calibration: f = 721 px, 0.54 m baseline, principal point centred.
SYNTH_CALIB = Calibration(
    P2=np.array([[721.0, 0.0, 621.0, 44.0], [0.0, 721.0, 187.0, 0.2], [0.0, 0.0, 1.0, 0.003]]),
    P3=np.array([[721.0, 0.0, 621.0, -345.3], [0.0, 721.0, 187.0, 2.2], [0.0, 0.0, 1.0, 0.003]]),
)

Trajectory = Callable[[int], tuple[float, float, float] | None]  # frame -> (x, z, heading) in the world, or absent


@dataclass(frozen=True)
class Mover:
    track_id: int
    kind: str
    dimensions: tuple[float, float, float]
    trajectory: Trajectory


def _straight(x0, z0, vx, vz, start=0, end=10**9) -> Trajectory:
    heading = float(np.arctan2(vx, vz)) if (vx or vz) else 0.0

    def at(t):
        if not start <= t <= end:
            return None
        return x0 + vx * (t - start), z0 + vz * (t - start), heading

    return at


def _static(x, z, heading=0.0) -> Trajectory:
    return lambda t: (x, z, heading)


def ego_pose(t: int, speed: float = 1.0) -> np.ndarray:
    """Camera-to-world pose of the ego camera at frame t."""
    period = 150.0
    x = 0.6 * np.sin(2 * np.pi * t / period)
    z = speed * t
    yaw = np.arctan2(0.6 * 2 * np.pi / period * np.cos(2 * np.pi * t / period), speed)
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    T[:3, 3] = (x, 0.0, z)
    return T


def street_movers(num_frames: int, rng: np.random.Generator) -> tuple[list[Mover], dict[int, set[int]]]:
    """The objects of the street and the scripted detector drop-outs."""
    movers: list[Mover] = []
    ids = iter(range(1, 999))
    j = lambda scale: float(rng.normal(scale=scale))
    length = num_frames + 80.0

    lead = next(ids)
    movers.append(Mover(lead, "Car", CAR_DIMS, lambda t, a=j(0.3): (0.0 + 0.1 * np.sin(t / 17), 14.0 + t + 2.0 * np.sin(t / 23) + a, 0.0)))

    # right kerb: parked cars, with vans as occluders of the pavement
    z = 10.0 + j(1.0)
    van_every = 3
    k = 0
    while z < length:
        kind = "Van" if k % van_every == 2 else "Car"
        dims = VAN_DIMS if kind == "Van" else CAR_DIMS
        if rng.uniform() > 0.15:  # some gaps
            movers.append(Mover(next(ids), kind, dims, _static(3.7 + j(0.1), z, j(0.03))))
        z += dims[2] + 2.5 + abs(j(1.5))
        k += 1

    # left lane: a slow truck; oncoming cars in the far lane pass behind it
    movers.append(Mover(next(ids), "Truck", TRUCK_DIMS, _straight(-3.6, 24.0 + j(1.0), 0.0, 0.93 + j(0.01))))
    for z0 in (70.0, 95.0, 120.0, 145.0, 170.0, 195.0):
        if z0 - 60 < length + 40:
            movers.append(Mover(next(ids), "Car", CAR_DIMS, _straight(-7.2 + j(0.2), z0 + j(3.0), 0.0, -(0.9 + abs(j(0.1))))))
    # a car overtaking in the left lane once the truck is far enough ahead
    movers.append(Mover(next(ids), "Car", CAR_DIMS, _straight(-3.5, -12.0 + j(1.0), 0.0, 1.25 + abs(j(0.03)))))

    # pedestrians on the right pavement, walking both ways behind the parked row
    for z0, v in ((30.0, 0.12), (55.0, -0.1), (78.0, 0.13), (100.0, -0.12)):
        if z0 < length:
            movers.append(Mover(next(ids), "Pedestrian", PED_DIMS, _straight(6.2 + j(0.2), z0 + j(2.0), 0.0, v + j(0.01))))
    # pedestrians on the left pavement
    for z0, v in ((45.0, 0.11), (90.0, -0.12)):
        if z0 < length:
            movers.append(Mover(next(ids), "Pedestrian", PED_DIMS, _straight(-11.0 + j(0.2), z0 + j(2.0), 0.0, v)))
    # pedestrians crossing the street far ahead of the lead car, passing behind it
    for share in (0.25, 0.6):
        if share * num_frames + 20 < num_frames:
            start = int(num_frames * share)
            z_cross = start + 0.3 * num_frames + 40.0 + j(2.0)
            movers.append(Mover(next(ids), "Pedestrian", PED_DIMS, _straight(4.8, z_cross, -0.14, 0.0, start=start)))

    # buildings (static background geometry)
    for side_x in (10.5, -16.0):
        z = -5.0
        while z < length + 40:
            w = 18.0 + abs(j(4.0))
            movers.append(Mover(-1, "Building", (9.0 + abs(j(3.0)), 6.0, w), _static(side_x, z + w / 2, 0.0)))
            z += w + 4.0 + abs(j(2.0))

    # scripted detector drop-outs: the lead car and two pedestrians vanish for a few frames
    forced: dict[int, set[int]] = {}
    walkers = [m.track_id for m in movers if m.kind == "Pedestrian"][:2]
    for track, start, span in ((lead, int(0.4 * num_frames), 4), *((w, int(0.3 * num_frames) + 9 * i, 3) for i, w in enumerate(walkers))):
        for t in range(start, min(start + span, num_frames)):
            forced.setdefault(t, set()).add(track)
    return movers, forced


def _box_in_camera(m: Mover, state, T_world_cam: np.ndarray) -> Box3D:
    x, z, heading = state
    T_cam_world = np.linalg.inv(T_world_cam)
    loc = T_cam_world[:3, :3] @ np.array([x, CAMERA_HEIGHT, z]) + T_cam_world[:3, 3]
    # the box's length axis points along its heading (sin h, cos h) in the world's (x, z)
    direction = T_cam_world[:3, :3] @ np.array([np.sin(heading), 0.0, np.cos(heading)])
    rotation_y = float(np.arctan2(-direction[2], direction[0]))
    return Box3D(m.track_id, m.kind, m.dimensions, tuple(float(v) for v in loc), rotation_y)


def synth_street(*, seed: int = 0, num_frames: int = 100, name: str = "synth") -> Scene:
    """The procedural street scene (deterministic for a seed)."""
    if num_frames < 2:
        raise ValueError(f"num_frames must be at least 2, got {num_frames}")
    rng = np.random.default_rng(seed)
    movers, forced = street_movers(num_frames, rng)
    poses = np.stack([ego_pose(t) for t in range(num_frames)])
    boxes = []
    for t in range(num_frames):
        frame = []
        for m in movers:
            state = m.trajectory(t)
            if state is not None:
                frame.append(_box_in_camera(m, state, poses[t]))
        boxes.append(frame)
    poses = np.linalg.inv(poses[0]) @ poses  # the world is the first camera frame (boxes are per camera)
    return Scene(
        name=name,
        calib=SYNTH_CALIB,
        image_size=IMAGE_SIZE,
        poses=poses,
        boxes=boxes,
        ground_y=np.full(num_frames, CAMERA_HEIGHT),
        dontcare=[[] for _ in range(num_frames)],
        forced_misses=forced,
    )
