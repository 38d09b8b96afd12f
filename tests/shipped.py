"""The shipped FMUs and scenarios, and the equations of the shipped plants written
independently in Python: the oracles the FMUs are compared with. Tests import this module;
fixtures live in conftest.py."""
from __future__ import annotations

from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
FMUS = ROOT / "fmus"
SCENARIOS = ROOT / "scenarios"


def two_state(x, u, th=(-1.0, 1.0, -0.5, -0.5)):
    c = np.cos(2 * x[0]) + 2
    return np.array([th[0] * x[0] + th[1] * x[1],
                     th[2] * x[0] + th[3] * x[1] * (1 - c ** 2) + c * u[0]])


def robot(x, u, p1=3.473, p2=0.196, p3=0.242, fd=(5.3, 1.1), fs=(8.45, 2.35)):
    c2, s2 = np.cos(x[1]), np.sin(x[1])
    M = np.array([[p1 + 2 * p3 * c2, p2 + p3 * c2], [p2 + p3 * c2, p2]])
    Vm = np.array([[-p3 * s2 * x[3], -p3 * s2 * (x[2] + x[3])], [p3 * s2 * x[2], 0.0]])
    qd = x[2:]
    tau = np.asarray(u) - Vm @ qd - np.diag(fd) @ qd - np.diag(fs) @ np.tanh(qd)
    return np.concatenate([qd, np.linalg.solve(M, tau)])


def msd(x, u, m=1.0, c=0.5, k=2.0):
    return np.array([x[1], (-k * x[0] - c * x[1] + u[0]) / m])


def first_order(x, u, a=-1.0, b=1.0):
    return np.array([a * x[0] + b * u[0]])


def dc_motor(x, u, J=0.01, b=0.1, K=0.01, Ra=1.0, La=0.5):
    return np.array([x[1], (-b * x[1] + K * x[2]) / J, (-K * x[1] - Ra * x[2] + u[0]) / La])


# name: (fmu file, python equations, state names, input names, start state)
PLANTS = {
    "two_state": ("two_state.fmu", two_state, ["x1", "x2"], ["u"], [-1.0, -1.0]),
    "two_link_robot": ("two_link_robot.fmu", robot, ["q1", "q2", "dq1", "dq2"], ["u1", "u2"], [1.0, 1.0, 0.0, 0.0]),
    "mass_spring_damper": ("mass_spring_damper.fmu", msd, ["pos", "vel"], ["u"], [1.0, 0.0]),
    "dc_motor": ("dc_motor.fmu", dc_motor, ["angle", "speed", "current"], ["u"], [1.0, 0.0, 0.0]),
    "first_order": ("first_order.fmu", first_order, ["x"], ["u"], [1.0]),
}
