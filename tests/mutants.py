"""The mutation list of issue 34 (item 6): plausible one-point wiring mistakes the fast lane must
catch, and a runner that applies them one at a time to a checkout and runs a pytest selection.

Not a test module (pytest collects `test_*.py` only); run it as a script on a *separate* checkout,
never on one that others edit (it rewrites files there, one mutant at a time):

    git worktree add /tmp/mut HEAD
    python tests/mutants.py /tmp/mut                      # every mutant, the fast lane
    python tests/mutants.py /tmp/mut --only P3,F1         # some of them
    python tests/mutants.py /tmp/mut --check              # only check that each snippet is found once
    python tests/mutants.py /tmp/mut --pytest "tests/unit/test_planning.py -x -q"

Each mutant is (id, file, the exact original snippet, its replacement, what it models). A snippet
that is not found exactly once in its file is refused (the list names code that has changed: fix
the entry, do not loosen the match). For each mutant the file is rewritten, the selection runs in
a fresh `python -m pytest` with the tree first on PYTHONPATH (and no bytecode written), and the
file is restored byte for byte, with its modification time, whatever happens. A mutant is
"killed" when the selection fails, "survived" when it passes; the first failing test is recorded.
See tests/mutants.md for the results.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

__test__ = False  # not a test module, whatever a pytest configuration collects

FAST_LANE = '-x -q -m "not e2e" -p no:cacheprovider -rfE tests'


@dataclass(frozen=True)
class Mutant:
    id: str
    file: str  # relative to the tree's root
    original: str  # must occur exactly once in the file
    replacement: str
    models: str  # the mistake a developer could make


# One entry per mutant, kept compact (id, file / original / replacement / what it models).
# fmt: off
MUTANTS: list[Mutant] = [
    # --- world.py: the facade's encode / normalisation / cost wiring -------------------------
    Mutant("W1", "lerobot_feelworld/world.py",
           "contact=label(batch, F.CONTACT_KEY),",
           "contact=label(batch, F.SLIP_KEY),",
           "encode reads the slip label as the contact gate g_0"),
    Mutant("W2", "lerobot_feelworld/world.py",
           "return raw if self.norm is None else self.norm.normalise(raw, self.sensors)",
           "return raw",
           "encode forgets the LatentNorm: latents reach the dynamics and the cost unnormalised"),
    Mutant("W3", "lerobot_feelworld/world.py",
           "out[F.VISUAL_LATENT_KEY] = (latents[F.VISUAL_LATENT_KEY] - self.visual_mean) / self.visual_std",
           "out[F.VISUAL_LATENT_KEY] = latents[F.VISUAL_LATENT_KEY] - self.visual_mean",
           "LatentNorm.normalise centres the visual latents but drops the division by the std"),
    Mutant("W4", "lerobot_feelworld/world.py",
           "            contact_prob=shaped(contact),\n            slip_prob=shaped(slip),",
           "            contact_prob=shaped(slip),\n            slip_prob=shaped(contact),",
           "cost passes the slip probability as the gate and the contact probability as slip"),
    Mutant("W5", "lerobot_feelworld/world.py",
           "threshold=settings.gate_threshold,",
           "threshold=0.5,",
           "cost ignores the configured gate threshold (the default 0.5 hard-coded)"),
    Mutant("W6", "lerobot_feelworld/world.py",
           "return x[..., 0] if x.ndim == batch[F.STATE_KEY].ndim else x",
           "return x[..., 0] if x.ndim > 1 else x",
           "label() drops the trailing axis by rank, not by comparison with the state: (B, T) "
           "labels lose their time axis"),
    # --- world_model/model.py: the rollout's gate and slip window ---------------------------
    Mutant("M1", "lerobot_feelworld/world_model/model.py",
           "            contact = self.gate_from_logits(pred.contact_logit)",
           "            contact = torch.sigmoid(pred.contact_logit)",
           "imagined frames carry the soft contact probability instead of the hard gate (Eq. 12)"),
    Mutant("M2", "lerobot_feelworld/world_model/model.py",
           "frame = self._next_frame(pred, frame, plan[:, k], noise)",
           "frame = self._next_frame(pred, frame, plan[:, 0], noise)",
           "every imagined frame's proprioception takes the plan's first action"),
    Mutant("M3", "lerobot_feelworld/world_model/model.py",
           "slip_past = prefix.z_tactile[:, -(self.slip_kernel - 1) :]",
           "slip_past = prefix.z_tactile[:, : self.slip_kernel - 1]",
           "the slip head's context window takes the oldest context frames, not the latest"),
    # --- observation_guard.py ----------------------------------------------------------------
    Mutant("G1", "lerobot_feelworld/observation_guard.py",
           "if lo < -1e-3 or hi > 1.0 + 1e-3:",
           "if lo < -1e-3 and hi > 1.0 + 1e-3:",
           "the [0, 1] image check needs both ends out of range: 0..255 images pass"),
    Mutant("G2", "lerobot_feelworld/observation_guard.py",
           "if not ((flags == 0) | (flags == 1)).all():",
           "if not ((flags == 0) | (flags == 1)).any():",
           "contact / slip flags are accepted when any one of them is 0 or 1"),
    Mutant("G3", "lerobot_feelworld/observation_guard.py",
           "        if key in self.input_features:\n            th, tw",
           "        if key not in self.input_features:\n            th, tw",
           "the aspect-ratio check runs only for cameras the checkpoint does not know (never)"),
    Mutant("G4", "lerobot_feelworld/observation_guard.py",
           "        for key, value in obs.items():\n            check_finite(key, value)",
           "        for key, value in obs.items():\n            check_finite(key, value)\n            break",
           "the finiteness check returns after the first key"),
    # --- history.py ----------------------------------------------------------------------------
    Mutant("H1", "lerobot_feelworld/history.py",
           "frames = [frames[0]] * (c - len(frames)) + frames",
           "frames = [frames[-1]] * (c - len(frames)) + frames",
           "the context is padded with the latest frame instead of the episode's first"),
    Mutant("H2", "lerobot_feelworld/history.py",
           "past = [fill] * (c - 1 - len(past)) + [p.unsqueeze(1) for p in past]",
           "past = [p.unsqueeze(1) for p in past] + [fill] * (c - 1 - len(past))",
           "missing past actions are padded after the executed ones (time order broken)"),
    Mutant("H3", "lerobot_feelworld/history.py",
           "hold = self.hold(frames[0].state[:, -1])",
           "hold = self.hold(frames[-1].state[:, -1])",
           "the padding action holds the latest state, not the first frame's"),
    # --- checkpoint.py -------------------------------------------------------------------------
    Mutant("C1", "lerobot_feelworld/checkpoint.py",
           "missing, unexpected = sorted(expected - found), sorted(found - expected)",
           "missing, unexpected = sorted(expected - found), []",
           "strict load ignores unexpected weights"),
    Mutant("C2", "lerobot_feelworld/checkpoint.py",
           "ok = ~t.isnan().any() if name in may_be_infinite else t.isfinite().all()",
           "ok = ~t.isnan().any()",
           "the non-finite check refuses NaN only: inf weights load"),
    Mutant("C3", "lerobot_feelworld/checkpoint.py",
           "save_file(tensors, path, metadata={DIGEST_KEY: digest(tensors)})",
           "save_file(tensors, path)",
           "save writes no digest, so a changed file loads silently"),
    # --- goals.py: schedules, the goal store, the goal episode ---------------------------------
    Mutant("S1", "lerobot_feelworld/goals.py",
           "return sorted({*range(k, last, k), last})",
           "return sorted({*range(0, last, k), last})",
           "every:K starts at frame 0 (the start) instead of frame K"),
    Mutant("S2", "lerobot_feelworld/goals.py",
           "closing = np.diff(g) < -1e-6",
           "closing = np.diff(g) > 1e-6",
           "the phases schedule takes an opening gripper for a closing one"),
    Mutant("S3", "lerobot_feelworld/goals.py",
           "elif self.steps >= budget:",
           "elif self.steps > budget:",
           "a goal entry's budget is one control step too long"),
    Mutant("S4", "lerobot_feelworld/goals.py",
           "if self.index + 1 < len(self):",
           "if self.index < len(self):",
           "advance moves past the last entry (the last entry should hold)"),
    Mutant("S5", "lerobot_feelworld/goals.py",
           "if outcomes[i] == SUCCESS and i not in play]",
           "if outcomes[i] == SUCCESS]",
           "a successful play (exploration) episode is taken as the goal demonstration"),
    # --- planning/cem.py and planning/costs.py -------------------------------------------------
    Mutant("P1", "lerobot_feelworld/planning/cem.py",
           "costs.topk(elites, dim=1, largest=False)",
           "costs.topk(elites, dim=1, largest=True)",
           "the CEM keeps the highest-cost candidates as elites"),
    Mutant("P2", "lerobot_feelworld/planning/cem.py",
           "best = torch.where(improved[:, None, None], elite[:, 0], best)",
           "best = elite[:, 0]",
           "the best sequence is the last iteration's while best_cost is the best so far"),
    Mutant("P3", "lerobot_feelworld/planning/action_space.py",
           "        steps.append(step)\n        prev = step\n",
           "        steps.append(step)\n",
           "the per-step change limit counts every step from the start, not from the step before"),
    Mutant("P4", "lerobot_feelworld/planning/cem.py",
           "std = elite.std(dim=1, unbiased=False).clamp(min=min_std)",
           "std = elite.std(dim=1, unbiased=False)",
           "the refitted std is not floored at min_std"),
    Mutant("K1", "lerobot_feelworld/planning/costs.py",
           "slip_cost = (gate * w_slip * slip).sum(-1)",
           "slip_cost = (w_slip * slip).sum(-1)",
           "the slip term of Eq. 15 is not gated by contact"),
    Mutant("K2", "lerobot_feelworld/planning/costs.py",
           "total = visual_cost + tactile_cost + slip_cost",
           "total = visual_cost + tactile_cost",
           "the slip term is dropped from the total"),
    Mutant("K3", "lerobot_feelworld/planning/costs.py",
           "(tactile - goal_tactile).abs().flatten(-2).mean(-1)",
           "(tactile - goal_tactile).abs().flatten(-2).sum(-1)",
           "D_tau summed instead of averaged: the tactile term's scale grows with M * d_tau"),
    # --- eval/oracle.py and eval/ranking.py ----------------------------------------------------
    Mutant("O1", "lerobot_feelworld/eval/oracle.py",
           "self.step_bound = torch.tensor(F.IMETA_Y1_MAX_STEP_DELTA, dtype=torch.float32) / oracle.action_std",
           "self.step_bound = torch.tensor(F.IMETA_Y1_MAX_STEP_DELTA, dtype=torch.float32)",
           "the oracle's per-step bound stays in twin units while it plans in normalised units"),
    Mutant("O2", "lerobot_feelworld/eval/oracle.py",
           "now, p.n_action_steps, resolve_budget(p.goal_budget, p.goal_schedule), p.goal_reach",
           "now, 1, resolve_budget(p.goal_budget, p.goal_schedule), p.goal_reach",
           "the oracle's goal budget counts replans instead of control steps"),
    Mutant("O3", "lerobot_feelworld/eval/oracle.py",
           "return (action - self.action_mean.to(action.dtype)) / self.action_std.to(action.dtype)",
           "return (action - self.action_mean.to(action.dtype)) * self.action_std.to(action.dtype)",
           "TwinOracle.to_normalised multiplies by the std instead of dividing"),
    Mutant("O4", "lerobot_feelworld/eval/oracle.py",
           "actions = plan.detach().cpu().float() * self.action_std + self.action_mean  # dataset units",
           "actions = plan.detach().cpu().float()  # dataset units",
           "the latent twin steps the twin with normalised actions"),
    Mutant("R1", "lerobot_feelworld/eval/ranking.py",
           "space.clip(mean.unsqueeze(1) + std * noise)",
           "space.clip(mean.unsqueeze(1) + noise)",
           "the ranking probe's candidates ignore sigma_0"),
    Mutant("R2", "lerobot_feelworld/eval/ranking.py",
           'set(np.argsort(b, kind="stable")[:k])) / k',
           'set(np.argsort(b, kind="stable")[:k])) / len(a)',
           "top-K overlap divided by N instead of K"),
    # --- sim/safety.py and sim/tactile.py ------------------------------------------------------
    Mutant("F1", "lerobot_feelworld/sim/safety.py",
           "np.asarray(d, dtype=np.float64) / self.limits.ticks_per_step",
           "np.asarray(d, dtype=np.float64)",
           "the per-tick bound is the per-step bound: a step may move ticks_per_step times too far"),
    Mutant("F2", "lerobot_feelworld/sim/safety.py",
           "step = (target - cmd) / (n - i)",
           "step = (target - cmd) / n",
           "each tick moves 1/n of the remaining distance: the target is never reached"),
    Mutant("F3", "lerobot_feelworld/sim/safety.py",
           "target = self.clip(self.check(target))",
           "target = self.check(target)",
           "ticks() forgets to clip the target to the joint limits"),
    Mutant("T1", "lerobot_feelworld/sim/tactile.py",
           "slip=bool(contact and slip_speed > SLIP_SPEED_MM_S),",
           "slip=bool(slip_speed > SLIP_SPEED_MM_S),",
           "slip is labelled below the contact noise floor"),
    Mutant("T2", "lerobot_feelworld/sim/tactile.py",
           "speed = float(np.hypot(v_pad[0], v_pad[1])) * 1000.0  # mm/s along the pad",
           "speed = float(np.hypot(v_pad[0], v_pad[1]))  # mm/s along the pad",
           "the slip speed is in m/s while the threshold is in mm/s (no slip ever)"),
    Mutant("T3", "lerobot_feelworld/sim/tactile.py",
           "fn = abs(float(f_pad[2]))",
           "fn = float(np.linalg.norm(f_pad))",
           "contact thresholds the total force, not the normal force"),
    # --- dataset_tools: 30 -> 6 fps downsampling and label alignment ---------------------------
    Mutant("D1", "dataset_tools/resample.py",
           "idx = np.where(empty, near, hi - 1)",
           "idx = np.where(empty, near, hi)",
           "action 'last' takes the next window's first command (off by one)"),
    Mutant("D2", "dataset_tools/resample.py",
           "k = int(np.floor((t_end - t_start) * fps + _EDGE_EPS)) + 1",
           "k = int(np.floor((t_end - t_start) * fps + _EDGE_EPS))",
           "the output grid loses its last frame"),
    Mutant("D3", "dataset_tools/resample.py",
           "t_start = max(s for s, _ in spans)",
           "t_start = min(s for s, _ in spans)",
           "the grid starts where the first stream starts, not where all streams cover"),
    Mutant("D4", "dataset_tools/episode.py",
           "slip |= resample.window_any(t.slip, times[s], grid)",
           "slip |= t.slip[resample.nearest(times[s], grid)[0]]",
           "slip is sampled at the frame time: a slip shorter than 1/6 s is lost"),
    Mutant("D5", "dataset_tools/episode.py",
           "contact |= t.contact[resample.nearest(times[s], grid)[0]]",
           "contact &= t.contact[resample.nearest(times[s], grid)[0]]",
           "the gripper's contact is the AND of its sensors (starts all False: never contact)"),
    Mutant("D6", "dataset_tools/imeta_hdf5.py",
           "raw.state, raw.action = raw.state[1:], raw.action[:-1]",
           "raw.state, raw.action = raw.state[1:], raw.action[1:]",
           "frame-0 alignment drops the first action instead of the last"),
    Mutant("D7", "dataset_tools/convert.py",
           "time_tolerance_s=self.time_tolerance_ms / 1e3,",
           "time_tolerance_s=self.time_tolerance_ms,",
           "the time tolerance in ms is passed as seconds: no gap is ever reported"),
    Mutant("D8", "dataset_tools/resample.py",
           "lo = np.searchsorted(times, grid.times - _EDGE_EPS, side=\"left\")",
           "lo = np.searchsorted(times, grid.times + _EDGE_EPS, side=\"left\")",
           "a sample exactly on a window's start edge falls out of that window"),
    # --- modeling_feelworld.py: the policy's per-step bound -----------------------------------
    Mutant("B1", "lerobot_feelworld/modeling_feelworld.py",
           "        return d / self.action_std\n",
           "        return d\n",
           "action_max_delta (dataset units) is used as a bound in normalised units"),
    Mutant("B2", "lerobot_feelworld/modeling_feelworld.py",
           "start = last_action if last_action is not None else pose",
           "start = pose",
           "the per-step limit counts from the observed state, not from the last executed command"),
    # --- this turn's new code: tool space, centring, pacing, std floor, free pad, failures ----
    Mutant("N1", "lerobot_feelworld/kinematics.py",
           "rot = rot @ _z_rotation(_SIGNS[i] * q[..., i])",
           "rot = rot @ _z_rotation(q[..., i])",
           "forward kinematics ignores the joint axis' direction (joint 1 turns about -z)"),
    Mutant("N2", "lerobot_feelworld/kinematics.py",
           "e_pos, e_rot = pos - p, orientation_error(r, rot)",
           "e_pos, e_rot = p - pos, orientation_error(r, rot)",
           "the IK's position error with a flipped sign"),
    Mutant("N3", "lerobot_feelworld/planning/action_space.py",
           "target_p = self.p0[:, None, None] + torch.cumsum(z[..., :3] * self.scale.position_m, dim=2)",
           "target_p = self.p0[:, None, None] + z[..., :3] * self.scale.position_m",
           "each planned displacement counts from the last command instead of from the step before"),
    Mutant("N4", "lerobot_feelworld/planning/action_space.py",
           "pos = pos * (self.bound / norm.clamp(min=self.bound))",
           "pos = pos",
           "the per-step displacement is not clipped to its ball"),
    Mutant("N5", "lerobot_feelworld/planning/action_space.py",
           "grip = (self.start[:, None, None, -1] + torch.cumsum(d_grip, dim=2))",
           "grip = (self.start[:, None, None, -1] - torch.cumsum(d_grip, dim=2))",
           "the gripper change with a flipped sign"),
    Mutant("N6", "lerobot_feelworld/modeling_feelworld.py",
           'if mode == "auto":\n            mode = "last_action"',
           'if mode == "auto":\n            mode = "state" if pose is not None else "last_action"',
           "cem_init_mean auto centred on the measured state (the old default)"),
    Mutant("N7", "lerobot_feelworld/modeling_feelworld.py",
           "kind, start if kind == \"tool\" else mu0, self.action_mean, self.action_std,",
           "kind, pose if kind == \"tool\" else mu0, self.action_mean, self.action_std,",
           "tool space integrates from the measured state, not the last command"),
    Mutant("N8", "lerobot_feelworld/goals.py",
           "self.index, self.steps = self.index + 1, self.steps - budget",
           "self.index, self.steps = self.index + 1, 0",
           "a spent budget drops its overshoot: entries last 4 steps on every:3 with replans every 2"),
    Mutant("N9", "lerobot_feelworld/goals.py",
           "return k if kind == \"every\" else DEFAULT_BUDGET",
           "return DEFAULT_BUDGET",
           "goal_budget 0 ignores the schedule's spacing"),
    Mutant("N10", "lerobot_feelworld/eval/oracle.py",
           "self.expert_frames = [privileged(sim, weights), *self.expert_states]",
           "self.expert_frames = [*self.expert_states]",
           "the oracle's schedule one expert step late (frame f = after f + 1 steps)"),
    Mutant("N11", "lerobot_feelworld/features.py",
           "floored = np.maximum(value, np.asarray(floor))",
           "floored = value",
           "no floor under a constant dimension's std"),
    Mutant("N12", "lerobot_feelworld/processor_feelworld.py",
           "    dataset_stats = F.floor_stats(dataset_stats)  # the policy floors the same std (`features.std_floor`)\n",
           "",
           "the pre-processor normalises with an unfloored std while the policy floors it"),
    Mutant("N13", "lerobot_feelworld/planning/costs.py",
           "tactile_cost = tactile_cost + ((1 - gate) * w_tactile * d_free).sum(-1)",
           "tactile_cost = tactile_cost + (gate * w_tactile * d_free).sum(-1)",
           "free_pad charges the gated steps instead of the ungated ones"),
    Mutant("N14", "lerobot_feelworld/eval/oracle.py",
           "failed[i, k] = self.sim.outcome() in FAILURES",
           "failed[i, k] = self.sim.outcome() in TERMINAL",
           "the failure term charges success too (TERMINAL holds success)"),
    Mutant("N15", "lerobot_feelworld/step_stats.py",
           "        v = v[v > floor]\n",
           "",
           "the step scale's quantile over every step, still ones included"),
    Mutant("N16", "lerobot_feelworld/modeling_feelworld.py",
           "free = frames.contact.reshape(-1) < 0.5",
           "free = frames.contact.reshape(-1) > 0.5",
           "the free pad's latent measured on frames in contact"),
    Mutant("N17", "lerobot_feelworld/world_model/dynamics.py",
           "nn.init.zeros_(self.modulation[1].weight)",
           "nn.init.normal_(self.modulation[1].weight, std=0.02)",
           "AdaLN modulation not zero-initialised: an untrained block is not the identity"),
    Mutant("N18", "lerobot_feelworld/world.py",
           "var = (stds**2).mean(0) + ((means - mean) ** 2).mean(0)",
           "var = (stds**2).mean(0)",
           "pooled per-token statistics drop the variance of the means"),
    # The per-step bound from the data (issue 34 item 2)
    Mutant("A1", "lerobot_feelworld/step_stats.py",
           "bound = margin * np.quantile(",
           "bound = np.quantile(",
           "the data's per-step bound without its margin"),
    Mutant("A2", "lerobot_feelworld/step_stats.py",
           "bound = np.clip(bound, BOUND_FLOOR * robot, robot)",
           "bound = np.minimum(bound, robot)",
           "no floor: a joint the data never moves is frozen"),
    Mutant("A3", "lerobot_feelworld/configuration_feelworld.py",
           'if source == "data" and data_bound is not None:',
           'if source == "robot" and data_bound is not None:',
           "the default source ignores the data's bound (the robot's is used)"),
    Mutant("A4", "lerobot_feelworld/modeling_feelworld.py",
           "if stats.bound is not None and stats.bound.shape == self.data_step_bound.shape:",
           "if stats.bound is not None and stats.bound.shape != self.data_step_bound.shape:",
           "the dataset's bound never reaches the policy's buffer"),
    Mutant("A5", "lerobot_feelworld/modeling_feelworld.py",
           "at_bound = (action - last).abs() >= bound * (1 - 1e-4)",
           "at_bound = (action - last).abs() > bound * (1 + 1e-4)",
           "a command at the bound is never counted: the warning never comes"),
    Mutant("A6", "lerobot_feelworld/modeling_feelworld.py",
           "        self._commands += 1\n",
           "",
           "the warning's command count is not kept"),
    Mutant("A7", "dataset_tools/record.py",
           "if all(p <= r * (1 + 1e-6) for p, r in zip(planned, robot_bound, strict=True)):",
           "if any(p <= r * (1 + 1e-6) for p, r in zip(planned, robot_bound, strict=True)):",
           "feelworld-record is quiet when one dimension of the plan exceeds the robot's bound"),
    # This turn's other code: the data's reach, the imagined proprioception, exploration, the IDM
    # loss, coloured noise, the probe's two before-contact modes
    Mutant("X1", "lerobot_feelworld/modeling_feelworld.py",
           "return REACH_FRACTION * float(self.visual_step_distance) if",
           "return float(self.visual_step_distance) if",
           "goal_reach -1 takes the whole per-step distance, not its fraction"),
    Mutant("X2", "lerobot_feelworld/modeling_feelworld.py",
           "d = (v[:, 1:] - v[:, :-1]).abs().flatten(2).mean(-1)",
           "d = (v[:, 2:] - v[:, :-2]).abs().flatten(2).mean(-1)",
           "the step distance measured two frames apart"),
    Mutant("X3", "lerobot_feelworld/modeling_feelworld.py",
           "self.model.action_to_state_shift.zero_()",
           "self.model.action_to_state_shift.copy_((a_mean - q_mean) / q_std)",
           "the imagined proprioception back to q[t+1] = a[t]"),
    Mutant("X4", "dataset_tools/sim_demos.py",
           "n_explore = int(round(explore_share * episodes))",
           "n_explore = int(explore_share * episodes)",
           "the explore share rounded down"),
    Mutant("X5", "lerobot_feelworld/goals.py",
           'r.get("perturbation") in (PLAY, EXPLORE)}',
           'r.get("perturbation") == PLAY}',
           "an explore episode can be the default goal"),
    Mutant("X6", "lerobot_feelworld/world_model/model.py",
           'total = total + weights["idm"] * terms["idm"]',
           'total = total + terms["idm"]',
           "the inverse-dynamics term enters without its weight"),
    Mutant("X7", "lerobot_feelworld/planning/cem.py",
           "return m / m.pow(2).sum(dim=1, keepdim=True).sqrt()",
           "return m",
           "coloured noise without its unit-variance normalisation"),
    Mutant("X8", "lerobot_feelworld/eval/ranking.py",
           'world.free_tactile = policy.free_pad_tactile if mode == "free_pad" else saved',
           "world.free_tactile = saved",
           "the probe's free_pad row costs without the measured pad"),
]
# fmt: on


class SnippetError(RuntimeError):
    pass


def check_snippet(tree: Path, m: Mutant) -> str:
    """The file's text; raises SnippetError unless the original occurs exactly once."""
    path = tree / m.file
    if not path.is_file():
        raise SnippetError(f"{m.id}: {m.file} does not exist in {tree}")
    text = path.read_text()
    n = text.count(m.original)
    if n != 1:
        raise SnippetError(
            f"{m.id}: the original snippet occurs {n} times in {m.file} (expected exactly once): "
            f"{m.original!r}; update the mutation list"
        )
    return text


def _env(tree: Path) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(tree), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    env["PYTHONDONTWRITEBYTECODE"] = "1"  # no bytecode of a mutant survives it
    env.setdefault("HF_HUB_OFFLINE", "1")
    env.setdefault("WANDB_MODE", "disabled")
    env.setdefault("MUJOCO_GL", "egl")
    return env


def check_imports(tree: Path, python: str) -> None:
    """The packages must import from `tree` (an editable install elsewhere must not win)."""
    code = "import lerobot_feelworld, dataset_tools; print(lerobot_feelworld.__file__); print(dataset_tools.__file__)"
    out = subprocess.run([python, "-c", code], cwd=tree, env=_env(tree), capture_output=True, text=True)
    if out.returncode:
        raise RuntimeError(f"cannot import the packages in {tree}: {out.stderr[-2000:]}")
    for line in out.stdout.split():
        if not Path(line).resolve().is_relative_to(tree.resolve()):
            raise RuntimeError(
                f"the packages import from {line}, not from {tree}: the mutants would not apply"
            )


_FAILED = re.compile(r"^(FAILED|ERROR) (\S+)", re.M)


def run_pytest(tree: Path, python: str, selection: str, timeout: float) -> tuple[str, str | None, float]:
    """(status, first failing test, seconds): status "passed", "failed" or "timeout"."""
    import shlex

    t0 = time.perf_counter()
    try:
        out = subprocess.run(
            [python, "-m", "pytest", *shlex.split(selection)],
            cwd=tree,
            env=_env(tree),
            capture_output=True,
            text=True,
            timeout=timeout,
        )
    except subprocess.TimeoutExpired:
        return "timeout", None, time.perf_counter() - t0
    seconds = time.perf_counter() - t0
    if out.returncode == 0:
        return "passed", None, seconds
    hit = _FAILED.search(out.stdout)
    first = hit.group(2) if hit else (out.stdout.strip().splitlines() or [f"rc {out.returncode}"])[-1]
    return "failed", first, seconds


def run_mutant(tree: Path, m: Mutant, python: str, selection: str, timeout: float) -> dict:
    text = check_snippet(tree, m)
    path = tree / m.file
    stat = path.stat()
    try:
        path.write_text(text.replace(m.original, m.replacement, 1))
        status, first, seconds = run_pytest(tree, python, selection, timeout)
    finally:
        path.write_text(text)
        os.utime(path, ns=(stat.st_atime_ns, stat.st_mtime_ns))
    result = {
        "killed": status != "passed",
        "status": status,
        "first_failure": first,
        "seconds": round(seconds, 1),
    }
    return {**asdict(m), **result}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("tree", type=Path, help="the checkout to mutate (a git worktree nobody else edits)")
    ap.add_argument("--only", default=None, help="comma-separated mutant ids")
    ap.add_argument("--pytest", default=FAST_LANE, help=f"pytest arguments (default: {FAST_LANE})")
    ap.add_argument("--timeout", type=float, default=600.0, help="seconds per mutant's pytest run")
    ap.add_argument(
        "--python", default=sys.executable, help="the interpreter with the project's dependencies"
    )
    ap.add_argument("--out", type=Path, default=None, help="JSON results")
    ap.add_argument("--check", action="store_true", help="only check that every snippet occurs once")
    ap.add_argument("--no-baseline", action="store_true", help="skip the run on the unmutated tree")
    ap.add_argument("--list", action="store_true", help="print the mutation list and exit")
    args = ap.parse_args(argv)
    tree = args.tree.resolve()
    ids = [m.id for m in MUTANTS]
    if len(set(ids)) != len(ids):
        raise SystemExit("mutants.py: duplicate mutant ids")
    chosen = MUTANTS
    if args.only:
        wanted = args.only.split(",")
        unknown = sorted(set(wanted) - set(ids))
        if unknown:
            raise SystemExit(f"mutants.py: unknown ids {unknown}")
        chosen = [m for m in MUTANTS if m.id in wanted]
    if args.list:
        for m in chosen:
            print(f"{m.id}\t{m.file}\t{m.models}")
        return 0
    errors = []
    for m in chosen:
        try:
            check_snippet(tree, m)
        except SnippetError as e:
            errors.append(str(e))
    if errors:
        print("\n".join(errors), file=sys.stderr)
        return 2
    if args.check:
        print(f"{len(chosen)} mutants: every original snippet occurs exactly once")
        return 0
    check_imports(tree, args.python)
    if not args.no_baseline:
        status, first, seconds = run_pytest(tree, args.python, args.pytest, args.timeout)
        if status != "passed":
            print(
                f"the unmutated tree does not pass the selection ({status}: {first}); refusing",
                file=sys.stderr,
            )
            return 2
        print(f"baseline: passed in {seconds:.0f} s", flush=True)
    results = []
    for m in chosen:
        r = run_mutant(tree, m, args.python, args.pytest, args.timeout)
        results.append(r)
        verdict = "KILLED  " if r["killed"] else "SURVIVED"
        print(f"{m.id:4s} {verdict} {r['seconds']:6.1f} s  {r['first_failure'] or ''}", flush=True)
        if args.out:
            args.out.write_text(json.dumps(results, indent=1))
    killed = sum(r["killed"] for r in results)
    print(f"killed {killed} / {len(results)}")
    survivors = [r["id"] for r in results if not r["killed"]]
    if survivors:
        print("survivors: " + ", ".join(survivors))
    return 0 if not survivors else 1


if __name__ == "__main__":
    sys.exit(main())
