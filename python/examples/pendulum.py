"""The pendulum swing-up of ttpi's SYSTEMS.md, in numpy, served to ttpi.

    python examples/pendulum.py [--connect tcp/127.0.0.1:7447]
    ttpi train external --spec examples/pendulum.json      # in another shell

Same dynamics, reward and success test as ttpi's built-in `pendulum`, written in the same
order of operations, so the trained value function matches the built-in one.
"""

import argparse
import os

import numpy as np

from ttpi_external import serve

DT, M, L, G, B = 0.01, 1.0, 1.0, 9.81, 0.01
TAU_MAX = 0.25 * M * G * L
HORIZON, HOLD, E_TOL = 1000, 100, 0.1


def wrap(theta):
    """Angle into [-pi, pi)."""
    y = np.mod(theta + np.pi, 2.0 * np.pi) - np.pi
    return np.where(y >= np.pi, -np.pi, y)


def upright_error(theta, theta_next):
    return (np.abs(np.abs(wrap(theta)) - np.pi) + np.abs(np.abs(wrap(theta_next)) - np.pi)) / 2.0


def step(states, actions):
    theta, omega, tau = states[:, 0], states[:, 1], actions[:, 0]
    omega_dot = tau - M * G * L * np.sin(theta) - B * omega
    theta_n = wrap(theta + DT * omega)
    next_states = np.stack([theta_n, omega + DT * omega_dot], axis=1)
    e = upright_error(theta, theta_n)
    u = tau / TAU_MAX
    reward = -((1.0 / 1.1) * (e / 0.1) ** 2 + (0.1 / 1.1) * u * u) * DT
    return next_states, reward


def success(states, actions):
    """Upright (e <= 0.1) on every transition of the last second of the full horizon."""
    e = upright_error(states[:-1, 0], states[1:, 0])
    return len(actions) >= HORIZON and bool(np.all(e[-HOLD:] <= E_TOL))


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--connect", action="append", help="zenoh endpoint (default tcp/127.0.0.1:7447)")
    p.add_argument("--listen", action="append", default=[])
    p.add_argument("--spec", default=os.path.join(os.path.dirname(__file__), "pendulum.json"))
    a = p.parse_args()
    serve(a.spec, step, success, connect=a.connect or ["tcp/127.0.0.1:7447"], listen=a.listen)
