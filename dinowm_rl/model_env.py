"""``DinoWMEnv``: the trained world model as a TorchRL ``ModelBasedEnvBase``.

State (all observation keys, so TorchRL planners carry and expand them)::

    visual_history   (H, P, E)  encoder latents of the last frames, left-aligned
    proprio_history  (H, p_e)   their proprio embeddings
    action_history   (H, A)     action tokens taken at those frames; the slot of the latest frame
                                is filled by the action being applied
    history_len      (1,)       number of valid slots (1 at an episode's start, then up to H)
    goal_visual      (P, E)     the goal image's latent;  goal_proprio (p_e,) its proprio embedding
    goal_distance    (1,)       d(z_latest, goal) = MSE_visual + alpha * MSE_proprio

Reward (``planning_cost``, TorchRL planners maximise the summed reward):

* ``final`` (default, the paper's cost): the telescoping ``d(z_t, g) - d(z_{t+1}, g)``, which sums
  over a horizon to ``d(z_0, g) - d(z_T, g)``, so candidates rank by the final-step distance;
* ``horizon_sum``: ``-d(z_{t+1}, g)``, so candidates rank by the distance summed over every step of
  the horizon (arriving early is better than arriving at the horizon's end).

The parts form a ``torchrl.modules.WorldModel``: ``encode`` is the :class:`Observer` (frozen
encoder + normalisers), ``dynamics`` is :class:`LatentTransition`, the reward head is
:class:`GoalDistanceReward`; the env steps its ``step_module``. The closed loop talks to the
env only through :meth:`DinoWMEnv.initial_state`, :meth:`DinoWMEnv.observe` and
:meth:`DinoWMEnv.to_env_actions`, so it never handles patches, history slots or normalisers.
"""
from __future__ import annotations

import contextlib

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.modules import WorldModel

from dinowm_rl.models.observation import Observer
from dinowm_rl.models.world_model import DinoWorldModel
from dinowm_rl.planning_env import PlanningEnvBase

HISTORY_KEYS = ["visual_history", "proprio_history", "action_history", "history_len"]
GOAL_KEYS = ["goal_visual", "goal_proprio"]


def precision_context(precision: str, device: torch.device):
    """``fp32`` runs as is; ``bf16`` autocasts matmuls (2-3x faster on CPUs with avx512_bf16)."""
    if precision == "fp32":
        return contextlib.nullcontext()
    if precision == "bf16":
        return torch.autocast(device_type=torch.device(device).type, dtype=torch.bfloat16)
    raise ValueError(f"eval.precision must be 'fp32' or 'bf16', got {precision!r}")


class LatentTransition(nn.Module):
    """Advances the latent history by one predicted frame (a TensorDictModule body)."""

    def __init__(self, world_model: DinoWorldModel, precision: str = "fp32", share_prefix: bool = True,
                 max_batch: int = 0):
        super().__init__()
        self.world_model = world_model
        self.precision = precision
        self.share_prefix = share_prefix  # compute history frames common to all candidates once
        self.max_batch = max_batch  # rows (episodes x candidates) per predictor call; 0: no cap. Bounds memory.

    def forward(self, visual, proprio, actions, history_len, action):
        # sharing the history's frames across candidates is exact only under the causal mask
        share = self.share_prefix and getattr(self.world_model.predictor, "causal", True)
        shared = self._shared_prefix(visual, proprio, actions, history_len) if share else 0
        batch = history_len.shape[:-1]
        visual = visual.reshape(-1, *visual.shape[-3:])  # (N, H, P, E)
        proprio = proprio.reshape(-1, *proprio.shape[-2:])  # (N, H, p_e)
        actions = actions.reshape(-1, *actions.shape[-2:]).clone()  # (N, H, A)
        n = history_len.reshape(-1).long()  # (N,)
        rows = torch.arange(n.numel(), device=n.device)
        actions[rows, n - 1] = action.reshape(-1, actions.shape[-1]).to(actions.dtype)

        next_visual = torch.empty_like(visual[:, 0])
        next_proprio = torch.empty_like(proprio[:, 0])
        with precision_context(self.precision, visual.device):
            if shared:
                # Planner candidates (last batch dim) share their oldest frames: computed once.
                t, c = int(n[0]), batch[-1]
                grouped = [x[:, :t].reshape(-1, c, t, *x.shape[2:]) for x in (visual, proprio, actions)]
                step = max(1, self.max_batch // c) if self.max_batch else grouped[0].shape[0]  # groups per call
                z, p = zip(*(self.world_model.predict_next_shared(*(g[i : i + step] for g in grouped), shared=shared)
                             for i in range(0, grouped[0].shape[0], step)))
                next_visual.copy_(torch.cat(z).reshape_as(next_visual))
                next_proprio.copy_(torch.cat(p).reshape_as(next_proprio))
            else:
                # One predictor call per history length present (planning batches have one),
                # in chunks of at most max_batch rows.
                for t in n.unique().tolist():
                    rows_t = (n == t).nonzero().squeeze(-1)
                    step = self.max_batch or len(rows_t)
                    for chunk in rows_t.split(step):
                        z, p = self.world_model.predict_next(visual[chunk, :t], proprio[chunk, :t], actions[chunk, :t])
                        next_visual[chunk], next_proprio[chunk] = z.to(visual.dtype), p.to(proprio.dtype)

        return push_frame(visual, proprio, actions, n, next_visual, next_proprio, batch)


    @staticmethod
    def _shared_prefix(visual, proprio, actions, history_len) -> int:
        """How many oldest history slots are identical along the last batch dimension (where
        TorchRL planners put their candidates); 0 when that does not apply.

        The newest slot never counts: this step writes each candidate's own action there.
        Slots are compared oldest first, cheapest tensor first, stopping at the first that
        differs, so steps with nothing shared cost one comparison of an action slot.
        """
        dims = history_len.dim()  # batch dims + 1
        if dims < 2 or history_len.shape[-2] < 2:
            return 0
        n = history_len.reshape(-1)
        t = int(n[0])
        if t < 2 or bool(n.min() != n.max()):
            return 0
        shared = 0
        while shared < t - 1 and all(_slot_equal(x, dims, shared) for x in (actions, proprio, visual)):
            shared += 1
        return shared


def push_frame(visual, proprio, actions, n, new_visual, new_proprio, batch) -> tuple[torch.Tensor, ...]:
    """Append a frame (predicted or observed) to flat histories ``(N, H, ...)`` of ``n`` valid
    slots; returns the histories reshaped to ``batch`` and the new ``history_len``."""
    h = visual.shape[1]
    full = n >= h
    slot = n.clamp(max=h - 1)
    all_full, none_full = bool(full.all()), not bool(full.any())
    out = []
    for hist, new in ((visual, new_visual), (proprio, new_proprio), (actions, torch.zeros_like(actions[:, 0]))):
        out.append(_push(hist, new, full, slot, all_full, none_full).reshape(*batch, *hist.shape[1:]))
    new_len = torch.where(full, n, n + 1).reshape(*batch, 1)
    return (*out, new_len)


def _slot_equal(hist: torch.Tensor, dims: int, slot: int) -> bool:
    """Whether history slot ``slot`` is equal across the last batch dimension.
    ``hist``: ``(*B, H, ...)`` with ``len(B) == dims - 1``."""
    h = hist.select(dims - 1, slot)  # (*B, ...)
    return bool((h == h.narrow(dims - 2, 0, 1)).all())


def _push(hist, new, full, slot, all_full: bool, none_full: bool) -> torch.Tensor:
    """Append ``new`` ``(N, ...)`` to ``hist`` ``(N, H, ...)``: written after the last valid slot,
    or shifting the window left where it is full. Planning batches are uniformly one or the
    other, so only the needed branch is built."""
    if all_full:
        return torch.cat([hist[:, 1:], new.unsqueeze(1)], dim=1)
    written = hist.clone()
    written[torch.arange(len(slot), device=slot.device), slot] = new
    if none_full:
        return written
    shifted = torch.cat([hist[:, 1:], new.unsqueeze(1)], dim=1)
    return torch.where(full.view(-1, *([1] * (hist.dim() - 1))), shifted, written)


def latent_goal_distance(visual, proprio, goal_visual, goal_proprio, alpha: float) -> torch.Tensor:
    """``MSE(visual, goal) + alpha * MSE(proprio, goal)`` over the feature dims: ``(*B, 1)``."""
    d = (visual - goal_visual).pow(2).flatten(-2).mean(-1, keepdim=True)
    if alpha:
        d = d + alpha * (proprio - goal_proprio).pow(2).mean(-1, keepdim=True)
    return d


def newest_slot(history: torch.Tensor, history_len: torch.Tensor, trailing: int) -> torch.Tensor:
    """Each row's newest filled slot of ``history`` ``(*B, H, *rest)`` (``trailing = len(rest)``),
    given ``history_len`` ``(*B, 1)``: a view when every row has the same length (the usual case
    in planning), a gather otherwise."""
    lengths = history_len.long()
    if lengths.numel() and bool((lengths == lengths.reshape(-1)[0]).all()):
        return history.select(-1 - trailing, int(lengths.reshape(-1)[0]) - 1)
    idx = (lengths - 1).squeeze(-1).reshape(*lengths.shape[:-1], 1, *([1] * trailing))
    return torch.take_along_dim(history, idx, dim=-1 - trailing).squeeze(-1 - trailing)


PLANNING_COSTS = ("final", "horizon_sum")


class GoalDistanceReward(nn.Module):
    """The reward of a step and the new goal distance ``d_new`` (a TensorDictModule body): the
    telescoping ``d_prev - d_new`` for ``cost="final"``, ``-d_new`` for ``cost="horizon_sum"``.

    Examples:
        >>> reward = GoalDistanceReward(alpha=0.0, cost="horizon_sum")
        >>> r, d = reward(torch.ones(1, 2, 1, 1), torch.zeros(1, 2, 1), torch.tensor([[1]]), torch.zeros(1, 1, 1),
        ...               torch.zeros(1, 1), torch.tensor([[5.0]]))
        >>> r.item(), d.item()
        (-1.0, 1.0)
    """

    def __init__(self, alpha: float, cost: str = "final"):
        super().__init__()
        if cost not in PLANNING_COSTS:
            raise ValueError(f"eval.planning_cost must be one of {PLANNING_COSTS}, got {cost!r}")
        self.alpha, self.cost = alpha, cost

    def forward(self, visual, proprio, history_len, goal_visual, goal_proprio, previous_distance):
        latest_visual = newest_slot(visual, history_len, 2)
        latest_proprio = newest_slot(proprio, history_len, 1)
        distance = latent_goal_distance(latest_visual, latest_proprio, goal_visual, goal_proprio, self.alpha)
        if self.cost == "horizon_sum":
            return -distance, distance
        return previous_distance - distance, distance


class DinoWMEnv(PlanningEnvBase):
    """The DINO-WM world model as a TorchRL model-based env; plan in it with any TorchRL planner.

    Actions are normalised action tokens (``frameskip * action_dim``), bounded by the raw
    environment's action limits mapped through the dataset normalisation.

    Args:
        world_model: a trained :class:`~dinowm_rl.models.DinoWorldModel`.
        action_low, action_high: per-dimension bounds of a normalised action token ``(A,)``.
        alpha: weight of the proprio term in the goal distance (1 for PushT, 0 for PointMaze).
        precision: ``"fp32"`` or ``"bf16"`` (autocast) for the predictor.
        observer: the :class:`Observer` (frozen encoder + normalisers) that turns real
            observations into model inputs; needed by :meth:`initial_state` and :meth:`observe`.
        max_batch: rows (episodes x candidates) per predictor call, 0 for no cap: larger batches
            run in chunks, with the same results, so memory stays bounded.
        planning_cost: ``"final"`` (the final-step goal distance) or ``"horizon_sum"`` (the
            distance summed over every step), see the module doc.

    Examples:
        >>> from dinowm_rl.models import WorldModelConfig, DinoWorldModel
        >>> from torchrl.envs.utils import check_env_specs
        >>> from torchrl.modules import CEMPlanner
        >>> cfg = WorldModelConfig(emb_dim=8, num_patches=4, history=2, depth=1, heads=2, dim_head=4, mlp_dim=16)
        >>> env = DinoWMEnv(DinoWorldModel(cfg).eval(), -torch.ones(10), torch.ones(10))
        >>> check_env_specs(env)
        >>> planner = CEMPlanner(env, planning_horizon=3, optim_steps=2, num_candidates=16, top_k=4)
        >>> planner(env.reset())["action"].shape
        torch.Size([10])
    """

    def __init__(
        self,
        world_model: DinoWorldModel,
        action_low: torch.Tensor,
        action_high: torch.Tensor,
        alpha: float = 1.0,
        precision: str = "fp32",
        device: torch.device | str = "cpu",
        observer: Observer | None = None,
        max_batch: int = 0,
        planning_cost: str = "final",
    ):
        precision_context(precision, device)  # validates the name early
        transition = LatentTransition(world_model, precision, max_batch=max_batch)
        parts = WorldModel(
            encoder=TensorDictModule(observer if observer is not None else Observer(None),
                                     in_keys=["pixels", "proprio"], out_keys=["frame", "proprio_normalized"]),
            dynamics=TensorDictModule(transition, in_keys=[*HISTORY_KEYS, "action"], out_keys=HISTORY_KEYS),
            reward_head=TensorDictModule(
                GoalDistanceReward(alpha, planning_cost),
                in_keys=["visual_history", "proprio_history", "history_len", *GOAL_KEYS, "goal_distance"],
                out_keys=["reward", "goal_distance"],
            ),
        )
        # WorldModelEnv would copy its specs from a real env and keep one latent key; this state is
        # a history and the action a normalised frameskip token, so the step module drives a
        # ModelBasedEnvBase (docs/architecture.md).
        super().__init__(parts.step_module, device=device, batch_size=torch.Size([]))
        self.parts = parts  # torchrl.modules.WorldModel: encode / step
        self.transition = transition  # the dynamics (LatentTransition), e.g. to switch shared prefixes
        self.observer = observer
        self.dino_world_model = world_model
        self.alpha = alpha
        cfg = world_model.config
        h, p, e, pe = cfg.history, cfg.num_patches, cfg.emb_dim, cfg.proprio_emb_dim
        self.observation_spec = Composite(
            visual_history=Unbounded((h, p, e)),
            proprio_history=Unbounded((h, pe)),
            action_history=Unbounded((h, cfg.action_dim)),
            history_len=Bounded(1, h, (1,), dtype=torch.int64),
            goal_visual=Unbounded((p, e)),
            goal_proprio=Unbounded((pe,)),
            goal_distance=Unbounded((1,)),
            shape=(),
        )
        self.action_spec = Bounded(action_low.float(), action_high.float(), (cfg.action_dim,))
        self.reward_spec = Unbounded((1,))

    @torch.no_grad()
    def make_state(
        self,
        visual: torch.Tensor,
        proprio: torch.Tensor,
        actions: torch.Tensor,
        goal_visual: torch.Tensor,
        goal_proprio: torch.Tensor,
    ) -> TensorDict:
        """Planning state from observed frames.

        Args:
            visual: ``(B, T, P, E)`` latents of the last ``T <= H`` observed frames (oldest first).
            proprio: ``(B, T, p)`` their normalised raw proprio.
            actions: ``(B, T - 1, A)`` normalised action tokens executed between them.
            goal_visual: ``(B, P, E)``; goal_proprio: ``(B, p)`` normalised raw proprio of the goal.
        """
        cfg = self.dino_world_model.config
        b, t = visual.shape[:2]
        if not 1 <= t <= cfg.history:
            raise ValueError(f"need 1..{cfg.history} observed frames, got {t}")
        embed = self.dino_world_model.embed_proprio
        proprio_emb = embed(proprio)  # (B, T, p_e)
        goal_proprio_emb = embed(goal_proprio[:, None])[:, 0]
        pad = cfg.history - t
        visual_h = torch.cat([visual, visual.new_zeros(b, pad, *visual.shape[2:])], 1)
        proprio_h = torch.cat([proprio_emb, proprio_emb.new_zeros(b, pad, proprio_emb.shape[-1])], 1)
        actions_h = visual.new_zeros(b, cfg.history, cfg.action_dim)
        actions_h[:, : t - 1] = actions
        distance = latent_goal_distance(visual[:, -1], proprio_emb[:, -1], goal_visual, goal_proprio_emb, self.alpha)
        return TensorDict(
            {
                "visual_history": visual_h,
                "proprio_history": proprio_h,
                "action_history": actions_h,
                "history_len": torch.full((b, 1), t, dtype=torch.int64),
                "goal_visual": goal_visual,
                "goal_proprio": goal_proprio_emb,
                "goal_distance": distance,
            },
            batch_size=[b],
            device=self.device,
        )

    # -- the closed loop's interface -------------------------------------------------------
    def encode_observations(self, observations: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        """Raw ``pixels`` / ``proprio`` ``(B,)`` as the model's frame latents ``(B, P, E)`` and
        normalised proprio ``(B, p)``, through the observer."""
        return self._encode(observations)

    @staticmethod
    def latest_visual(state: TensorDictBase) -> torch.Tensor:
        """The newest frame latent ``(*B, P, E)`` of a state's history (observed or predicted)."""
        return newest_slot(state["visual_history"], state["history_len"], 2)

    def _encode(self, observations: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        if self.observer is None:
            raise RuntimeError("DinoWMEnv needs an `observer` (encoder + normalisers) to read real observations")
        td = self.parts.encode(observations.select("pixels", "proprio").to(self.device))
        return td["frame"], td["proprio_normalized"]  # (B, P, E), (B, p)

    @torch.no_grad()
    def initial_state(self, observations: TensorDictBase, goal: TensorDictBase | None = None,
                      encoded_goal: tuple[torch.Tensor, torch.Tensor] | None = None) -> TensorDict:
        """Planning state of a new episode batch from raw ``pixels`` (B, S, S, 3) uint8 and
        ``proprio`` (B, p) of the first frames and of the goals. ``encoded_goal``: the goals as
        :meth:`encode_observations` returns them, instead of ``goal`` (to encode a goal once)."""
        visual, proprio = self._encode(observations)
        goal_visual, goal_proprio = encoded_goal if encoded_goal is not None else self._encode(goal)
        no_actions = visual.new_zeros(visual.shape[0], 0, self.action_spec.shape[-1])
        return self.make_state(visual[:, None], proprio[:, None], no_actions, goal_visual, goal_proprio)

    @torch.no_grad()
    def observe(self, state: TensorDictBase, action: torch.Tensor, observations: TensorDictBase) -> TensorDict:
        """``state`` after executing ``action`` tokens (B, A) and seeing ``observations``: the
        observed frame (not a prediction) joins the history, the oldest leaves when it is full."""
        visual, proprio = self._encode(observations)
        proprio_emb = self.dino_world_model.embed_proprio(proprio[:, None])[:, 0]
        n = state["history_len"].reshape(-1).long()
        actions = state["action_history"].clone()
        actions[torch.arange(n.numel(), device=n.device), n - 1] = action.to(actions)
        hist = push_frame(state["visual_history"], state["proprio_history"], actions, n, visual, proprio_emb,
                          state.batch_size)
        out = state.clone(recurse=False).update(dict(zip(HISTORY_KEYS, hist)))
        out["goal_distance"] = latent_goal_distance(visual, proprio_emb, state["goal_visual"], state["goal_proprio"],
                                                    self.alpha)
        return out

    def to_env_actions(self, tokens: torch.Tensor) -> torch.Tensor:
        """Normalised tokens (B, A), clipped to the action box, as raw env actions (B, frameskip, a)."""
        if self.observer is None:
            raise RuntimeError("DinoWMEnv needs an `observer` (normalisers) to map tokens to env actions")
        low, high = self.action_spec.space.low, self.action_spec.space.high
        return self.observer.env_actions(torch.maximum(torch.minimum(tokens.to(low), high), low))

    def blank_state(self) -> TensorDictBase:
        state = self.observation_spec.zero()
        state["history_len"] = torch.ones_like(state["history_len"])
        return state
