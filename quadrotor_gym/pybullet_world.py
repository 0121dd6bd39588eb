"""The PyBullet side of ``QuadrotorObstacle-v0``, for one vehicle or N in one world.

The single env (`quadrotor_gym.obstacle_env.QuadrotorObstacleEnv`, a batch of one) and the
PyBullet vector env (`quadrotor_gym.vector_env.PyBulletVectorEnv`) build, fly, read and sense
their vehicles with these functions, so that a vehicle is flown with the same floating-point
operations in both: the world (`build_course`, `add_vehicle`), the start (`place_vehicles`),
one control step of rotor forces (`Rotors`), the state as Bullet holds it (`body_state`,
`read_states`), the laser (`cast_rays`: PyBullet's ``rayTestBatch``, on the beams
`quadrotor_gym.laser.BeamFan` gives; `cast_laser` for N vehicles) and the contacts
(`contact_codes`). The rules that judge
what these return are `quadrotor_gym.rules`'. PyBullet's calls in the hot loops take positional
arguments: it parses them faster than keywords.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import pybullet as pb

from quadrotor_gym.laser import BeamFan
from quadrotor_gym.onboard_control import AttitudeController, VelocityController
from quadrotor_gym.params import QuadrotorParams
from quadrotor_gym.rules import GROUND, OBSTACLE, OBSTACLE_HEIGHT

PHYSICS_HZ = 240
# Collision filter groups (explicit: PyBullet puts static bodies in group 2 by default). The
# vehicles collide with the world; laser rays test the world group only, never a vehicle.
WORLD_GROUP, VEHICLE_GROUP = 0b0100, 0b1000
# The most laser beams: PyBullet's rayTestBatch refuses more rays than
# MAX_RAY_INTERSECTION_BATCH_SIZE (16384) in one call and, at exactly that many, returns one hit
# fewer (PyBullet 3.2.7); so 16383.
MAX_BEAMS: int = pb.MAX_RAY_INTERSECTION_BATCH_SIZE - 1


def body_state(client: int, body: int) -> tuple[list[float], Sequence[float], Sequence[float]]:
    """A vehicle's 12-dim state as PyBullet holds it, as Python floats.

    Every state either env reads comes from here (at every physics step in the attitude and
    velocity modes, for the onboard loop), so both get the same floats.

    Args:
        client: the PyBullet client.
        body: the vehicle's body id.

    Returns:
        The state (12 floats, `quadrotor_gym.dynamics` convention: position, ZYX Euler angles,
        world velocity, body rates), Bullet's quaternion (x, y, z, w) and the row-major
        body-to-world rotation matrix (9 floats). The body rates are the world rates turned
        into the body frame, inlined.
    """
    position, quaternion = pb.getBasePositionAndOrientation(body, client)
    velocity, (wx, wy, wz) = pb.getBaseVelocity(body, client)
    r = pb.getMatrixFromQuaternion(quaternion)
    state = [*position, *pb.getEulerFromQuaternion(quaternion), *velocity,
             r[0] * wx + r[3] * wy + r[6] * wz, r[1] * wx + r[4] * wy + r[7] * wz,
             r[2] * wx + r[5] * wy + r[8] * wz]
    return state, quaternion, r


def read_states(client: int,
                bodies: Sequence[int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`body_state` of several vehicles, as arrays.

    Args:
        client: the PyBullet client.
        bodies: (k,) the vehicles' body ids.

    Returns:
        ``(states (k, 12), quaternions (k, 4), rotations (k, 9))``, views of one array;
        rows may be non-finite where the physics overflowed.
    """
    reads = [body_state(client, body) for body in bodies]
    rows = np.array([[*state, *quaternion, *rotation] for state, quaternion, rotation in reads])
    rows = rows.reshape(len(bodies), 25)
    return rows[:, 0:12], rows[:, 12:16], rows[:, 16:25]


def build_course(client: int, obstacles: Sequence[tuple[float, float, float]],
                 gravity: float) -> tuple[int, list[int]]:
    """Set up a PyBullet world for the course: physics settings, the ground and the cylinders.

    Args:
        client: the PyBullet client, freshly connected.
        obstacles: ``(x, y, radius)`` per cylinder, m.
        gravity: gravitational acceleration, m/s^2.

    Returns:
        The ground's body id and the cylinders' body ids, all in the world collision group.
    """
    pb.setGravity(0, 0, -gravity, physicsClientId=client)
    pb.setPhysicsEngineParameter(fixedTimeStep=1.0 / PHYSICS_HZ, numSubSteps=0,
                                 deterministicOverlappingPairs=1, physicsClientId=client)
    ground_shape = pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=client)
    ground_visual = pb.createVisualShape(pb.GEOM_BOX, halfExtents=[30, 30, 0.01],
                                         rgbaColor=[0.85, 0.85, 0.8, 1], physicsClientId=client)
    ground = pb.createMultiBody(0, ground_shape, ground_visual, basePosition=[0, 0, 0],
                                physicsClientId=client)
    pb.setCollisionFilterGroupMask(ground, -1, WORLD_GROUP, -1, physicsClientId=client)
    obstacle_ids = []
    for x, y, radius in obstacles:
        shape = pb.createCollisionShape(pb.GEOM_CYLINDER, radius=radius,
                                        height=OBSTACLE_HEIGHT, physicsClientId=client)
        visual = pb.createVisualShape(pb.GEOM_CYLINDER, radius=radius, length=OBSTACLE_HEIGHT,
                                      rgbaColor=[0.8, 0.3, 0.2, 1], physicsClientId=client)
        body = pb.createMultiBody(0, shape, visual, basePosition=[x, y, OBSTACLE_HEIGHT / 2],
                                  physicsClientId=client)
        pb.setCollisionFilterGroupMask(body, -1, WORLD_GROUP, -1, physicsClientId=client)
        obstacle_ids.append(body)
    return ground, obstacle_ids


def add_vehicle(client: int, params: QuadrotorParams, altitude: float) -> int:
    """Add one vehicle to a world `build_course` set up.

    The vehicle is a flat cylinder (``collision_radius``, ``collision_height``) with the
    vehicle's mass and inertia, no damping, never asleep, in the vehicle collision group: it
    collides with the world group only, so vehicles in one world never touch each other, and
    laser rays that test the world group never see a vehicle.

    Args:
        client: the PyBullet client.
        params: the vehicle's parameters.
        altitude: the height it is created at, m (reset moves it).

    Returns:
        Its body id.
    """
    p = params
    body_shape = pb.createCollisionShape(pb.GEOM_CYLINDER, radius=p.collision_radius,
                                         height=p.collision_height, physicsClientId=client)
    body_visual = pb.createVisualShape(pb.GEOM_CYLINDER, radius=p.collision_radius,
                                       length=p.collision_height, rgbaColor=[0.2, 0.3, 0.8, 1],
                                       physicsClientId=client)
    body = pb.createMultiBody(p.mass, body_shape, body_visual, basePosition=[0, 0, altitude],
                              physicsClientId=client)
    pb.setCollisionFilterGroupMask(body, -1, VEHICLE_GROUP, WORLD_GROUP, physicsClientId=client)
    pb.changeDynamics(body, -1, localInertiaDiagonal=list(p.inertia), linearDamping=0.0,
                      angularDamping=0.0, activationState=pb.ACTIVATION_STATE_DISABLE_SLEEPING,
                      physicsClientId=client)
    return body


def place_vehicles(client: int, bodies: Sequence[int], states: np.ndarray) -> None:
    """Put vehicles at exact states: pose from the Euler angles, velocities, body rates.

    Args:
        client: the PyBullet client.
        bodies: (k,) the vehicles' body ids.
        states: (k, 12) their states (`quadrotor_gym.dynamics` convention).
    """
    for body, state in zip(bodies, states, strict=True):
        quaternion = pb.getQuaternionFromEuler(state[3:6].tolist())
        rotation = np.array(pb.getMatrixFromQuaternion(quaternion)).reshape(3, 3)
        pb.resetBasePositionAndOrientation(body, state[0:3].tolist(), quaternion,
                                           physicsClientId=client)
        pb.resetBaseVelocity(body, state[6:9].tolist(), (rotation @ state[9:12]).tolist(),
                             physicsClientId=client)


class Rotors:
    """The rotors of vehicles in one PyBullet world, flown over one control step.

    Before each physics step (Bullet clears external forces after every step) each vehicle
    gets its four thrusts at its rotor positions and the rotors' drag torque at its body (summed
    from 0.0 in the rotors' order); one ``stepSimulation`` then steps the whole world. In the
    rotor mode the thrusts are held over the control step; in the attitude and velocity modes
    the onboard loop (the controller's `hold`, on Python floats) computes them at every
    physics step from the state just read (`body_state`).

    Args:
        params: the vehicles' parameters.
        controller: the onboard loop, or None for the rotor mode.
        substeps: physics steps per control step.
    """

    def __init__(self, params: QuadrotorParams,
                 controller: AttitudeController | VelocityController | None,
                 substeps: int) -> None:
        self._positions = [list(r) for r in params.rotor_positions]
        self._yaw_mixer = params.mixer[2].tolist()
        self._half_max_thrust = 0.5 * params.max_thrust
        self._controller, self._substeps = controller, substeps

    def fly(self, client: int, bodies: Sequence[int], actions: Sequence[Sequence[float]],
            states: Sequence[Sequence[float]]) -> None:
        """One control step of the world: ``substeps`` physics steps, the forces before each.

        On Python floats (the single env's; the arithmetic per vehicle is a few operations).

        Args:
            client: the PyBullet client.
            bodies: (k,) the vehicles to fly (others in the world get no forces); may be
                empty (the world steps anyway).
            actions: k actions of 4 floats, clipped to [-1, 1].
            states: their k current states of 12 floats (as `body_state` read them), for the
                onboard loop's first physics step.
        """
        cid, frame = client, pb.LINK_FRAME
        force, torque, simulate = pb.applyExternalForce, pb.applyExternalTorque, pb.stepSimulation
        p0, p1, p2, p3 = self._positions
        m0, m1, m2, m3 = self._yaw_mixer
        if self._controller is None:  # thrusts, and so the wrenches, held over the control step
            half = self._half_max_thrust
            thrusts = [[(a + 1.0) * half for a in action] for action in actions]
            wrenches = [([0.0, 0.0, t0], [0.0, 0.0, t1], [0.0, 0.0, t2], [0.0, 0.0, t3],
                         [0.0, 0.0, 0.0 + m0 * t0 + m1 * t1 + m2 * t2 + m3 * t3])
                        for t0, t1, t2, t3 in thrusts]
            held = list(zip(bodies, wrenches, strict=True))
            for _ in range(self._substeps):
                for body, (f0, f1, f2, f3, drag) in held:
                    force(body, -1, f0, p0, frame, cid)
                    force(body, -1, f1, p1, frame, cid)
                    force(body, -1, f2, p2, frame, cid)
                    force(body, -1, f3, p3, frame, cid)
                    torque(body, -1, drag, frame, cid)
                simulate(cid)
            return
        # Each vehicle's loop, and its state at the first physics step; at the others it reads
        # the state just before its forces (forces on other bodies move no body until the step).
        flown = list(zip(bodies, [self._controller.hold(u) for u in actions], states,
                         strict=True))
        for substep in range(self._substeps):
            for body, loop, first in flown:
                t0, t1, t2, t3 = loop(body_state(cid, body)[0] if substep else first)
                force(body, -1, [0.0, 0.0, t0], p0, frame, cid)
                force(body, -1, [0.0, 0.0, t1], p1, frame, cid)
                force(body, -1, [0.0, 0.0, t2], p2, frame, cid)
                force(body, -1, [0.0, 0.0, t3], p3, frame, cid)
                torque(body, -1, [0.0, 0.0, 0.0 + m0 * t0 + m1 * t1 + m2 * t2 + m3 * t3], frame,
                       cid)
            simulate(cid)


def cast_rays(client: int, starts: Sequence[Sequence[float]],
              ends: Sequence[Sequence[float]]) -> list[float]:
    """PyBullet's ray test of the world group, in batches of at most `MAX_BEAMS` rays.

    Args:
        client: the PyBullet client.
        starts: (n, 3) the rays' starts, m.
        ends: (n, 3) their ends, m.

    Returns:
        n hit fractions along the rays (1 for a miss).
    """
    if len(starts) <= MAX_BEAMS:  # one call (a single env's beams always)
        hits = pb.rayTestBatch(starts, ends, collisionFilterMask=WORLD_GROUP,
                               physicsClientId=client)
        return [hit[2] for hit in hits]
    fractions: list[float] = []
    for first in range(0, len(starts), MAX_BEAMS):
        fractions += cast_rays(client, starts[first:first + MAX_BEAMS],
                               ends[first:first + MAX_BEAMS])
    return fractions


def cast_laser(client: int, fan: BeamFan, states: np.ndarray,
               obstacles: list[tuple[float, float, float]], laser_range: float) -> np.ndarray:
    """Raw laser distances of vehicles at ``states``, by PyBullet's ray test (`cast_rays`).

    The beams start at each vehicle's centre (a vehicle's own body is left out of the ray test
    by its collision group) and end at `BeamFan.ends`. Only those `BeamFan.to_cast` keeps are
    cast; the others are misses: the same distances as casting them all (as the single env
    does), for fewer rays.

    Args:
        client: the PyBullet client.
        fan: the beams.
        states: (k, 12) the vehicles' states.
        obstacles: ``(x, y, radius)`` per cylinder, m.
        laser_range: the beams' length, m.

    Returns:
        (k, n_beams) distances in m, ``laser_range`` where nothing is hit (a new array).
    """
    ends = fan.ends(states, laser_range)
    distances = np.full(ends.shape[0:2], laser_range)
    rows, beams = np.nonzero(fan.to_cast(states, ends, obstacles))
    if len(rows):
        fractions = cast_rays(client, states[rows, 0:3].tolist(), ends[rows, beams].tolist())
        distances[rows, beams] = laser_range * np.array(fractions)  # a miss has fraction 1
    return distances


def contact_codes(points: Sequence[Any], vehicles: dict[int, int], ground: int,
                  n: int) -> list[int]:
    """Each vehicle's first contact, as a crash code: `GROUND`, `OBSTACLE` (a cylinder) or 0.

    Args:
        points: PyBullet's contact points (``getContactPoints``), in its order.
        vehicles: the vehicles' row of each vehicle body id.
        ground: the ground's body id.
        n: the number of vehicles.

    Returns:
        n codes of `quadrotor_gym.rules.CRASH_REASONS`.
    """
    codes = [0] * n
    for point in points:
        body_a, body_b = point[1], point[2]
        if body_a in vehicles:
            vehicle, other = vehicles[body_a], body_b
        elif body_b in vehicles:
            vehicle, other = vehicles[body_b], body_a
        else:  # no vehicle in this pair
            continue
        if not codes[vehicle]:
            codes[vehicle] = GROUND if other == ground else OBSTACLE
    return codes
