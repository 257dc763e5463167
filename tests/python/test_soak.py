"""Memory over many resets of the vector env (the path a long training run takes)."""
import numpy as np

from bge._bge import NativeVectorEnv


def rss_kib() -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    raise RuntimeError("no VmRSS in /proc/self/status")


def test_vector_env_memory_stays_flat_over_100k_resets():
    # 8 envs of one-step episodes without no-ops, autoreset in the same step: every step
    # call ends and resets all 8. 10,000 episodes, then 90,000 more.
    vec = NativeVectorEnv(8, "levels/exp3.ron", {"max_timesteps": 1, "noops": 0}, autoreset="same_step", threads=1)
    vec.reset(0)
    actions = np.zeros(8, dtype=np.int64)

    def episodes(n):
        for _ in range(n // 8):
            vec.step(actions)

    episodes(10_000)
    after_10k = rss_kib()
    episodes(90_000)
    after_100k = rss_kib()
    growth = after_100k - after_10k
    assert growth < 16 * 1024, f"resident set grew {growth} KiB from 10,000 to 100,000 episodes ({after_10k} -> {after_100k})"
