"""Reference timing: filterpy's CubatureKalmanFilter on sideslip's 3-DOF
single-track model (SPEC §1-2), same defaults as the Rust tracker.

Not part of CI. Run by hand:
    python3 -m venv /tmp/fpy && /tmp/fpy/bin/pip install filterpy numpy scipy
    /tmp/fpy/bin/python estimator/benches/filterpy_ckf.py
It prints microseconds per predict+update step.
"""
import math
import time

import numpy as np
from filterpy.kalman import CubatureKalmanFilter

M, IZ, A, B, CF, CR = 1500.0, 2500.0, 1.2, 1.6, 100_000.0, 120_000.0
DT = 0.01
controls = {"steer": 0.0, "ax": 0.0}


def derivative(x, steer, ax):
    r, beta, u = x
    u = max(u, 1.0)
    front = -CF * (beta + A * r / u - steer)
    rear = -CR * (beta - B * r / u)
    return np.array([(A * front - B * rear) / IZ, (front + rear) / (M * u) - r, ax + u * math.tan(beta) * r])


def fx(x, dt):
    return x + derivative(x, controls["steer"], controls["ax"]) * dt


def hx(x):
    r, beta, u = x
    ue = max(u, 1.0)
    front = -CF * (beta + A * r / ue - controls["steer"])
    rear = -CR * (beta - B * r / ue)
    return np.array([r, (front + rear) / M, u])


def main(steps=20_000):
    ckf = CubatureKalmanFilter(dim_x=3, dim_z=3, dt=DT, hx=hx, fx=fx)
    ckf.x = np.array([0.0, 0.0, 20.0])
    ckf.P = np.diag([1e-4, 2.5e-3, 1e-2])
    ckf.Q = np.diag([2.5e-3, 1e-4, 1e-2]) * DT
    ckf.R = np.diag([0.005**2, 0.05**2, 0.05**2])
    rng = np.random.default_rng(1)
    # filterpy keeps x and z as columns.
    zs = [(np.array([0.05, 1.0, 20.0]) + rng.normal(0, 0.01, 3)).reshape(3, 1) for _ in range(steps)]
    start = time.perf_counter()
    for k, z in enumerate(zs):
        controls["steer"] = 0.04 * math.sin(2 * math.pi * 0.4 * k * DT)
        ckf.predict()
        ckf.update(z)
    elapsed = time.perf_counter() - start
    print(f"filterpy CubatureKalmanFilter: {elapsed / steps * 1e6:.1f} us per predict+update ({steps} steps)")


if __name__ == "__main__":
    main()
