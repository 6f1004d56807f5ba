"""FeelWorldModel: the dynamics and its heads, as a few verbs.

- `step(frames, actions, gate, cache)` -> the next-frame `Prediction` for each input frame;
- `teacher_forcing(frames, actions)` -> predictions of frames 1..T-1 from ground truth, g_t = c_t;
- `rollout(context, past_actions, plan)` -> H imagined steps fed with the model's own outputs,
  for any H (open loop, KV cache, constant cost per step; the evaluation's 80-step rollouts);
- `rollout_reference(...)` -> the same, recomputing the whole sequence at every step (the way
  DINO-WM and V-JEPA 2-AC plan); used to check the cached rollout and as a speed baseline;
- `losses(frames, actions, valid)` -> every term of L_total = L_tf + lambda_roll L_rollout.

Latents live in encoder space: visual (B, T, S, D_v), tactile (B, T, M, d_tau).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import torch
from torch import Tensor, nn

from lerobot_feelworld.world_model import losses as L
from lerobot_feelworld.world_model.dynamics import MODES, Dynamics, KVCache
from lerobot_feelworld.world_model.heads import ContactHead, SlipHead
from lerobot_feelworld.world_model.kernels import DEFAULT_KERNELS, Kernels


@dataclass
class Frames:
    """Frames in latent space. `contact` holds labels (observed) or gates (imagined)."""

    visual: Tensor  # (B, T, S, D_v)
    tactile: Tensor | None  # (B, T, M, d_tau)
    state: Tensor  # (B, T, state_dim), normalised
    contact: Tensor | None  # (B, T) in {0, 1}

    def slice(self, sl: slice) -> Frames:
        return Frames(
            visual=self.visual[:, sl],
            tactile=None if self.tactile is None else self.tactile[:, sl],
            state=self.state[:, sl],
            contact=None if self.contact is None else self.contact[:, sl],
        )

    def repeat(self, r: int) -> Frames:
        """Each row repeated r times, rows grouped ([row0 x r, row1 x r, ...])."""
        if r == 1:
            return self
        return Frames(
            *(
                None if t is None else t.repeat_interleave(r, dim=0)
                for t in (self.visual, self.tactile, self.state, self.contact)
            )
        )

    @staticmethod
    def cat(items: list[Frames]) -> Frames:
        def _cat(ts):
            return None if ts[0] is None else torch.cat(ts, dim=1)

        return Frames(
            visual=_cat([f.visual for f in items]),
            tactile=_cat([f.tactile for f in items]),
            state=_cat([f.state for f in items]),
            contact=_cat([f.contact for f in items]),
        )


@dataclass
class ContextState:
    """The shared context of a rollout: cached keys / values, slip window, last frame."""

    cache: KVCache
    slip_past: Tensor | None  # (B, <=K-1, D) tactile components before the first step
    last: Frames  # (B, 1) the last observed frame


@dataclass
class Prediction:
    """Predicted next frames: readouts of z^o and z^tau."""

    visual: Tensor  # o_hat (B, T, S, D_v)
    tactile: Tensor | None = None  # h_hat (B, T, M, d_tau)
    contact_logit: Tensor | None = None  # (B, T); c_hat = sigmoid
    slip_logit: Tensor | None = None  # (B, T); s_hat = sigmoid
    z_tactile: Tensor | None = None  # sensor-pooled tactile component (B, T, D)

    @staticmethod
    def cat(items: list[Prediction]) -> Prediction:
        def _cat(name):
            ts = [getattr(p, name) for p in items]
            return None if ts[0] is None else torch.cat(ts, dim=1)

        return Prediction(
            *(_cat(n) for n in ("visual", "tactile", "contact_logit", "slip_logit", "z_tactile"))
        )


class FeelWorldModel(nn.Module):
    def __init__(
        self,
        *,
        visual_dim: int,
        n_visual_tokens: int,
        tactile_dim: int,
        n_sensors: int,
        state_dim: int,
        action_dim: int,
        dim: int,
        depth: int,
        heads: int,
        mlp_ratio: float = 4.0,
        temporal_window: int = 12,
        attention: str = "gated",
        use_gate: bool = True,
        hierarchical: bool = True,
        visual_contact: bool = False,
        gate_threshold: float = 0.5,
        slip_kernel: int = 3,
        imagined_proprio: str = "action",
        dropout: float = 0.0,
        residual: bool = False,
        action_conditioning: str = "add",
        inverse_dynamics: bool = False,
    ):
        super().__init__()
        if attention not in MODES:
            raise ValueError(f"attention must be one of {MODES}, got {attention!r}")
        if imagined_proprio == "action" and state_dim != action_dim:
            raise ValueError(
                f"imagined_proprio='action' takes q_(t+1) = a_t, which needs state_dim == action_dim; "
                f"got state {state_dim}, action {action_dim} (use imagined_proprio='hold')"
            )
        # Switches (the policy maps the config's Table I ablation onto them):
        # attention "gated" (Eq. 11-12), "joint" (plain self-attention over all tokens) or
        # "visual" (no tactile tokens); use_gate False holds g = 1; hierarchical adds the
        # contact and slip heads and their losses.
        self.use_tactile = attention != "visual" and n_sensors > 0
        self.use_gate = use_gate
        self.use_hierarchical = hierarchical and self.use_tactile
        # Without tactile tokens (the V-JEPA 2 baseline) a contact head can still read the visual
        # tokens, so that Table II's contact-onset error exists for vision alone. It reads them
        # through a stop-gradient: the baseline's dynamics is trained on the visual loss only.
        self.use_visual_contact = visual_contact and not self.use_tactile
        self.gate_threshold = gate_threshold
        self.imagined_proprio = imagined_proprio
        self.slip_kernel = slip_kernel
        # residual: the heads predict the change of each latent from the frame the dynamics read
        # (o_hat_(t+1) = o_t + H_v(z)), zero-initialised, so that an untrained model copies the
        # last frame; False is the paper's absolute prediction o_hat_(t+1) = H_v(z).
        self.residual = residual
        self.dynamics = Dynamics(
            visual_dim=visual_dim,
            n_visual_tokens=n_visual_tokens,
            tactile_dim=tactile_dim,
            n_sensors=n_sensors if self.use_tactile else 0,
            state_dim=state_dim,
            action_dim=action_dim,
            dim=dim,
            depth=depth,
            heads=heads,
            mlp_ratio=mlp_ratio,
            window=temporal_window,
            mode=attention if self.use_tactile else "visual",
            dropout=dropout,
            # "add" (c_t on the input tokens) or "adaln" (AdaLN-zero in every block), `dynamics`.
            conditioning=action_conditioning,
        )
        self.visual_head = nn.Linear(dim, visual_dim)  # H_v
        if self.use_tactile:
            self.tactile_head = nn.Linear(dim, tactile_dim)  # H_tau (Eq. 3)
        if residual:
            for head in (self.visual_head, getattr(self, "tactile_head", None)):
                if head is not None:
                    nn.init.zeros_(head.weight)
                    nn.init.zeros_(head.bias)
        if self.use_hierarchical or self.use_visual_contact:
            self.contact_head = ContactHead(dim)  # H_c (Eq. 4)
        if self.use_hierarchical:
            self.slip_head = SlipHead(dim, slip_kernel)  # H_s (Eq. 7)
        # Inverse dynamics (`lambda_idm`): a_t from the observed z_t and the *predicted* z_{t+1}
        # (token means of the visual latents, and of the tactile ones where the model has them),
        # so that its loss reaches the dynamics: a prediction that does not depend on a_t cannot
        # tell the head which action was taken (ContactWorld's and PLDM's IDM term; here on the
        # predictions, since the encoders are frozen).
        if inverse_dynamics:
            idm_in = 2 * (visual_dim + (tactile_dim if self.use_tactile else 0))
            self.idm_head = nn.Sequential(nn.Linear(idm_in, dim), nn.GELU(), nn.Linear(dim, action_dim))
        # q_{t+1} from a_t in normalised units: q = a * scale + shift (set from dataset stats).
        self.register_buffer("action_to_state_scale", torch.ones(state_dim))
        self.register_buffer("action_to_state_shift", torch.zeros(state_dim))

    @property
    def depth(self) -> int:
        return self.dynamics.depth

    # Gates
    def gate_from_logits(self, contact_logit: Tensor) -> Tensor:
        """Hard gate g = 1[c_hat >= threshold] (Eq. 12, rollout and inference)."""
        return (torch.sigmoid(contact_logit) >= self.gate_threshold).to(contact_logit.dtype)

    def _gate(self, contact: Tensor | None, like: Tensor) -> Tensor | None:
        """The gate the dynamics sees for frames with contact labels / gates `contact`."""
        if self.dynamics.mode != "gated":
            return None
        if not self.use_gate:
            return torch.ones(like.shape[:2], dtype=like.dtype, device=like.device)
        if contact is None:
            raise ValueError("the contact-gated model needs contact labels for its observed frames")
        return contact.to(like.dtype)

    # One pass of the dynamics
    def step(
        self,
        frames: Frames,
        actions: Tensor,
        cache: KVCache | None = None,
        slip_past: Tensor | None = None,
        kernels: Kernels = DEFAULT_KERNELS,
    ) -> Prediction:
        """frames (B, T), actions (B, T, A) -> predictions of frames 1..T (B, T).

        The gate of each input frame is `frames.contact` (labels for observed frames, hard
        predicted gates for imagined ones).
        """
        gate = self._gate(frames.contact, frames.visual)
        tactile = frames.tactile if self.use_tactile else None
        zo, zt = self.dynamics(frames.visual, tactile, frames.state, actions, gate, cache, kernels)
        pred = Prediction(visual=self.visual_head(zo) + (frames.visual if self.residual else 0))
        if zt is not None:
            pred.tactile = self.tactile_head(zt) + (tactile if self.residual else 0)
            if self.use_hierarchical:
                z_tac = zt.mean(dim=2)  # pool the sensors: (B, T, D)
                pred.z_tactile = z_tac
                pred.contact_logit = self.contact_head(z_tac)
                pred.slip_logit = self.slip_head(z_tac, slip_past)
        elif self.use_visual_contact:
            pred.contact_logit = self.contact_head(zo.mean(dim=2).detach())  # (B, T)
        return pred

    def teacher_forcing(
        self, frames: Frames, actions: Tensor, kernels: Kernels = DEFAULT_KERNELS
    ) -> Prediction:
        """Ground-truth inputs 0..T-2 with g_t = c_t -> predictions of frames 1..T-1."""
        return self.step(
            frames.slice(slice(0, -1)), actions[:, : frames.visual.shape[1] - 1], kernels=kernels
        )

    # Rollouts
    def _imagined_state(self, state: Tensor, action: Tensor) -> Tensor:
        if self.imagined_proprio == "hold":
            return state
        return action * self.action_to_state_scale + self.action_to_state_shift

    def _next_frame(self, pred: Prediction, prev: Frames, action: Tensor, noise: _Noise) -> Frames:
        """Imagined frame from the model's own prediction (Eq. 13: plus context noise)."""
        contact = None
        if pred.contact_logit is not None:
            contact = self.gate_from_logits(pred.contact_logit)
        elif prev.contact is not None:
            contact = torch.ones_like(prev.contact)  # no contact head: the gate is unused
        return Frames(
            visual=noise(pred.visual),
            tactile=noise(pred.tactile),
            state=self._imagined_state(prev.state, action.unsqueeze(1)),
            contact=contact,
        )

    def prepare_context(
        self, context: Frames, past_actions: Tensor, kernels: Kernels = DEFAULT_KERNELS
    ) -> ContextState:
        """Process the C-1 first context frames once; every candidate then shares the result.

        context (B, C) observed frames; past_actions (B, >=C-1, A) the actions between them.
        """
        c = context.visual.shape[1]
        cache = KVCache.empty(self.depth)
        slip_past = None
        if c > 1:
            prefix = self.step(
                context.slice(slice(0, c - 1)), past_actions[:, : c - 1], cache, kernels=kernels
            )
            if prefix.z_tactile is not None and self.slip_kernel > 1:
                slip_past = prefix.z_tactile[:, -(self.slip_kernel - 1) :]
        return ContextState(cache=cache.share(), slip_past=slip_past, last=context.slice(slice(c - 1, c)))

    def imagine(
        self,
        state: ContextState,
        plan: Tensor,
        *,
        noise: _Noise | None = None,
        kernels: Kernels = DEFAULT_KERNELS,
    ) -> Prediction:
        """plan (B*r, H, A): r candidates per context row (rows grouped) -> predictions (B*r, H).

        Step k feeds the dynamics the frame predicted at step k-1 (the last context frame at
        k = 0), with its hard contact gate.
        """
        noise = noise or _Noise(0.0)
        b = state.last.visual.shape[0]
        r = plan.shape[0] // b
        if r * b != plan.shape[0]:
            raise ValueError(f"plan batch {plan.shape[0]} is not a multiple of the context batch {b}")
        cache = state.cache.fork()
        slip_past = None if state.slip_past is None else state.slip_past.repeat_interleave(r, dim=0)
        frame = state.last.repeat(r)
        preds = []
        for k in range(plan.shape[1]):
            pred = self.step(frame, plan[:, k : k + 1], cache, slip_past, kernels=kernels)
            preds.append(pred)
            if pred.z_tactile is not None and self.slip_kernel > 1:
                window = pred.z_tactile if slip_past is None else torch.cat([slip_past, pred.z_tactile], 1)
                slip_past = window[:, -(self.slip_kernel - 1) :]
            if k + 1 < plan.shape[1]:  # no frame is fed after the last step
                frame = self._next_frame(pred, frame, plan[:, k], noise)
        return Prediction.cat(preds)

    def rollout(
        self,
        context: Frames,
        past_actions: Tensor,
        plan: Tensor,
        *,
        noise_std: float = 0.0,
        generator: torch.Generator | None = None,
        kernels: Kernels = DEFAULT_KERNELS,
    ) -> Prediction:
        """Imagine H = plan.shape[1] steps from C observed frames (Sec. III-D), open loop.

        H may be any length (the evaluation's 80-step rollouts): the temporal attention reads a
        window of at most `temporal_window` frames from its cache, so a step costs the same
        whatever its index.

        Context noise (std `noise_std`, Eq. 13) is added to every latent the dynamics reads,
        observed or imagined; pass 0 outside training. Returns predictions of frames
        C..C+H-1, (B*r, H).
        """
        noise = _Noise(noise_std, generator)
        context = replace(context, visual=noise(context.visual), tactile=noise(context.tactile))
        return self.imagine(
            self.prepare_context(context, past_actions, kernels), plan, noise=noise, kernels=kernels
        )

    def rollout_reference(
        self, context: Frames, past_actions: Tensor, plan: Tensor, kernels: Kernels = DEFAULT_KERNELS
    ) -> Prediction:
        """`rollout` without any cache: the whole sequence is recomputed at every step."""
        b, c = context.visual.shape[:2]
        r = plan.shape[0] // b
        frames = context.repeat(r)
        actions = past_actions[:, : c - 1].repeat_interleave(r, dim=0)
        preds = []
        for k in range(plan.shape[1]):
            actions = torch.cat([actions, plan[:, k : k + 1]], dim=1)
            full = self.step(frames, actions, kernels=kernels)
            last = Prediction(
                *(
                    None if t is None else t[:, -1:]
                    for t in (full.visual, full.tactile, full.contact_logit, full.slip_logit, full.z_tactile)
                )
            )
            preds.append(last)
            frames = Frames.cat(
                [frames, self._next_frame(last, frames.slice(slice(-1, None)), plan[:, k], _Noise(0.0))]
            )
        return Prediction.cat(preds)

    # Training objective
    def losses(
        self,
        frames: Frames,
        actions: Tensor,
        valid: Tensor,
        *,
        n_context: int,
        weights: dict[str, float],
        slip: Tensor | None = None,
        noise_std: float,
        focal_alpha: float,
        focal_gamma: float,
        generator: torch.Generator | None = None,
        kernels: Kernels = DEFAULT_KERNELS,
    ) -> tuple[Tensor, dict[str, Tensor]]:
        """L_total = L_tf + lambda_roll * L_rollout (Eq. 10, 14).

        frames (B, W) with W = n_context + R; actions (B, W-1, A); valid (B, W) frames that
        are real (not padding); slip (B, W) labels. Returns the total and every term.
        """
        w = frames.visual.shape[1]
        tf = self.teacher_forcing(frames, actions, kernels)
        tf_valid = valid[:, 1:] & valid[:, :-1]
        tf_slip = slip[:, 1:] if slip is not None else None
        # The slip head's window at teacher-forcing output t covers outputs t-K+1 .. t: the first
        # K-1 outputs of a window would see zero padding, which planning and rollouts never do
        # (they carry the context's real components). They are left out of the slip loss.
        full_window = torch.arange(w - 1, device=valid.device) >= self.slip_kernel - 1
        tf_terms = self._terms(
            tf, frames.slice(slice(1, None)), tf_slip, tf_valid, focal_alpha, focal_gamma, full_window
        )
        total = L.combine(tf_terms, weights)  # L_tf (Eq. 10)
        terms = {f"tf_{name}": value for name, value in tf_terms.items()}
        terms["tf"] = total
        if hasattr(self, "idm_head") and weights.get("idm", 0.0) > 0:
            terms["idm"] = L.inverse_dynamics_loss(
                self.inverse_dynamics(frames, tf), actions[:, : w - 1], tf_valid
            )
            total = total + weights["idm"] * terms["idm"]
        rollout_steps = w - n_context
        if rollout_steps > 0 and weights.get("rollout", 0.0) > 0:
            roll = self.rollout(
                frames.slice(slice(0, n_context)),
                actions[:, : n_context - 1],
                actions[:, n_context - 1 :],
                noise_std=noise_std,
                generator=generator,
                kernels=kernels,
            )
            roll_valid = valid[:, n_context:] & valid[:, n_context - 1 : n_context]
            roll_slip = slip[:, n_context:] if slip is not None else None
            target = frames.slice(slice(n_context, None))
            roll_terms = self._terms(roll, target, roll_slip, roll_valid, focal_alpha, focal_gamma)
            terms.update({f"roll_{name}": value for name, value in roll_terms.items()})
            # Eq. 14: the average over the R steps is the masked mean over the rollout frames.
            terms["rollout"] = L.combine(roll_terms, weights)
            total = total + weights["rollout"] * terms["rollout"]
        return total, terms

    def inverse_dynamics(self, frames: Frames, pred: Prediction) -> Tensor:
        """a_hat_t (B, T, A) from frames 0..T-1 and the predictions of frames 1..T."""
        t = pred.visual.shape[1]
        parts = [frames.visual[:, :t].mean(2), pred.visual.mean(2)]
        if self.use_tactile and pred.tactile is not None and frames.tactile is not None:
            parts += [frames.tactile[:, :t].mean(2), pred.tactile.mean(2)]
        return self.idm_head(torch.cat(parts, dim=-1))

    def _terms(
        self,
        pred: Prediction,
        target: Frames,
        slip: Tensor | None,
        valid: Tensor,
        alpha: float,
        gamma: float,
        slip_window: Tensor | None = None,
    ) -> dict[str, Tensor]:
        """Loss terms of predictions against targets (B, T); `slip_window` (T,) marks the
        outputs whose slip head saw a full window (default: all)."""
        terms = {"vis": L.l1_latent_loss(pred.visual, target.visual, valid)}
        if pred.tactile is not None:
            terms["tis"] = L.l1_latent_loss(pred.tactile, target.tactile, valid)
        if pred.contact_logit is not None:
            terms["contact"] = L.contact_loss(pred.contact_logit, target.contact, valid)
        if pred.slip_logit is not None:
            slip_valid = valid if slip_window is None else valid & slip_window
            terms["slip"] = L.slip_loss(pred.slip_logit, slip, target.contact, slip_valid, alpha, gamma)
        return terms


class _Noise:
    """Gaussian context noise eps ~ N(0, sigma^2 I) (Eq. 13); identity when sigma = 0."""

    def __init__(self, std: float, generator: torch.Generator | None = None):
        self.std = std
        self.generator = generator

    def __call__(self, x: Tensor | None) -> Tensor | None:
        if x is None or self.std == 0.0:
            return x
        eps = torch.randn(x.shape, generator=self.generator, device=x.device, dtype=x.dtype)
        return x + self.std * eps
