#!/usr/bin/env python3
"""Fine-tune a pixel student by PPO with a privileged critic and a teacher's pull.

    bge-finetune --level levels/exp3.ron --init-from models/exp3_distilled.onnx
        --teacher models/teachers/exp3_state_teacher.zip --out runs/ft
        [--steps 3000000] [--n-envs 64] [--n-steps 128] [--epochs 4] [--minibatch 2048]
        [--lr 1e-4] [--kick 1.0] [--kick-end 0.05] [--kick-steps 2000000]
        [--temperature 1.0] [--temperature-end T] [--step-cost 0.0]
        [--train-trunk] [--eval-every 500000] [--eval-episodes 100]

The actor is the engine's PPO-contract network (SB3's `CnnPolicy`, SPEC §10), started
from a distilled student (`bge-distill`'s model.zip or an exported model.onnx). What
SB3's PPO cannot do, and why this loop is written here:
- **A privileged critic** (asymmetric actor-critic, Pinto et al. 2017): the value
  function reads the state vector (`NativeVectorEnv.states()`), not the pixels, and starts
  as the state teacher's own critic, so advantages are good from the first update.
- **Kickstarting** (Schmitt et al. 2018): beside the PPO loss, the cross-entropy from the
  state teacher's action distribution to the student's on the states the student visits,
  weighted `--kick`, decaying linearly to `--kick-end` over `--kick-steps`: the student
  keeps what distillation taught it while the reward corrects where imitation fell short.
- **A sharper acting policy** (`--temperature T`): the policy PPO optimises is
  softmax(logits / T), the same network with its logits scaled, so its greedy choice (what
  `bge eval` plays) is unchanged while the rollouts stay near it. The teacher's pull is on
  the untempered distribution. `--temperature-end` anneals T, so that late in a run the
  policy PPO improves is nearly the greedy one the engine plays.
- **A cost of time** (`--step-cost C`, training only): shaped_budget pays nothing for a
  step without progress and a truncated episode is bootstrapped from its value, so a loop
  costs nothing, while trying something risks a failure's -100. Run ftpx2 learnt exactly
  that (failures 0.65 -> 0.23, truncations 0.02 -> 0.25). C is taken from every training
  reward before the scale; the evaluations use the level's own rewards.
- **A frozen trunk by default**: the convolutional features are computed once per step
  while acting and the update trains the actor's fully connected layers on them, so an
  update costs a small fraction of a convolutional backward pass (`--train-trunk` trains
  the convolutions too, at a few hundred steps/s on 2 cores).

The exported network keeps the contract: the pixel critic head is trained on the same
returns (from detached features), so `bge-train --init-from` can continue it.

Outputs in OUT: model.zip (SB3, the latest), best.zip and best.onnx (the best greedy
evaluation so far, on episodes seeded as `bge eval --seed EVAL_SEED`), critic.pt,
progress.csv (per update) and evals.csv. `--resume` continues from OUT's model.zip and
critic.pt.
"""
from __future__ import annotations

import argparse
import copy
import csv
import json
import sys
import time
from pathlib import Path

import numpy as np


from .export import export_model
from . import common
from . import nets
from . import distill
from ._bge import ACTIONS


class FinetuneError(Exception):
    """A problem the user must fix; reported without a traceback."""


log = common.logger("finetune")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="bge-finetune", description=__doc__.split("\n\n")[0])
    common.add_level_and_out(ap)
    ap.add_argument("--init-from", type=Path, help="the student to start from (model.zip or model.onnx)")
    ap.add_argument("--teacher", type=Path, help="the state teacher (SB3 PPO MlpPolicy .zip; on --resume: the run's)")
    ap.add_argument("--resume", action="store_true",
                    help="continue OUT/model.zip and OUT/critic.pt with the run's settings (OUT/config.json); flags given change them")
    ap.add_argument("--steps", type=int, default=3_000_000, help="environment steps in all")
    ap.add_argument("--n-envs", type=int, default=64)
    ap.add_argument("--n-steps", type=int, default=128, help="steps per environment per update")
    ap.add_argument("--epochs", type=int, default=4)
    ap.add_argument("--minibatch", type=int, default=2048)
    ap.add_argument("--lr", type=float, default=1e-4, help="the actor's learning rate")
    ap.add_argument("--critic-lr", type=float, default=3e-4)
    ap.add_argument("--gamma", type=float, default=0.99)
    ap.add_argument("--gae-lambda", type=float, default=0.95)
    ap.add_argument("--clip", type=float, default=0.1)
    ap.add_argument("--ent", type=float, default=0.001, help="entropy bonus")
    ap.add_argument("--temperature", type=float, default=1.0,
                    help="the acting policy is softmax(logits / T): below 1 it is sharper than the distilled "
                         "student's own, nearer its greedy choice (which is what the engine evaluates)")
    ap.add_argument("--temperature-end", type=float, default=None,
                    help="anneal T linearly to this over --temperature-steps (default: keep --temperature)")
    ap.add_argument("--temperature-steps", type=int, default=None, help="default: --steps")
    ap.add_argument("--reward-scale", type=float, default=0.01, help="as the teacher was trained (train.py --reward-scale)")
    ap.add_argument("--step-cost", type=float, default=0.0,
                    help="a training-only cost per agent step, in the level's reward units (before --reward-scale): "
                         "shaped_budget pays nothing for a step without progress and a truncated episode is "
                         "bootstrapped, so without it a loop costs nothing and PPO learns that looping is safer "
                         "than risking a failure")
    ap.add_argument("--kick", type=float, default=1.0, help="weight of the teacher's cross-entropy at the start")
    ap.add_argument("--kick-end", type=float, default=0.05)
    ap.add_argument("--kick-steps", type=int, default=2_000_000)
    ap.add_argument("--train-trunk", action="store_true", help="train the convolutions too (slow)")
    ap.add_argument("--bf16", action=argparse.BooleanOptionalAction, default=None,
                    help="run the convolutions under torch.autocast(bfloat16) (default: on where the CPU has bf16 "
                         "units, AMX or AVX512-BF16, as bge-distill decides; off elsewhere, where bf16 is "
                         "emulated and about 13x slower); the heads and critics stay float32")
    ap.add_argument("--eval-every", type=int, default=500_000)
    ap.add_argument("--eval-episodes", type=int, default=100)
    ap.add_argument("--eval-seed", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--torch-threads", type=int, default=2)
    ap.add_argument("--threads", type=int, default=None, help="env threads (default: all cores)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="SPEC §7 overrides")
    return ap


def gae(rewards, values, last_values, dones, gamma, lam):
    """Generalised advantage estimates over a [T, N] rollout; `dones[t]` ends the
    episode after step t (its bootstrap, if truncated, is already in the reward)."""
    T = rewards.shape[0]
    adv = np.zeros_like(rewards)
    last = np.zeros(rewards.shape[1], np.float32)
    for t in reversed(range(T)):
        nxt = last_values if t == T - 1 else values[t + 1]
        nonterm = 1.0 - dones[t]
        delta = rewards[t] + gamma * nxt * nonterm - values[t]
        last = delta + gamma * lam * nonterm * last
        adv[t] = last
    return adv


def write_facts(a, out: Path, level: Path, steps: int, wall: float, best: float) -> None:
    """config.json and run.json, what bge-card reads for the card."""
    hp = {k: getattr(a, k) for k in ("steps", "n_envs", "n_steps", "epochs", "minibatch", "lr", "critic_lr", "gamma",
                                     "gae_lambda", "clip", "ent", "temperature", "temperature_end", "temperature_steps",
                                     "reward_scale", "step_cost", "kick", "kick_end", "kick_steps", "train_trunk", "bf16",
                                     "eval_every", "eval_episodes", "eval_seed")}
    hp["teacher"] = str(a.teacher)
    hp["init_from"] = str(a.init_from)
    rel = common.display_path(level)
    common.write_json(out / "config.json", {
        "level": Path(level).stem, "level_file": rel, "algo": "ppo", "policy": "CnnPolicy",
        "network": nets.describe_arch("ppo", "spec"), "seed": a.seed, "n_envs": a.n_envs, "hyperparameters": hp,
        "timesteps_meaning": "environment steps of PPO fine-tuning (privileged critic, kickstarting) from the student",
        "command": common.command_line("bge-finetune"),
        "notes": [f"best greedy success {best:.3f} over {a.eval_episodes} episodes (seed {a.eval_seed})"]})
    common.write_json(out / "run.json", {"timesteps": steps, "wall_seconds": round(wall, 1)})


def run(a) -> int:
    import torch
    import torch.nn.functional as F

    import bge

    torch.set_num_threads(a.torch_threads)
    torch.manual_seed(a.seed)
    rng = np.random.default_rng(a.seed)
    level = common.resolve_level(a.level)
    overrides = common.parse_kv(a.set, "--set")
    out: Path = a.out
    out.mkdir(parents=True, exist_ok=True)
    a.bf16 = distill.resolve_bf16(a.bf16, log)
    common.require_at_least_one(a, ("steps", "n_envs", "n_steps", "epochs", "minibatch"), FinetuneError)
    if a.temperature_end is None:
        a.temperature_end = a.temperature
    if a.temperature_steps is None:
        a.temperature_steps = a.steps
    for name in ("temperature", "temperature_end"):
        if not getattr(a, name) > 0:
            raise FinetuneError(f"--{name.replace('_', '-')} {getattr(a, name)} must be positive")
    if not a.step_cost >= 0:
        raise FinetuneError(f"--step-cost {a.step_cost} must not be negative")

    vec = bge.NativeVectorEnv(a.n_envs, str(level), overrides, "final", a.threads, "same_step")
    cfg = vec.config()
    level_name = Path(level).stem
    obs_meta = {"history_len": int(cfg["agent_history_len"]), "grayscale": bool(cfg["grayscale"]),
                "transpose": bool(cfg["transpose"]), "act_repeat": int(cfg["agent_act_repeat"])}
    teacher = distill.StateTeacher(a.teacher, vec.state_len)

    model, _env = distill.make_student("ppo", level, overrides, a.lr, a.seed)
    policy = model.policy
    start_steps, wall0 = 0, 0.0
    if a.resume:
        distill.init_student(model, "ppo", out / "model.zip")
        prog = out / "progress.csv"
        if prog.is_file():
            rows = list(csv.DictReader(prog.open()))
            start_steps = int(rows[-1]["steps"]) if rows else 0
            wall0 = float(rows[-1]["wall_s"]) if rows else 0.0  # wall times go on from the run's
        log(f"resumed {out / 'model.zip'} at {start_steps} steps")
    elif a.init_from is not None:
        distill.init_student(model, "ppo", a.init_from)
        log(f"student starts from {a.init_from}")
    policy.to(memory_format=torch.channels_last)
    policy.set_training_mode(False)

    # The privileged critic: a copy of the teacher's policy, of which only the value path
    # is used and trained.
    critic = copy.deepcopy(teacher.policy)
    if a.resume and (out / "critic.pt").is_file():
        critic.load_state_dict(torch.load(out / "critic.pt"))
    critic_params = list(critic.mlp_extractor.value_net.parameters()) + list(critic.value_net.parameters())
    critic_opt = torch.optim.Adam(critic_params, lr=a.critic_lr)

    head_params = list(policy.mlp_extractor.policy_net.parameters()) + list(policy.action_net.parameters())
    trunk_params = list(policy.pi_features_extractor.parameters()) if a.train_trunk else []
    if a.train_trunk and not policy.share_features_extractor:
        raise FinetuneError("--train-trunk expects the SPEC §10 network (one shared trunk)")
    actor_opt = torch.optim.Adam(head_params + trunk_params, lr=a.lr)
    vf_params = list(policy.mlp_extractor.value_net.parameters()) + list(policy.value_net.parameters())
    vf_opt = torch.optim.Adam(vf_params, lr=a.critic_lr)
    for p in policy.parameters():
        p.requires_grad_(False)
    for p in head_params + trunk_params + vf_params:
        p.requires_grad_(True)

    def values_of(states: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return critic.predict_values(torch.from_numpy(states)).squeeze(1).numpy()

    def features_of(obs_u8: np.ndarray):
        x = torch.from_numpy(obs_u8).float().contiguous(memory_format=torch.channels_last)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=a.bf16):
            f = policy.extract_features(x, policy.pi_features_extractor)
        return f.float()

    def heads(features):
        return policy.action_net(policy.mlp_extractor.forward_actor(features))

    n, T = a.n_envs, a.n_steps
    obs, rew_buf, term_buf, trunc_buf, _final_obs = vec.buffers()
    vec.reset(a.seed + start_steps)
    fdim = int(policy.pi_features_extractor.features_dim)
    state_len = vec.state_len
    b_obs = np.zeros((T, n, *obs.shape[1:]), np.uint8) if a.train_trunk else None
    b_feat = np.zeros((T, n, fdim), np.float32)
    b_states = np.zeros((T, n, state_len), np.float32)
    b_act = np.zeros((T, n), np.int64)
    b_logp = np.zeros((T, n), np.float32)
    b_tprobs = np.zeros((T, n, ACTIONS), np.float32)
    b_rew = np.zeros((T, n), np.float32)
    b_done = np.zeros((T, n), np.float32)
    b_val = np.zeros((T, n), np.float32)

    progress = common.CsvLog(out / "progress.csv")
    evals = common.CsvLog(out / "evals.csv")
    best = -1.0
    if (out / "evals.csv").stat().st_size > 0 and a.resume:
        for r in csv.DictReader((out / "evals.csv").open()):
            best = max(best, float(r["success"]))
    steps = start_steps
    next_eval = (steps // a.eval_every + 1) * a.eval_every
    ep_ret = np.zeros(n, np.float64)
    ended_ret, ended_succ, ended_fail = [], [], []
    t0 = time.time() - wall0

    def evaluate_and_save(at: int) -> None:
        nonlocal best
        policy.set_training_mode(False)
        succ = distill.evaluate_student(bge, "ppo", model, level, overrides, a.eval_episodes, a.eval_seed, False)
        evals.write({"steps": at, "success": succ, "episodes": a.eval_episodes, "seed": a.eval_seed})
        log(f"eval at {at} steps: greedy success {succ:.3f} over {a.eval_episodes} episodes (seed {a.eval_seed})")
        model.save(out / "model.zip")
        torch.save(critic.state_dict(), out / "critic.pt")
        if succ > best:
            best = succ
            write_facts(a, out, level, at, time.time() - t0, best)
            model.save(out / "best.zip")
            export_model(model, "ppo", out / "best.onnx", obs_meta=obs_meta, level=level_name)
            log(f"new best {succ:.3f}: {out / 'best.onnx'}")

    while steps < a.steps:
        t_roll = time.time()
        # The rollout and the update that learns from it share one temperature.
        temp = a.temperature + (a.temperature_end - a.temperature) * min(1.0, steps / max(1, a.temperature_steps))
        for t in range(T):
            states = np.asarray(vec.states())
            b_states[t] = states
            b_tprobs[t] = teacher.probs(states)
            b_val[t] = values_of(states)
            if a.train_trunk:
                b_obs[t] = obs
            with torch.no_grad():
                feat = features_of(obs)
                logits = heads(feat)
                dist = torch.distributions.Categorical(logits=logits / temp)
                act = dist.sample()
                b_logp[t] = dist.log_prob(act).numpy()
            b_feat[t] = feat.numpy()
            b_act[t] = act.numpy()
            vec.step(b_act[t])
            r = common.shaped(rew_buf.astype(np.float32), a.reward_scale, a.step_cost)
            ended = term_buf | trunc_buf
            ep_ret += rew_buf
            if ended.any():
                finals = np.asarray(vec.final_states())
                infos = vec.final_infos()
                for e in np.flatnonzero(ended):
                    info = infos[e] or {}
                    ended_ret.append(ep_ret[e])
                    ended_succ.append(bool(info.get("is_success", False)))
                    ended_fail.append(bool(term_buf[e]) and not bool(info.get("is_success", False)))
                    ep_ret[e] = 0.0
                # A truncated episode is bootstrapped from the value of the state it ended in.
                tr = np.flatnonzero(trunc_buf & ~term_buf)
                if len(tr):
                    r[tr] += a.gamma * values_of(np.ascontiguousarray(finals[tr]))
            b_rew[t] = r
            b_done[t] = ended.astype(np.float32)
        steps += T * n
        last_v = values_of(np.asarray(vec.states()))
        adv = gae(b_rew, b_val, last_v, b_done, a.gamma, a.gae_lambda)
        ret = adv + b_val
        roll_s = time.time() - t_roll

        # ---- update
        t_upd = time.time()
        frac = min(1.0, steps / max(1, a.kick_steps))
        kick = a.kick + (a.kick_end - a.kick) * frac
        N = T * n
        f_feat = torch.from_numpy(b_feat.reshape(N, fdim))
        f_states = torch.from_numpy(b_states.reshape(N, state_len))
        f_act = torch.from_numpy(b_act.reshape(N))
        f_logp = torch.from_numpy(b_logp.reshape(N))
        f_tp = torch.from_numpy(b_tprobs.reshape(N, ACTIONS))
        f_adv = torch.from_numpy(adv.reshape(N))
        f_ret = torch.from_numpy(ret.reshape(N))
        if a.train_trunk:
            policy.set_training_mode(True)
        stats = {"pg": [], "kick_ce": [], "ent": [], "vf": [], "approx_kl": [], "clipfrac": []}
        for _ in range(a.epochs):
            perm = torch.from_numpy(rng.permutation(N))
            for k in range(0, N, a.minibatch):
                idx = perm[k:k + a.minibatch]
                if a.train_trunk:
                    feat = features_of(b_obs.reshape(N, *obs.shape[1:])[idx.numpy()])
                else:
                    feat = f_feat[idx]
                logits = heads(feat)
                logp_all = F.log_softmax(logits / temp, 1)
                logp = logp_all.gather(1, f_act[idx, None]).squeeze(1)
                ratio = torch.exp(logp - f_logp[idx])
                A = f_adv[idx]
                A = (A - A.mean()) / (A.std() + 1e-8)
                pg = -torch.min(ratio * A, ratio.clamp(1 - a.clip, 1 + a.clip) * A).mean()
                ent = -(logp_all.exp() * logp_all).sum(1).mean()
                # The teacher's pull is on the untempered distribution, the one distillation
                # fitted: on the tempered one it would flatten the acting policy.
                kick_loss = -(f_tp[idx] * F.log_softmax(logits, 1)).sum(1).mean()
                loss = pg - a.ent * ent + kick * kick_loss
                actor_opt.zero_grad(set_to_none=True)
                loss.backward()
                torch.nn.utils.clip_grad_norm_(head_params + trunk_params, 0.5)
                actor_opt.step()
                # The critics: the privileged one, and the pixel head (exported with the
                # contract) on the same returns, from detached features.
                v = critic.predict_values(f_states[idx]).squeeze(1)
                vf_loss = F.mse_loss(v, f_ret[idx])
                critic_opt.zero_grad(set_to_none=True)
                vf_loss.backward()
                critic_opt.step()
                pv = policy.value_net(policy.mlp_extractor.forward_critic(feat.detach())).squeeze(1)
                pv_loss = F.mse_loss(pv, f_ret[idx])
                vf_opt.zero_grad(set_to_none=True)
                pv_loss.backward()
                vf_opt.step()
                with torch.no_grad():
                    stats["pg"].append(float(pg))
                    stats["kick_ce"].append(float(kick_loss))
                    stats["ent"].append(float(ent))
                    stats["vf"].append(float(vf_loss))
                    stats["approx_kl"].append(float(((ratio - 1) - torch.log(ratio)).mean()))
                    stats["clipfrac"].append(float(((ratio - 1).abs() > a.clip).float().mean()))
        policy.set_training_mode(False)
        upd_s = time.time() - t_upd
        row = {"steps": steps, "wall_s": round(time.time() - t0, 1), "steps_per_s": round(T * n / (roll_s + upd_s)),
               "rollout_s": round(roll_s, 2), "update_s": round(upd_s, 2), "kick": round(kick, 4), "temperature": round(temp, 4),
               "episodes": len(ended_succ), "success": round(float(np.mean(ended_succ)), 3) if ended_succ else None,
               "failure": round(float(np.mean(ended_fail)), 3) if ended_fail else None,
               "return": round(float(np.mean(ended_ret)), 2) if ended_ret else None,
               **{k: round(float(np.mean(v)), 4) for k, v in stats.items()}}
        ended_ret, ended_succ, ended_fail = [], [], []
        progress.write(row)
        log(json.dumps(row))
        if steps >= next_eval or steps >= a.steps:
            evaluate_and_save(steps)
            next_eval += a.eval_every
    log(f"done: {steps} steps, best greedy success {best:.3f}")
    return 0


def parse(argv=None) -> argparse.Namespace:
    """The flags; with --resume, every hyperparameter not given takes the run's value from
    OUT/config.json, so a resumed run goes on as it was started."""
    ap = build_parser()
    a = ap.parse_args(argv)
    if a.resume:
        cfg_path = a.out / "config.json"
        if not cfg_path.is_file():
            raise FinetuneError(f"--resume: {cfg_path} not found (is {a.out} a finetune.py run?)")
        try:
            hp = dict(json.loads(cfg_path.read_text())["hyperparameters"])
        except (ValueError, KeyError, TypeError) as e:
            raise FinetuneError(f"--resume: {cfg_path} is not a finetune.py config: {e}") from None
        for key in ("teacher", "init_from"):
            if hp.get(key) not in (None, "None"):
                hp[key] = Path(hp[key])
            else:
                hp.pop(key, None)
        known = {act.dest for act in ap._actions}
        ap.set_defaults(**{k: v for k, v in hp.items() if k in known})
        a = ap.parse_args(argv)
    if a.teacher is None:
        raise FinetuneError("--teacher is needed (the state teacher, an SB3 PPO MlpPolicy .zip)")
    return a


def _main(argv=None) -> int:
    return run(parse(argv))


def main(argv=None) -> int:
    """The `bge-finetune` command."""
    return common.run_tool("bge-finetune", lambda: _main(argv), (FinetuneError, distill.DistillError, common.TrainError))


if __name__ == "__main__":
    sys.exit(main())
