"""A state teacher improved by rollouts: one-step lookahead over a learned state policy.

For every state to label, each action is tried in a scratch copy of the physics (the
bodies restored from the state's snapshot, `NativeVectorEnv.restore`), followed by the state
policy's own greedy choices for `horizon - 1` steps; the action's value is the discounted
reward of that rollout (the level's rewards times `reward_scale`, the scale the policy's
critic was trained on) plus the policy's critic at the rollout's end. The policy's own
action is kept unless another one is better by more than `margin`; otherwise the best one is
taken (policy improvement by rollouts: Bertsekas's rollout algorithm, Tesauro and Galperin
1996). The improved choice is what `bge-distill --teacher-rollouts H` labels a pixel
student with: unlike the privileged expert, it departs from a network's choices only where
they would lose, so it stays close to something a network can imitate. `python -m
research.rollouts` plays it closed-loop (the improvement's ceiling for a student).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ._bge import ACTIONS
from .common import TrainError


# The improver's defaults, one place for every tool that takes them.
HORIZON = 40  # steps each rollout looks ahead: shorter ones stop failures but loop (README)
MARGIN = 0.05  # how much better another action's value must be to replace the policy's
REWARD_SCALE = 0.01  # the scale bge-train --reward-scale gave the committed teacher's critic


def load_state_policy(path: Path, state_len: int):
    """The SB3 PPO/A2C policy of a state model zip, in evaluation mode; raises
    `TrainError` naming the file when it is not one for this state vector."""
    import stable_baselines3 as sb3

    if not path.is_file():
        raise TrainError(f"{path}: no such file")
    for cls in (sb3.PPO, sb3.A2C):
        try:
            model = cls.load(str(path), device="cpu")
            break
        except Exception:  # noqa: BLE001 - try the next algorithm
            continue
    else:
        raise TrainError(f"{path}: not an SB3 PPO or A2C model")
    shape = tuple(model.observation_space.shape)
    if shape != (state_len,):
        raise TrainError(f"{path}: observes {shape}, not this level's state vector ({state_len},)")
    model.policy.set_training_mode(False)
    return model.policy


class RolloutImprover:
    """Labels states with the rollout-improved choice of a state policy (module doc).

    `policy`: an SB3 actor-critic policy over the state vector. The scratch vector env
    holds one environment per action per state labelled at once (`batch` states), state-only, of the
    same level, overrides and curriculum stage as the states come from."""

    def __init__(self, policy, level: str, *, overrides: dict | None = None, curriculum: str = "final",
                 horizon: int = HORIZON, margin: float = MARGIN, gamma: float = 0.99, reward_scale: float = REWARD_SCALE,
                 batch: int = 64, threads: int | None = None):
        from bge._bge import NativeVectorEnv

        if horizon < 1:
            raise ValueError(f"horizon must be at least 1, found {horizon}")
        if batch < 1:
            raise ValueError(f"batch must be at least 1, found {batch}")
        self.policy = policy
        self.horizon, self.margin, self.gamma, self.reward_scale, self.batch = horizon, margin, gamma, reward_scale, batch
        self.scratch = NativeVectorEnv(ACTIONS * batch, level, overrides, curriculum, threads, "next_step")
        self.scratch.set_pixels(False)
        self.scratch.reset(0)  # every slot valid; rows not restored in a batch are stepped and ignored
        self.state_len = self.scratch.state_len
        self.decisions = self.deviations = 0

    def act(self, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The policy's greedy actions and action probabilities (the actor alone)."""
        import torch

        with torch.inference_mode():
            t = torch.from_numpy(np.ascontiguousarray(states, dtype=np.float32))
            probs = self.policy.get_distribution(t).distribution.probs.numpy()
        return probs.argmax(1), probs

    def value(self, states: np.ndarray) -> np.ndarray:
        """The policy's critic values."""
        import torch

        with torch.inference_mode():
            t = torch.from_numpy(np.ascontiguousarray(states, dtype=np.float32))
            return self.policy.predict_values(t)[:, 0].numpy()

    def q_values(self, snapshots: np.ndarray) -> np.ndarray:
        """`[n, ACTIONS]` rollout values of each first action from each snapshot row."""
        n = len(snapshots)
        out = np.empty((n, ACTIONS), np.float32)
        for k in range(0, n, self.batch):
            out[k:k + self.batch] = self._q_batch(snapshots[k:k + self.batch])
        return out

    def _q_batch(self, snaps: np.ndarray) -> np.ndarray:
        env = self.scratch
        m = ACTIONS * len(snaps)
        for i, row in enumerate(snaps):
            for a in range(ACTIONS):
                env.restore(ACTIONS * i + a, row)
        _, rewards, term, trunc, _ = env.buffers()
        q = np.zeros(ACTIONS * self.batch)
        done = np.zeros(ACTIONS * self.batch, bool)
        done[m:] = True  # rows beyond this batch's states: not rollouts
        disc = 1.0
        actions = np.tile(np.arange(ACTIONS, dtype=np.int64), self.batch)
        for _ in range(self.horizon):
            env.step(actions)
            q += np.where(done, 0.0, disc * self.reward_scale * rewards)
            done |= term | trunc
            disc *= self.gamma
            if done.all():
                break
            actions = self.act(env.states())[0].astype(np.int64)
        if not done.all():
            q += np.where(done, 0.0, disc * self.value(env.states()))
        return q[:m].reshape(-1, ACTIONS)

    def improve(self, snapshots: np.ndarray, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(improved actions, the policy's own probabilities) for the given states and their
        snapshot rows: the policy's greedy action unless another is better by `margin`."""
        base, probs = self.act(states)
        q = self.q_values(snapshots)
        best = q.argmax(1)
        rows = np.arange(len(q))
        keep = q[rows, base] >= q[rows, best] - self.margin
        choice = np.where(keep, base, best)
        self.decisions += len(choice)
        self.deviations += int((~keep).sum())
        return choice, probs


def add_args(ap, prefix: str = "", horizon: bool = True) -> None:
    """The improver's options (`--{prefix}horizon`, `--{prefix}margin`,
    `--{prefix}reward-scale`), with this module's defaults."""
    if horizon:
        ap.add_argument(f"--{prefix}horizon", type=int, default=HORIZON,
                        help=f"steps each rollout looks ahead (default {HORIZON})")
    ap.add_argument(f"--{prefix}margin", type=float, default=MARGIN,
                    help=f"another action replaces the policy's only when its rollout value is higher by this "
                         f"(default {MARGIN})")
    ap.add_argument(f"--{prefix}reward-scale", type=float, default=REWARD_SCALE,
                    help=f"the reward scale the policy's critic was trained on (default {REWARD_SCALE})")
