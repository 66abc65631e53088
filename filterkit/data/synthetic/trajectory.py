"""Motion along a path: speed profiles with curves and stops, and the camera's poses.

A vehicle drives at a cruise speed, slows down for curves so that its lateral acceleration stays below a limit
(it looks ahead as far as it needs to brake), stands still in given time windows, and reaches its target speed with
a proportional controller whose acceleration is bounded and changes with bounded jerk (so the pitch that follows
the acceleration is smooth). For a window it brakes at its largest deceleration, from the moment it needs to be at
rest when the window opens (or at once, when that moment has passed). The camera rides on such a vehicle: its yaw
follows the path, it pitches with the longitudinal acceleration (nose down when braking), rolls with the lateral
acceleration and oscillates a little.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from filterkit.data.synthetic.paths import Path
from filterkit.data.synthetic.primitives import rigid, rotation_x, rotation_z, yaw_matrix

SUBSTEP = 0.01  # seconds of the speed simulation


@dataclass(frozen=True)
class Driving:
    """How a vehicle (or a walker) moves along its path.

    Attributes:
        cruise: speed it keeps on straight stretches (m/s).
        start_speed: speed at time 0.
        stops: ``(start, duration)`` windows (seconds) in which it stands still; it brakes ahead of each.
        lateral_accel: largest lateral acceleration it accepts in curves (m/s^2).
        accel: largest acceleration (m/s^2).
        brake: largest deceleration (m/s^2).
        jerk: largest rate of change of the acceleration (m/s^3).
        wobble: relative amplitude of a slow oscillation of the cruise speed.
        phase: phase of that oscillation (radians).
    """

    cruise: float
    start_speed: float
    stops: tuple[tuple[float, float], ...] = ()
    lateral_accel: float = 2.0
    accel: float = 1.5
    brake: float = 3.5
    jerk: float = 4.0
    wobble: float = 0.0
    phase: float = 0.0


def drive(path: Path, times: np.ndarray, how: Driving) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Arc length, speed and acceleration along ``path`` at ``times``.

    Args:
        path: the path, long enough for the motion (the vehicle stops at its end).
        times: ``(n,)`` increasing times in seconds, from 0.
        how: the driving behaviour.

    Returns:
        ``(n,)`` arc lengths (m), speeds (m/s) and accelerations (m/s^2) at ``times``.
    """
    steps = int(np.ceil(times[-1] / SUBSTEP)) + 1
    s, v, a = np.zeros(steps), np.zeros(steps), np.zeros(steps)
    v[0] = how.start_speed
    wobble = how.cruise * (1.0 + how.wobble * np.sin(2 * np.pi * np.arange(steps) * SUBSTEP / 6.0 + how.phase))
    stopped = np.zeros(steps, bool)
    for t0, duration in how.stops:
        stopped[int(np.ceil(t0 / SUBSTEP)) : int(np.ceil((t0 + duration) / SUBSTEP))] = True
    opens = [int(np.ceil(t0 / SUBSTEP)) for t0, _ in how.stops]
    step_jerk = how.jerk * SUBSTEP
    for k in range(1, steps):
        # time to rest at full braking, the deceleration built up at the jerk limit
        stopping = v[k - 1] / how.brake + how.brake / (2 * how.jerk)
        if stopped[k] or any(0 <= (k0 - k) * SUBSTEP <= stopping for k0 in opens):
            wanted = -how.brake if v[k - 1] > 0 else 0.0
        else:
            target = 0.0
            if s[k - 1] < path.length - 1.0:
                lookahead = v[k - 1] ** 2 / (2 * how.brake) + v[k - 1] + 4.0
                curve = max(path.max_curvature_ahead(s[k - 1], lookahead), 1e-6)
                target = min(wobble[k], (how.lateral_accel / curve) ** 0.5)
            wanted = min(max(2.0 * (target - v[k - 1]), -how.brake), how.accel)
        a[k] = a[k - 1] + min(max(wanted - a[k - 1], -step_jerk), step_jerk)
        v[k] = max(v[k - 1] + a[k] * SUBSTEP, 0.0)
        s[k] = s[k - 1] + 0.5 * (v[k - 1] + v[k]) * SUBSTEP
    grid = np.arange(steps) * SUBSTEP
    return np.interp(times, grid, s), np.interp(times, grid, v), np.interp(times, grid, a)


@dataclass(frozen=True)
class Mount:
    """Where the camera sits on its vehicle and how it shakes.

    Attributes:
        height: camera height above the road (m).
        pitch: static pitch (radians, positive looks up).
        pitch_per_accel: pitch per m/s^2 of longitudinal acceleration (braking pitches down).
        roll_per_accel: roll per m/s^2 of lateral acceleration.
        shake: amplitude of the pitch and roll oscillation (radians).
        bounce: amplitude of the height oscillation (m).
        phases: ``(3,)`` phases of the pitch, roll and height oscillations.
    """

    height: float = 1.4
    pitch: float = 0.0
    pitch_per_accel: float = 0.008
    roll_per_accel: float = 0.004
    shake: float = 0.004
    bounce: float = 0.01
    phases: tuple[float, float, float] = (0.0, 1.0, 2.0)


def camera_poses(path: Path, times: np.ndarray, how: Driving, mount: Mount) -> np.ndarray:
    """Camera-to-world poses (OpenCV camera axes) of a camera riding along ``path``.

    Args:
        path: the vehicle's path.
        times: ``(n,)`` frame times in seconds.
        how: the driving behaviour.
        mount: the camera mount.

    Returns:
        ``(n, 4, 4)`` float64 poses ``[Ry(yaw) Rx(pitch) Rz(roll) | c]``.
    """
    s, v, a = drive(path, times, how)
    xz, yaw, kappa = path.at(s)
    p0, p1, p2 = mount.phases
    pitch = mount.pitch + mount.pitch_per_accel * a + mount.shake * np.sin(2 * np.pi * 1.3 * times + p0)
    roll = mount.roll_per_accel * v**2 * kappa + 0.6 * mount.shake * np.sin(2 * np.pi * 0.9 * times + p1)
    height = mount.height + mount.bounce * np.sin(2 * np.pi * 1.7 * times + p2)
    poses = [rigid(yaw_matrix(y) @ rotation_x(p) @ rotation_z(r), np.array([x, -h, z]))
             for (x, z), y, p, r, h in zip(xz, yaw, pitch, roll, height)]
    return np.stack(poses)
