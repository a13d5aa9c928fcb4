"""Toy backends and libraries shared by tests (tests/ is on sys.path through conftest)."""

import numpy as np

from rodexp.interfaces import ShapeLibrary


def toy_shape(r):
    """(20, 2): a straight chain from gripper 0 (r[0], r[1]) to gripper 1 (r[2], r[3])."""
    t = np.linspace(0.0, 1.0, 20)[:, None]
    return (1 - t) * np.asarray(r[:2]) + t * np.asarray(r[2:])


def toy_library(n=600, seed=0):
    rng = np.random.default_rng(seed)
    r = np.array([0.0, 0.0, 0.6, 0.0])
    R = []
    for _ in range(n):
        r = np.clip(r + rng.normal(scale=0.01, size=4), [-0.2, -0.2, 0.4, -0.2],
                    [0.2, 0.2, 0.8, 0.2])
        R.append(r.copy())
    R = np.array(R)
    C = np.array([toy_shape(x) for x in R])
    S = C.reshape(n, -1)[:, [0, 1, -2, -1]]  # toy features: the two end points
    return ShapeLibrary(C=C, R=R, S=S, segment=np.zeros(n, dtype=int),
                        r_start=np.array([0.0, 0.0, 0.6, 0.0]), dof_scale=np.full(4, 0.01))
