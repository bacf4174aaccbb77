"""A dynamics process that goes wrong on purpose, for ttpi's tests.

    python faulty.py MODE SPEC ENDPOINT

MODE: nan (row 3 of the 3rd call is NaN), raise (the 2nd call raises), always (every call
from the 2nd on raises), shape (the 2nd call returns one row too few), hang (the 2nd call
sleeps 30 s). Otherwise a pendulum.
"""

import sys
import time

import numpy as np

sys.path.insert(0, __file__.rsplit("/", 2)[0] + "/examples")
import pendulum  # noqa: E402
from ttpi_external import serve  # noqa: E402

mode, spec, endpoint = sys.argv[1:4]
calls = [0]


def step(states, actions):
    calls[0] += 1
    nxt, rew = pendulum.step(states, actions)
    k = calls[0]
    if mode == "nan" and k == 3:
        nxt[3, 1] = np.nan
    if (mode == "raise" and k == 2) or (mode == "always" and k >= 2):
        raise ValueError("boom in the user's step")
    if mode == "shape" and k == 2:
        return nxt[:-1], rew[:-1]
    if mode == "hang" and k == 2:
        time.sleep(30)
    return nxt, rew


serve(spec, step, pendulum.success, connect=[endpoint])
