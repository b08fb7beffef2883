"""Laws for ``law:=python:law_examples.<name>`` in the tests (the test folder
is on sys.path): well-behaved, hanging on demand, and broken in the ways a
user's law can be."""

import math
import sys
import threading
import time

# set to hold every call of ``steady`` until it is cleared again
HANG = threading.Event()


def steady(obs) -> float:
    """Turn towards the current waypoint (an action in [-1, 1]); blocks
    while HANG is set (a law that hangs, e.g. a solver that never returns)."""
    while HANG.is_set():
        time.sleep(0.01)
    return max(-1.0, min(1.0, math.atan2(float(obs[1]), float(obs[0])) / (math.pi / 2)))


def string(obs):
    return "0.5"


def boolean(obs):
    return True


def exits(obs):
    sys.exit(3)


def interrupts(obs):
    raise KeyboardInterrupt
