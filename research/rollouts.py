#!/usr/bin/env python3
"""A state teacher improved by rollouts: one-step lookahead over a learned state policy.

For every state to label, each of the 4 actions is tried in a scratch copy of the physics
(the bodies restored from the state's snapshot, `NativeVectorEnv.restore`), followed by the
state policy's own greedy choices for `horizon - 1` steps; the action's value is the
discounted reward of that rollout (the level's rewards times `reward_scale`, the scale the
policy's critic was trained on) plus the policy's critic at the rollout's end. The policy's
own action is kept unless another one is better by more than `margin`; otherwise the best
one is taken (policy improvement by rollouts: Bertsekas's rollout algorithm, Tesauro and
Galperin 1996). The improved choice is what `tools/distill.py --teacher-rollouts H` labels
a pixel student with: unlike the privileged expert (rollouts over a hand-written reactive
controller that wins only about a fifth of exp3's episodes alone), it departs from a
network's choices only where they would lose, so it stays close to something a network can
imitate.

Run alone, it plays the improved policy closed-loop on episodes seeded as `bge eval --seed
SEED` plays them and prints the SPEC §9 rates (the improvement's ceiling for a student):

    python tools/rollouts.py --level levels/exp3.ron \\
        --teacher models/teachers/exp3_state_teacher.zip --horizon 40 --episodes 100
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import train as _train  # noqa: E402  (level resolution, errors)


# The improver's defaults, one place for every tool that takes them.
HORIZON = 40  # steps each rollout looks ahead: shorter ones stop failures but loop (README)
MARGIN = 0.05  # how much better another action's value must be to replace the policy's
REWARD_SCALE = 0.01  # the scale tools/train.py --reward-scale gave the committed teacher's critic


def load_state_policy(path: Path, state_len: int):
    """The SB3 PPO/A2C policy of a state model zip, in evaluation mode; raises
    `_train.TrainError` naming the file when it is not one for this state vector."""
    import stable_baselines3 as sb3

    if not path.is_file():
        raise _train.TrainError(f"{path}: no such file")
    for cls in (sb3.PPO, sb3.A2C):
        try:
            model = cls.load(str(path), device="cpu")
            break
        except Exception:  # noqa: BLE001 - try the next algorithm
            continue
    else:
        raise _train.TrainError(f"{path}: not an SB3 PPO or A2C model")
    shape = tuple(model.observation_space.shape)
    if shape != (state_len,):
        raise _train.TrainError(f"{path}: observes {shape}, not this level's state vector ({state_len},)")
    model.policy.set_training_mode(False)
    return model.policy


class RolloutImprover:
    """Labels states with the rollout-improved choice of a state policy (module doc).

    `policy`: an SB3 actor-critic policy over the state vector. The scratch vector env
    holds 4 environments per state labelled at once (`batch` states), state-only, of the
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
        self.scratch = NativeVectorEnv(4 * batch, level, overrides, curriculum, threads, "next_step")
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
        """`[n, 4]` rollout values of each first action from each snapshot row."""
        n = len(snapshots)
        out = np.empty((n, 4), np.float32)
        for k in range(0, n, self.batch):
            out[k:k + self.batch] = self._q_batch(snapshots[k:k + self.batch])
        return out

    def _q_batch(self, snaps: np.ndarray) -> np.ndarray:
        env = self.scratch
        m = 4 * len(snaps)
        for i, row in enumerate(snaps):
            for a in range(4):
                env.restore(4 * i + a, row)
        _, rewards, term, trunc, _ = env.buffers()
        q = np.zeros(4 * self.batch)
        done = np.zeros(4 * self.batch, bool)
        done[m:] = True  # rows beyond this batch's states: not rollouts
        disc = 1.0
        actions = np.tile(np.arange(4, dtype=np.int64), self.batch)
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
        return q[:m].reshape(-1, 4)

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


def play(improver: RolloutImprover, level: str, episodes: int, seed: int, *, overrides: dict | None = None,
         curriculum: str = "final", envs: int = 50, threads: int | None = None) -> dict:
    """The improved policy closed-loop on `episodes` episodes seeded as `bge eval --seed`
    seeds them (episode i: `episode_seed(seed, i)`); returns the outcome rates."""
    import bge
    from bge._bge import NativeVectorEnv

    counts = {"success": 0, "failure": 0, "truncated": 0}
    lengths = []
    done_episodes = 0
    while done_episodes < episodes:
        n = min(envs, episodes - done_episodes)
        vec = NativeVectorEnv(n, level, overrides, curriculum, threads, "next_step")
        vec.set_pixels(False)
        _, _, term, trunc, _ = vec.buffers()
        vec.reset([bge.episode_seed(seed, done_episodes + i) for i in range(n)])
        alive = np.ones(n, bool)
        steps = np.zeros(n, int)
        while alive.any():
            live = np.flatnonzero(alive)
            actions = np.zeros(n, np.int64)
            actions[live] = improver.improve(vec.snapshots()[live], np.asarray(vec.states())[live])[0]
            vec.step(actions)
            steps[live] += 1
            ended = (term | trunc) & alive
            if ended.any():
                infos = vec.infos()
                for i in np.flatnonzero(ended):
                    ok = bool(infos[i] and infos[i].get("is_success"))
                    counts["success" if ok else ("failure" if term[i] else "truncated")] += 1
                    lengths.append(int(steps[i]))
                alive &= ~ended
        done_episodes += n
    rates = {f"{k}_rate": v / episodes for k, v in {"success": counts["success"], "failure": counts["failure"], "truncation": counts["truncated"]}.items()}
    return dict(rates, episodes=episodes, mean_length=float(np.mean(lengths)))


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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--level", required=True, help="level file or name in levels/")
    ap.add_argument("--teacher", type=Path, required=True, help="state policy MODEL.zip (tools/train.py --obs state)")
    add_args(ap)
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0, help="episodes seeded as `bge eval --seed` (default 0)")
    ap.add_argument("--envs", type=int, default=50, help="episodes played together (default 50)")
    ap.add_argument("--threads", type=int, default=None, help="env threads (default: all cores)")
    ap.add_argument("--torch-threads", type=int, default=1)
    ap.add_argument("--json", type=Path, help="also write the result here")
    a = ap.parse_args(argv)
    for name in ("horizon", "episodes", "envs"):
        if getattr(a, name) < 1:
            ap.error(f"--{name} must be at least 1")
    import torch

    import bge

    torch.set_num_threads(a.torch_threads)
    level = str(_train.resolve_level(a.level))
    probe = bge.NativeVectorEnv(1, level, None, "final", 1, "next_step")
    policy = load_state_policy(a.teacher, probe.state_len)
    imp = RolloutImprover(policy, level, horizon=a.horizon, margin=a.margin, reward_scale=a.reward_scale,
                          batch=a.envs, threads=a.threads)
    t0 = time.time()
    res = play(imp, level, a.episodes, a.seed, envs=a.envs, threads=a.threads)
    res.update(horizon=a.horizon, margin=a.margin, teacher=str(a.teacher), decisions=imp.decisions,
               deviations=imp.deviations, wall_s=round(time.time() - t0, 1),
               decisions_per_s=round(imp.decisions / max(time.time() - t0, 1e-9), 1))
    print(json.dumps(res))
    if a.json:
        _train.write_json(a.json, res)
    return 0


if __name__ == "__main__":
    _train.run_tool("rollouts.py", main, (_train.TrainError,))
