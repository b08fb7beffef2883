"""Steps per second of the learning environment (one step = one odometry
message at 25 Hz of simulated time, 40 ms), single and vectorised (in one
process, and in worker processes), with the aim policy.
Run: python benchmarks/bench_learning.py [steps]"""

import sys
import time

import numpy as np

from mml_field_controller.learning import SwimmerTrackEnv, make_vector_env
from mml_field_controller.policy import aim_policy


def main(steps: int = 1500) -> None:
    env = SwimmerTrackEnv()
    obs, _ = env.reset(seed=0)
    t0 = time.perf_counter()
    for _ in range(steps):
        obs, r, term, trunc, _ = env.step(np.array([aim_policy(obs)], dtype=np.float32))
        if term or trunc:
            obs, _ = env.reset()
    dt = time.perf_counter() - t0
    print(f"single env: {steps / dt:.0f} steps/s ({steps * 0.04 / dt:.1f} simulated s per s)")
    for n, asyn in ((2, False), (4, False), (2, True), (4, True)):
        venv = make_vector_env(n, asynchronous=asyn)
        obs, _ = venv.reset(seed=0)
        venv.step(np.zeros((n, 1), dtype=np.float32))     # the workers are up
        t0 = time.perf_counter()
        k = steps // n
        for _ in range(k):
            act = np.array([[aim_policy(o)] for o in obs], dtype=np.float32)
            obs, *_ = venv.step(act)
        dt = time.perf_counter() - t0
        kind = "AsyncVectorEnv, a process each" if asyn else "SyncVectorEnv"
        print(f"{n} envs ({kind}): {k * n / dt:.0f} env steps/s")
        venv.close()

if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 1500)
