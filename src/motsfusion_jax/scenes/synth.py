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

The crowd (`synth_crowd`) is a street of pedestrians seen from a car crawling
at 2.5 m/s: groups crossing the road in both directions through each other,
pairs and threes walking beside each other on both pavements, all at 5 to 45 m,
behind a row of parked cars.  Walkers in a group differ a little in speed, so
they overtake each other and hide each other for a frame to a few dozen
(``generator/NAME.json`` lists each full-occlusion gap).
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


def ego_pose(t: int, speed: float = 1.0, weave: float = 0.6) -> np.ndarray:
    """Camera-to-world pose of the ego camera at frame t."""
    period = 150.0
    x = weave * np.sin(2 * np.pi * t / period)
    z = speed * t
    yaw = np.arctan2(weave * 2 * np.pi / period * np.cos(2 * np.pi * t / period), speed)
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

    _buildings(movers, length, j)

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


#: the crowd's ego speed (m per frame) and weave (m)
CROWD_EGO = (0.25, 0.2)


def _buildings(movers: list[Mover], length: float, j) -> None:
    """Static background geometry on both sides of the street."""
    for side_x in (10.5, -16.0):
        z = -5.0
        while z < length + 40:
            w = 18.0 + abs(j(4.0))
            movers.append(Mover(-1, "Building", (9.0 + abs(j(3.0)), 6.0, w), _static(side_x, z + w / 2, 0.0)))
            z += w + 4.0 + abs(j(2.0))


def _group(movers: list[Mover], ids, rng, size: int, x0: float, z0: float, vx: float, vz: float, start: int = 0,
           spread: float = 0.06, stagger: float = 0.8) -> list[int]:
    """``size`` walkers starting together at (x0, z0) with velocity (vx, vz) m per frame, 0.8 m apart beside
    each other, up to ``stagger`` m ahead or behind, and up to ``spread`` off the group's speed (so they
    overtake and hide each other)."""
    across = np.array([vz, -vx]) / np.hypot(vx, vz)  # beside each other
    along = np.array([vx, vz]) / np.hypot(vx, vz)  # one behind another
    out = []
    for k in range(size):
        off = across * (0.8 * k + rng.uniform(-0.15, 0.15)) + along * rng.uniform(-stagger, stagger)
        scale = 1.0 + rng.uniform(-spread, spread)
        out.append(next(ids))
        movers.append(Mover(out[-1], "Pedestrian", PED_DIMS,
                            _straight(x0 + off[0], z0 + off[1], vx * scale, vz * scale, start=start)))
    return out


def crowd_movers(num_frames: int, rng: np.random.Generator) -> tuple[list[Mover], dict[int, set[int]]]:
    """The crowd's objects and the scripted detector drop-outs (`synth_crowd`)."""
    movers: list[Mover] = []
    ids = iter(range(1, 999))
    j = lambda scale: float(rng.normal(scale=scale))
    speed = CROWD_EGO[0]
    length = speed * num_frames + 60.0

    # a few parked cars on the right kerb hide the walkers behind them up to the head
    z = 6.0 + j(1.0)
    while z < length:
        if rng.uniform() < 0.4:
            movers.append(Mover(next(ids), "Car", CAR_DIMS, _static(3.7 + j(0.1), z, j(0.03))))
        z += CAR_DIMS[2] + 3.0 + abs(j(2.0))

    # groups crossing the road, in both directions, through each other, every ~50 frames, 15 to 35 m ahead
    walkers = []
    for start in range(0, max(num_frames - 30, 1), 50):
        z_cross = speed * start + 25.0 + rng.uniform(-8.0, 10.0)
        v = 0.13 + j(0.01)
        walkers += _group(movers, ids, rng, int(rng.integers(3, 6)), 6.5, z_cross, -v, 0.0, start=start, spread=0.12, stagger=2.0)
        walkers += _group(movers, ids, rng, int(rng.integers(2, 5)), -9.0, z_cross + rng.uniform(0.5, 2.5), v * 0.95, 0.0,
                          start=start + int(rng.integers(0, 15)), spread=0.12, stagger=2.0)
    # pavements: pairs and threes walking beside each other, towards the car and away from it, appearing
    # at most 45 m ahead
    for x0 in (5.6, -9.0):
        z = 8.0 + rng.uniform(0.0, 6.0)
        while z < speed * num_frames + 45.0:
            start = max(0, int(np.ceil((z - 45.0) / speed)))
            v = (0.12 + j(0.01)) * (1 if rng.uniform() < 0.5 else -1)
            walkers += _group(movers, ids, rng, int(rng.integers(2, 4)), x0, z, 0.0, v, start=start, spread=0.04)
            z += 9.0 + rng.uniform(0.0, 8.0)
    _buildings(movers, length, j)

    # scripted detector drop-outs: every fifth walker vanishes for 2 to 4 frames
    forced: dict[int, set[int]] = {}
    for i, w in enumerate(walkers[::5]):
        start = int(rng.integers(0, max(num_frames - 4, 1)))
        for t in range(start, min(start + 2 + i % 3, num_frames)):
            forced.setdefault(t, set()).add(w)
    return movers, forced


def _scene(movers: list[Mover], forced: dict[int, set[int]], poses: np.ndarray, name: str) -> Scene:
    """The scene of ``movers`` seen from the camera-to-world ``poses`` (re-based on the first frame)."""
    num_frames = len(poses)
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


def _check_frames(num_frames: int) -> None:
    if num_frames < 2:
        raise ValueError(f"num_frames must be at least 2, got {num_frames}")


def synth_street(*, seed: int = 0, num_frames: int = 100, name: str = "synth") -> Scene:
    """The procedural street scene (deterministic for a seed)."""
    _check_frames(num_frames)
    movers, forced = street_movers(num_frames, np.random.default_rng(seed))
    return _scene(movers, forced, np.stack([ego_pose(t) for t in range(num_frames)]), name)


def synth_crowd(*, seed: int = 0, num_frames: int = 150, name: str = "crowd") -> Scene:
    """The crowd: groups of pedestrians crossing and walking beside each other (deterministic for a seed)."""
    _check_frames(num_frames)
    movers, forced = crowd_movers(num_frames, np.random.default_rng(seed))
    return _scene(movers, forced, np.stack([ego_pose(t, *CROWD_EGO) for t in range(num_frames)]), name)


#: the built-in scenarios by name (``synth --scenario``)
SCENARIOS = {"street": synth_street, "crowd": synth_crowd}
