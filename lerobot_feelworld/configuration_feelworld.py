"""FeelWorldConfig: every hyperparameter of the FeelWorld paper, registered as `feelworld`.

Equation numbers refer to `paper/feelworld.tex` (FeelWorld: Visuo-Tactile World Model for
Hierarchical Contact Prediction and Planning). Size fields left at `None` take the value of the
chosen `preset`; the resolved values are read through `sizes` (`config.sizes.dim`, ...), so the
config is never rewritten at run time.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, fields, replace

from lerobot.configs import NormalizationMode, PreTrainedConfig
from lerobot.optim import AdamWConfig

from lerobot_feelworld import features as F
from lerobot_feelworld import folded
from lerobot_feelworld.goals import parse_schedule
from lerobot_feelworld.planning.action_space import ACTION_SPACES, ToolSettings
from lerobot_feelworld.planning.costs import BEFORE_CONTACT, COSTS
from lerobot_feelworld.planning.latent_planner import PlannerSettings
from lerobot_feelworld.presets import PRESETS, Sizes
from lerobot_feelworld.world_model.dynamics import CONDITIONINGS
from lerobot_feelworld.world_model.kernels import PRECISIONS

logger = logging.getLogger(__name__)

ABLATIONS = ("full", "no_gate", "no_hierarchical", "visual_only")
# Settings of one deployment, not of the model: left out of saved checkpoints (`for_checkpoint`).
DEPLOYMENT_FIELDS = (
    "plan_trace_path",
    "planner_fast_paths",
    "planner_precision",
    "planner_compile",
    "planner_chunk",
)
GOAL_SOURCE_FIELDS = (
    "goal_dataset_root",
    "goal_dataset_repo_id",
    "goal_episode",
    "goal_frame",
    "goal_image_dir",
)
IMAGINED_PROPRIO = ("action", "hold")
CEM_INIT_MEANS = ("auto", "state", "last_action", "dataset_mean")
CEM_RETURNS = ("best", "mean")
CEM_STD_UNITS = ("normalised", "step")
MAX_DELTA_SOURCES = ("data", "robot", "none")
# `goal_reach=-1`: an entry is reached within this fraction of the data's mean per-step change of
# the visual latent.
REACH_FRACTION = 0.5


@PreTrainedConfig.register_subclass("feelworld")
@dataclass
class FeelWorldConfig(PreTrainedConfig):
    """FeelWorld world model and contact-aware CEM planner.

    Inputs follow the data contract in `lerobot_feelworld.features`: one or more
    `observation.images.<camera>`, `observation.state` (q_t), `action` (a_t),
    `observation.tactile.<sensor>` point clouds, `observation.contact` and `observation.slip`
    labels. Precomputed latents (`observation.latent.visual`,
    `observation.latent.tactile.<sensor>`) replace the frozen encoders when present.
    """

    # Size preset (`presets.py`): "tiny" (tests, seconds on CPU), "realtime_cpu" (replans within
    # 333 ms on the 2-core CPU with cem_samples=64), "small" (CPU demo), "base" (GPU, ViT-L).
    preset: str = "tiny"

    # Inputs
    # Number of observed frames the dynamics model conditions on (9 frames = 1.5 s at 6 fps).
    n_context: int = 9
    # Cameras fed to the model, by name (`observation.images.<name>`); None = every camera in
    # the dataset, in dataset order. The paper uses the left external and the wrist camera.
    cameras: list[str] | None = None
    # Square input size of the visual encoder in pixels (None = preset).
    image_size: int | None = None

    # Frozen visual encoder E_v (Sec. III-A): V-JEPA 2 via `transformers.VJEPA2Model`.
    # Hub id or local path of a checkpoint; None = the preset's (random-initialised for
    # tiny/small, `facebook/vjepa2-vitl-fpc64-256` for base).
    vision_encoder: str | None = None
    # Seed of the random initialisation when no checkpoint is given.
    encoder_seed: int = 0
    # Encoder tokens of each view are average-pooled to a G x G grid (None = preset). The
    # paper does not pool (G = 14 at 224 px); pooling is this project's choice for planning
    # speed, see DESIGN.md's cost model.
    visual_pool_grid: int | None = None

    # Frozen tactile encoder E_tau (Eq. 2): point cloud (N, 3) -> h in R^d_tau, no LayerNorm.
    # Path of a safetensors file with its weights; None = random initialised (FG-CLTP, the
    # paper's encoder, is not public).
    tactile_encoder: str | None = None
    # d_tau, the tactile latent size (None = preset).
    tactile_dim: int | None = None
    tactile_hidden: int | None = None

    # Dynamics transformer W_theta (Eq. 1)
    dim: int | None = None
    depth: int | None = None
    heads: int | None = None
    mlp_ratio: float = 4.0
    dropout: float = 0.0
    # Frames the causal temporal attention reaches: the frame itself and the window - 1 before
    # it. Time is encoded by rotary embeddings (RoPE) on the temporal queries and keys, so a
    # score depends only on the offset between two frames; None = n_context + rollout_steps - 1,
    # the frames one teacher-forcing pass reads, so that every offset a plan or a rollout of
    # any length reads has been trained. Larger values are refused for that reason.
    temporal_window: int | None = None
    # Ablation of Table I: "full", "no_gate" (w/o contact gate: g = 1 always),
    # "no_hierarchical" (naive visuo-tactile fusion, no contact / slip heads),
    # "visual_only" (no tactile input at all, the V-JEPA 2 baseline).
    ablation: str = "full"
    # Hard gate g_t = 1[c_hat_t >= gate_threshold] in rollouts and at inference (Eq. 12).
    gate_threshold: float = 0.5
    # How the frame's state-and-action embedding c_t enters the dynamics (`world_model.dynamics`):
    # "add" adds it once to every input token (the paper's); "adaln" modulates every sublayer of
    # every block with it (AdaLN-zero: shift, scale, gate, zero-initialised; DiT, LeWM), so that
    # the action acts in every block, not only through the residual stream.
    action_conditioning: str = "add"

    # z-score every latent the model reads (observed, cached, goal) with per-dimension statistics
    # of the frozen encoders' latents over the training set (`world.LatentNorm`: the dataset's
    # statistics of a latent cache, else fitted on the first training batch), so that the context
    # noise sigma of Eq. 13, the lambda weights and the planner's distances act on a known scale.
    normalize_latents: bool = True
    # Training on a latent cache: hold its columns in memory and build each sample's window from
    # the batch's `index` (`latent_windows.LatentWindows`) instead of LeRobot's per-item,
    # per-key delta-timestamp reads. LeRobot then loads single frames (no delta indices).
    in_memory_latents: bool = False

    # Heads (Eq. 3-8)
    # Kernel of the causal 1-D convolution of the slip head H_s (Eq. 7).
    slip_kernel: int = 3

    # Loss (Eq. 10, 14)
    lambda_tactile: float = 0.3  # lambda_tau
    lambda_contact: float = 0.03  # lambda_c
    lambda_slip: float = 0.03  # lambda_s
    lambda_rollout: float = 0.5  # lambda_roll
    rollout_steps: int = 4  # R, autoregressive steps of the rollout loss (Eq. 14)
    # Weight of an inverse-dynamics loss (0 = off, no head): a small MLP predicts a_t from the
    # observed latents of frame t and the model's prediction of frame t+1 (`FeelWorldModel.
    # inverse_dynamics`), so that a prediction that ignores a_t costs something; 0.1-1 in
    # ContactWorld and PLDM. Not a paper term.
    lambda_idm: float = 0.0
    context_noise_std: float = 0.007  # sigma of the context noise (Eq. 13), training only
    focal_alpha: float = 0.95  # alpha of the focal slip loss (Eq. 8), positive class
    focal_gamma: float = 2.0  # gamma of the focal slip loss (Eq. 8)
    # Proprioception of imagined frames, which the model does not predict: "action" takes
    # q_{t+1} = a_t (the Imeta-Y1 action is an absolute joint / gripper target in the state's
    # layout), "hold" keeps the last observed q. Used in rollout training and planning alike.
    imagined_proprio: str = "action"
    # Residual heads: predict each latent's change from the frame read (o_hat_(t+1) = o_t + H_v(z),
    # likewise the tactile latent), zero-initialised so that the untrained model copies the last
    # frame. False is the paper's absolute prediction o_hat_(t+1) = H_v(z) (Eq. 3).
    predict_residual: bool = False

    # Planning: contact-aware CEM (Sec. III-E, Algorithm 1, Eq. 15)
    cem_samples: int = 400  # N
    cem_horizon: int = 6  # H_p
    cem_elites: int = 8  # K
    cem_iterations: int = 8  # I
    n_action_steps: int = 2  # actions executed before replanning
    # sigma_0, in `cem_init_std_unit`s. 0.3, not Algorithm 1's 1.0: with the twin as the world
    # model (`feelworld-oracle`) 0.3 grasps and lifts the chip, 1.0 makes the executed tool point
    # jitter by several mm around a 4 mm plate (measured rows in the project notes).
    cem_init_std: float = 0.3
    # "normalised": sigma_0 in normalised action units (the paper's Algorithm 1); "step": in units
    # of the per-step change bound `action_max_delta` of each dimension (what one control step
    # can do), so that sigma_0 = 1 spreads the candidates over one step's reach.
    cem_init_std_unit: str = "normalised"
    # Colour of the CEM's sampling noise along the horizon (`cem.colored_noise_matrix`, iCEM):
    # 0 = white (Algorithm 1), 2 = close to a random walk (smooth, correlated steps). Not measured
    # in closed loop yet: the default stays the paper's.
    cem_noise_beta: float = 0.0
    # The executed sequence: "best", the lowest-cost candidate seen (Algorithm 1), or "mean", the
    # final Gaussian's mean (the elites' average: smoother, what TD-MPC and DINO-WM execute).
    cem_return: str = "best"
    # mu_0 of Algorithm 1, the same at every step of the horizon (the Imeta-Y1 action is an
    # absolute joint / gripper target, so "stay where you are" is the neutral plan):
    # "auto" = "last_action"; "last_action" = the last executed command (the current state before
    # the first one, if sizes match; else the dataset's mean action), as the twin oracle centres
    # it: while the gripper squeezes, the measured opening is about 6 mm wider than the command,
    # so a plan centred on the measured state lets go; "state" = the action that holds the
    # robot's measured state q_t (q_t plus the data's mean offset E[a] - E[q], `state_as_action`);
    # "dataset_mean" = the normalised zero, i.e. the dataset's mean action. Tool space always
    # counts its displacements from the last command (the state before the first one).
    cem_init_mean: str = "auto"
    cem_min_std: float = 0.05  # floor of the refitted std, normalised units (joint space)
    # The space the CEM searches (`planning.action_space`): "tool", per planned step a bounded
    # tool-point displacement (x, y, z; yaw with `tool_sample_yaw`) and a gripper change, turned
    # into absolute joint targets by the arm's IK (`kinematics`), as the field's manipulation
    # planners sample end-effector deltas; "joint", the absolute joint / gripper targets
    # themselves (the paper's Algorithm 1); "auto" = "tool" for the Imeta-Y1's 7-D action, else
    # "joint". The model and the robot see joint targets either way.
    planner_action_space: str = "auto"
    # Tool space: sigma_0 and the per-step bound in units of the data's per-step change (the 90th
    # percentile of the training actions' moving steps, `step_stats`, kept with the checkpoint):
    # tool point (m), yaw (rad), gripper (mm).
    # The defaults are `planning.action_space.ToolSettings`' (one place; the oracle's `Protocol`,
    # plain data without torch, repeats them and a test holds the three equal).
    tool_init_std: float = ToolSettings.init_std
    tool_step_bound: float = ToolSettings.step_bound
    tool_sample_yaw: bool = ToolSettings.sample_yaw
    # Tool space: floor of the refitted std of the displacement, in mm (below the USB socket's
    # 0.2 mm clearance), and of the gripper change, in mm.
    tool_min_std_mm: float = ToolSettings.min_std_mm
    tool_min_std_gripper_mm: float = ToolSettings.min_std_gripper_mm
    # Tool space: damped-least-squares iterations on all planned steps at once (from a first-order
    # guess; `benchmarks/bench_plan.py` measures their share of a replan).
    tool_ik_iters: int = ToolSettings.ik_iters
    planner_cost: str = "contact_aware"  # Table III: "contact_aware", "visual_only", "naive"
    # w_tau and w_s of Eq. 15 (the paper gives no values). On z-scored latents the gated terms
    # charge a touching candidate its tactile distance to the goal and a candidate that does not
    # touch nothing; at 1.0 that reversed the ranking near the grasp. With the twin as a perfect
    # model on the closed-loop CPU recipe's chip checkpoint (feelworld-ranking-probe, seeds
    # 400000-400001, goal 3 ahead) Eq. 15 ranked candidates against task progress at 0.25 with
    # 1.0, 0.77 with 0.1 and 0.80 on its visual term alone.
    w_tactile: float = 0.1
    w_slip: float = 0.1
    # A step with no predicted contact, in the contact-aware cost (`planning.costs.BEFORE_CONTACT`):
    # "zero" pays nothing for touch (the paper's Eq. 15, which pays a candidate for not touching
    # near a grasp), "free_pad" pays w_tau times the distance from an untouched pad's tactile
    # latent (`free_pad_tactile`, the mean over the training frames without contact) to the goal's.
    tactile_before_contact: str = "zero"
    # Departure from Algorithm 1 (off by default): start each replan from the previous mean,
    # shifted by the executed steps, instead of mu_0 = 0.
    cem_warm_start: bool = False
    cem_seed: int = 0
    # Planning kernels (speed only; `benchmarks/bench_plan.py` measures them):
    # `planner_fast_paths` False runs the plain reference attention (the same plans, tested);
    # `planner_precision` "bfloat16" runs the imagined rollouts under bf16 autocast (GPU; costs
    # and CEM stay in float32), "float32" does not.
    # `planner_compile` runs the per-frame steps of imagined frames through torch.compile (the
    # first plan of each shape compiles: tens of seconds on CPU; off by default).
    # `planner_chunk` candidates are imagined at once per context row (the same plans, tested);
    # 0 = auto: all of them on GPU, on CPU as many as keep one activation within 1 MiB
    # (`Kernels.chunk_for`; 60 for `small`, all 400 for `tiny`).
    # These four are deployment settings: not saved with a checkpoint (`for_checkpoint`).
    planner_fast_paths: bool = True
    planner_precision: str = "float32"
    planner_compile: bool = False
    planner_chunk: int = 0
    # Action bounds in the dataset's units; None = the dataset's min / max action.
    action_low: list[float] | None = None
    action_high: list[float] | None = None
    # Largest change of each action dimension from one control step to the next, in the
    # dataset's units. Candidates are clipped step by step, from the last executed action (the
    # current state before the first). Given, it is used as it is; None = `action_max_delta_source`.
    action_max_delta: list[float] | None = None
    # Where the bound comes from when `action_max_delta` is not given: "data" = from the training
    # dataset, stored with the checkpoint (buffer `data_step_bound`: 2 x the 99th percentile of
    # |a[t+1] - a[t]| per dimension, within 10-100% of the robot's bound; `step_stats.
    # action_step_bound`), so that a plan never asks for a step the demonstrations never took and
    # the robot never clips it; the robot's bound where the policy has no dataset statistics;
    # "robot" = the bound the Imeta-Y1 robot and its twin enforce (`features.
    # IMETA_Y1_MAX_STEP_DELTA`, per arm for a 14-D two-arm action); "none" = unbounded.
    action_max_delta_source: str = "data"
    # Goal of planning, stored with the checkpoint by `set_goal` (see `goals.py`): frame
    # `goal_frame` (-1 = the last) of episode `goal_episode` of the goal dataset. `goal_episode`
    # None = chosen (`goals.choose_goal_episode`): the first successful episode when the dataset
    # records outcomes (`meta/feelworld_episodes.jsonl`), else episode 0.
    goal_dataset_root: str | None = None
    goal_dataset_repo_id: str | None = None
    goal_episode: int | None = None
    goal_frame: int = -1
    # Or a goal from files (`goals.goal_observations_from_files`), instead of a dataset: a folder
    # with `<camera>.png` per camera (and `<sensor>.npy`, the (N, 3) cloud in mm, per tactile
    # sensor) for one goal, or numbered sub-folders `0/`, `1/`, ... of those for a schedule,
    # planned through in order like any schedule (`goal_budget`, `goal_reach`).
    goal_image_dir: str | None = None
    # Goal schedule taken from the goal episode (`goals.schedule_frames`): "final" (its frame
    # `goal_frame` only, the paper's single task subgoal), "every:K" (frames K, 2K, ... and the
    # last) or "phases" (pre-grasp, first contact, grasp closed, last, from its contact and
    # gripper streams). The planner plans toward the current entry and moves to the next after
    # `goal_budget` control steps, or sooner when the observed visual latent is within
    # `goal_reach` (mean absolute distance in the visual latents; 0 = budget only) of it; the
    # last entry holds. -1 = from the data: `REACH_FRACTION` of the mean distance between
    # consecutive training frames' visual latents (buffer `visual_step_distance`, measured during
    # training and saved with the checkpoint; 0, budget only, where it was not measured), i.e. an
    # entry counts as reached within half of what one control step of the data changes.
    # "final" stays the default (the paper's single subgoal; `goal_frame` keeps its meaning), but
    # with the twin as the world model the final goal alone is a myopic trap (the tool hovers
    # above the untouched object) and "every:3" with a budget of 4 succeeds (`feelworld-oracle`,
    # measured rows in the project notes): recipes that plan a grasp should set "every:3".
    goal_schedule: str = "final"
    # 0 = the schedule's spacing (K of every:K: an entry is current no longer than the expert took
    # to get there from the one before; 4 for final / phases), `goals.resolve_budget`. A budget
    # of 4 on every:3 made the lifted subgoal current at about step 40 of 50.
    goal_budget: int = 0
    goal_reach: float = -1.0
    goal_capacity: int = 32  # entries a checkpoint can hold (the size of its goal buffers)
    # Opt-in per-replan trace (Fig. 6): path of a JSON-lines file to which every replan appends
    # the executed plan's cost, its tactile part and the predicted contact / gate over the
    # horizon (`lerobot_feelworld.plan_trace`); None = off. A deployment setting, not saved with
    # a checkpoint; so are the goal dataset fields once the goal latents are in the checkpoint.
    plan_trace_path: str | None = None

    # Normalisation: only the state and the action are mean/std normalised (see
    # `features.is_normalised_key`); images go to the encoder's own normalisation, tactile
    # points stay in mm, contact and slip stay binary.
    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.IDENTITY,
            "STATE": NormalizationMode.MEAN_STD,
            "ACTION": NormalizationMode.MEAN_STD,
        }
    )

    # Training preset (LeRobot's `use_policy_training_preset`)
    optimizer_lr: float = 3e-4
    optimizer_weight_decay: float = 0.01
    optimizer_grad_clip_norm: float = 1.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.preset not in PRESETS:
            raise ValueError(f"preset must be one of {sorted(PRESETS)}, got {self.preset!r}")
        if self.ablation not in ABLATIONS:
            raise ValueError(f"ablation must be one of {ABLATIONS}, got {self.ablation!r}")
        if self.planner_precision not in PRECISIONS:
            raise ValueError(f"planner_precision must be one of {PRECISIONS}, got {self.planner_precision!r}")
        if self.planner_chunk < 0:
            raise ValueError(f"planner_chunk must be >= 0 candidates (0 = auto), got {self.planner_chunk}")
        if self.planner_cost not in COSTS:
            raise ValueError(f"planner_cost must be one of {COSTS}, got {self.planner_cost!r}")
        if self.action_conditioning not in CONDITIONINGS:
            raise ValueError(
                f"action_conditioning must be one of {CONDITIONINGS}, got {self.action_conditioning!r}"
            )
        if self.imagined_proprio not in IMAGINED_PROPRIO:
            raise ValueError(
                f"imagined_proprio must be one of {IMAGINED_PROPRIO}, got {self.imagined_proprio!r}"
            )
        if self.n_context < 1:
            raise ValueError(f"n_context must be >= 1, got {self.n_context}")
        if not 0 <= self.cem_noise_beta <= 4:
            raise ValueError(f"cem_noise_beta must be in [0, 4], got {self.cem_noise_beta}")
        if self.lambda_idm < 0:
            raise ValueError(f"lambda_idm must be >= 0, got {self.lambda_idm}")
        if self.rollout_steps < 0:
            raise ValueError(f"rollout_steps must be >= 0, got {self.rollout_steps}")
        if self.slip_kernel < 1:
            raise ValueError(f"slip_kernel must be >= 1, got {self.slip_kernel}")
        if not 0.0 < self.gate_threshold < 1.0:
            raise ValueError(f"gate_threshold must be in (0, 1), got {self.gate_threshold}")
        if not 0.0 <= self.focal_alpha <= 1.0:
            raise ValueError(f"focal_alpha must be in [0, 1], got {self.focal_alpha}")
        if self.cem_elites < 1 or self.cem_elites > self.cem_samples:
            raise ValueError(
                f"cem_elites must be in [1, cem_samples={self.cem_samples}], got {self.cem_elites}"
            )
        if self.n_action_steps < 1 or self.n_action_steps > self.cem_horizon:
            raise ValueError(
                f"n_action_steps must be in [1, cem_horizon={self.cem_horizon}], got {self.n_action_steps}"
            )
        trained = self.trained_window
        if self.temporal_window is not None and not 1 <= self.temporal_window <= trained:
            raise ValueError(
                f"temporal_window must be in [1, n_context + rollout_steps - 1 = {trained}] (the frame "
                f"offsets teacher forcing trains), got {self.temporal_window}"
            )
        parse_schedule(self.goal_schedule)  # names the field on a bad value
        if self.goal_image_dir is not None and (self.goal_dataset_root or self.goal_dataset_repo_id):
            raise ValueError(
                "give one goal source: goal_image_dir or goal_dataset_root / goal_dataset_repo_id, not both"
            )
        if self.goal_budget < 0 or self.goal_capacity < 1:
            raise ValueError(
                f"goal_budget must be >= 0 (0 = the schedule's spacing) and goal_capacity >= 1, got "
                f"{self.goal_budget}, {self.goal_capacity}"
            )
        if self.cem_return not in CEM_RETURNS:
            raise ValueError(f"cem_return must be one of {CEM_RETURNS}, got {self.cem_return!r}")
        if self.cem_init_std_unit not in CEM_STD_UNITS:
            raise ValueError(
                f"cem_init_std_unit must be one of {CEM_STD_UNITS}, got {self.cem_init_std_unit!r}"
            )
        if self.goal_reach < 0 and self.goal_reach != -1:
            raise ValueError(
                f"goal_reach must be >= 0 (a distance) or -1 (from the data), got {self.goal_reach}"
            )
        if self.action_max_delta_source not in MAX_DELTA_SOURCES:
            raise ValueError(
                f"action_max_delta_source must be one of {MAX_DELTA_SOURCES}, got {self.action_max_delta_source!r}"
            )
        if (
            self.cem_init_std_unit == "step"
            and self.action_max_delta is None
            and self.action_max_delta_source == "none"
        ):
            raise ValueError(
                "cem_init_std_unit='step' needs a per-step bound (the unit): give action_max_delta or an "
                "action_max_delta_source other than 'none'"
            )
        if self.tactile_before_contact not in BEFORE_CONTACT:
            raise ValueError(
                f"tactile_before_contact must be one of {BEFORE_CONTACT}, got {self.tactile_before_contact!r}"
            )
        if self.planner_action_space not in ACTION_SPACES:
            raise ValueError(
                f"planner_action_space must be one of {ACTION_SPACES}, got {self.planner_action_space!r}"
            )
        for name in ("tool_init_std", "tool_step_bound", "tool_min_std_mm", "tool_min_std_gripper_mm"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if self.tool_ik_iters < 1:
            raise ValueError(f"tool_ik_iters must be >= 1, got {self.tool_ik_iters}")
        if self.cem_init_mean not in CEM_INIT_MEANS:
            raise ValueError(f"cem_init_mean must be one of {CEM_INIT_MEANS}, got {self.cem_init_mean!r}")
        if self.action_max_delta is not None and any(not d > 0 for d in self.action_max_delta):
            raise ValueError(f"action_max_delta must be positive, got {self.action_max_delta}")
        sizes = self.sizes
        if sizes.dim % sizes.heads != 0:
            raise ValueError(f"dim={sizes.dim} must be divisible by heads={sizes.heads}")
        if self.planner_cost == "contact_aware" and not self.use_hierarchical:
            raise ValueError(
                f"planner_cost='contact_aware' needs the contact head, which ablation={self.ablation!r} "
                "does not have; use planner_cost='visual_only' (or 'naive' with tactile input)"
            )
        if self.planner_cost == "naive" and not self.use_tactile:
            raise ValueError(
                "planner_cost='naive' needs tactile predictions; ablation='visual_only' has none"
            )
        if (self.action_low is None) != (self.action_high is None):
            raise ValueError("action_low and action_high must be given together")
        if self.goal_episode is not None and self.goal_episode < 0:
            raise ValueError(
                f"goal_episode must be an episode index >= 0 (or None to choose), got {self.goal_episode}"
            )

    # Resolved sizes (preset values unless overridden), one name each: the config field's.
    def step_bound(self, action_dim: int, data_bound: list[float] | None = None) -> list[float] | None:
        """The per-step bound for an action of `action_dim` values (None = unbounded): the given
        `action_max_delta` (the Imeta-Y1's bound applies to each arm of a 14-D two-arm action),
        else by `action_max_delta_source`, with `data_bound` the training data's (None where the
        policy has none: the robot's bound then)."""
        d = self.action_max_delta
        if d is None:
            source = self.action_max_delta_source
            if source == "data" and data_bound is not None:
                return list(data_bound)
            if source == "none":
                return None
            robot = F.robot_step_bound(action_dim)
            return None if robot is None else list(robot)
        if len(d) == action_dim:
            return list(d)
        if action_dim == 2 * len(d) and tuple(d) == F.IMETA_Y1_MAX_STEP_DELTA:
            return list(d) * 2
        raise ValueError(
            f"action_max_delta needs {action_dim} values (one per action dimension), got {len(d)}"
        )

    @property
    def sizes(self) -> Sizes:
        """The preset's sizes with every field set here taking precedence."""
        preset = PRESETS[self.preset]
        arch = preset["vision_encoder_arch"]
        return Sizes(
            **{
                name: preset[name] if getattr(self, name) is None else getattr(self, name)
                for name in (
                    "vision_encoder",
                    "image_size",
                    "visual_pool_grid",
                    "tactile_dim",
                    "tactile_hidden",
                )
                + ("dim", "depth", "heads")
            },
            # A copy: presets share their encoder dicts (`presets.SMALL_ENCODER`).
            vision_encoder_arch=None if arch is None else dict(arch),
        )

    # Ablation switches (Table I)
    @property
    def use_tactile(self) -> bool:
        return self.ablation != "visual_only"

    @property
    def use_hierarchical(self) -> bool:
        """Contact and slip heads with their losses, and the asymmetric attention."""
        return self.ablation in ("full", "no_gate")

    @property
    def use_gate(self) -> bool:
        return self.ablation == "full"

    @property
    def attention_mode(self) -> str:
        """Attention of the dynamics blocks: "gated" (Eq. 11-12), "joint" or "visual"."""
        return {"full": "gated", "no_gate": "gated", "no_hierarchical": "joint", "visual_only": "visual"}[
            self.ablation
        ]

    # Features
    @property
    def camera_keys(self) -> list[str]:
        available = [k for k in self.input_features if k.startswith(F.IMAGE_PREFIX)]
        if self.cameras is None:
            return available
        return [F.image_key(c) for c in self.cameras]

    @property
    def tactile_sensors(self) -> list[str]:
        """Sensor names, from the point-cloud or the latent features of the dataset."""
        if not self.use_tactile:
            return []
        names = [F.sensor_of(k) for k in self.input_features if F.is_tactile_key(k)]
        if not names:
            names = [F.sensor_of(k) for k in self.input_features if k.startswith(F.TACTILE_LATENT_PREFIX)]
        return names

    @property
    def trained_window(self) -> int:
        """Frames one teacher-forcing pass reads: every offset 0 .. this - 1 is trained."""
        return max(1, self.n_context + self.rollout_steps - 1)

    @property
    def attention_window(self) -> int:
        return self.trained_window if self.temporal_window is None else self.temporal_window

    @property
    def window(self) -> int:
        """Frames per training sample: the context plus the R rollout targets."""
        return self.n_context + self.rollout_steps

    @property
    def window_deltas(self) -> list[int]:
        # Frames t-8 .. t+R (current frame t at position n_context - 1).
        return list(range(-(self.n_context - 1), self.rollout_steps + 1))

    @property
    def action_window_deltas(self) -> list[int]:
        # a_{t-8} .. a_{t+R-1}: the action taken at each frame that has a successor.
        return list(range(-(self.n_context - 1), self.rollout_steps))

    @property
    def observation_delta_indices(self) -> list[int] | None:
        # With in_memory_latents the policy builds the windows itself: LeRobot loads single frames.
        return None if self.in_memory_latents else self.window_deltas

    @property
    def action_delta_indices(self) -> list[int] | None:
        return None if self.in_memory_latents else self.action_window_deltas

    @property
    def reward_delta_indices(self) -> None:
        return None

    def planner_settings(self) -> PlannerSettings:
        """The CEM and cost settings of this config (Algorithm 1, Eq. 15)."""
        return PlannerSettings.from_config(self)

    def for_checkpoint(self, goal_is_set: bool) -> FeelWorldConfig:
        """This config as a checkpoint saves it: deployment settings (`DEPLOYMENT_FIELDS`: the
        plan trace and the planning kernels; the goal dataset too where the goal latents are
        already in the checkpoint) at their defaults, so that they do not travel with the model."""
        names = DEPLOYMENT_FIELDS + (GOAL_SOURCE_FIELDS if goal_is_set else ())
        defaults = {f.name: f.default for f in fields(self) if f.name in names}
        return replace(self, **defaults)

    def get_optimizer_preset(self) -> AdamWConfig:
        return AdamWConfig(
            lr=self.optimizer_lr,
            weight_decay=self.optimizer_weight_decay,
            grad_clip_norm=self.optimizer_grad_clip_norm,
        )

    def get_scheduler_preset(self) -> None:
        return None

    def set_dataset_feature_metadata(self, dataset_features: dict) -> None:
        """LeRobot's `make_policy` calls this with the dataset's features, names included, after it
        set `input_features` from their shapes. A dataset recorded by stock `lerobot-record` /
        `lerobot-rollout` (tactile, contact and slip folded into `observation.state`) is recognised
        by those names and trains as it is: the inputs become the contract's (`folded`), and the
        pre-processor splits each batch's state into them."""
        try:
            layout = folded.dataset_layout(dataset_features)
        except folded.FoldedStateError as e:
            raise ValueError(f"dataset {e}") from None
        if layout is None:
            return
        state = self.input_features.get(F.STATE_KEY)
        if state is not None and tuple(state.shape) not in ((layout.width,), (len(layout.joints),)):
            raise ValueError(
                f"the dataset's folded '{F.STATE_KEY}' has {layout.width} values, the policy's inputs say "
                f"{tuple(state.shape)}"
            )
        self.input_features = folded.unfolded_input_features(self.input_features, layout)
        logger.info(
            "'%s' holds the tactile data folded in (%d values, stock lerobot-record layout): training on "
            "the joints (%d), %s and the contact and slip labels, split by the pre-processor",
            F.STATE_KEY,
            layout.width,
            len(layout.joints),
            ", ".join(f"{s} ({n} points)" for s, n in layout.points.items()),
        )

    def validate_features(self) -> None:
        images = [k for k in self.input_features if k.startswith(F.IMAGE_PREFIX)]
        has_visual_latent = F.VISUAL_LATENT_KEY in self.input_features
        if not images and not has_visual_latent:
            raise ValueError(
                "FeelWorld needs at least one 'observation.images.<camera>' feature or "
                f"'{F.VISUAL_LATENT_KEY}'; found input features {sorted(self.input_features)}"
            )
        for key in self.camera_keys:
            if not has_visual_latent and key not in self.input_features:
                raise ValueError(f"camera '{key}' (from `cameras`) is not in the dataset's features {images}")
        if F.STATE_KEY not in self.input_features:
            raise ValueError(f"FeelWorld needs '{F.STATE_KEY}' among the input features")
        if self.in_memory_latents and not has_visual_latent:
            raise ValueError(
                f"in_memory_latents=true trains on a latent cache ('{F.VISUAL_LATENT_KEY}', from "
                f"feelworld-cache-latents); the dataset has images instead: {images}"
            )
        if F.ACTION_KEY not in self.output_features:
            raise ValueError(f"FeelWorld needs '{F.ACTION_KEY}' among the output features")
        if self.use_tactile:
            if not self.tactile_sensors:
                raise ValueError(
                    f"ablation={self.ablation!r} needs tactile input ('{F.TACTILE_PREFIX}<sensor>'); "
                    + (
                        F.folded_tactile_hint(self.input_features)
                        or "the dataset has none. Use --policy.ablation=visual_only for a vision-only dataset."
                    )
                )
            if self.use_hierarchical:
                for key in F.LABEL_KEYS:
                    if key not in self.input_features:
                        raise ValueError(f"ablation={self.ablation!r} needs the label '{key}' in the dataset")
