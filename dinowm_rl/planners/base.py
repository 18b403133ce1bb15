"""``SequencePlanner``: a TorchRL MPC planner whose primitive is a whole action sequence.

TorchRL planners (``torchrl.modules.MPCPlannerBase``) answer a state with one action, the first
of the plan they found. MPC that executes several actions per plan, and warm starts that reuse
the previous plan, need the plan itself; a ``SequencePlanner`` implements :meth:`plan` and gets
both, while still working wherever a TorchRL planner does (``planner(state)["action"]``).
"""
from __future__ import annotations

import abc

import torch
from tensordict import NestedKey, TensorDictBase
from torchrl.modules import MPCPlannerBase

try:  # private in torchrl 0.15: which done keys end a candidate's scoring, as in TorchRL's planners
    from torchrl.modules.planners.common import _planning_done_keys
except ImportError:  # pragma: no cover - older/newer torchrl: the rewards are used as they are
    _planning_done_keys = None


class SequencePlanner(MPCPlannerBase):
    """An MPC planner defined by :meth:`plan` ``(state) -> (*B, horizon, A)``.

    ``B`` are the state's batch dims (e.g. episodes planned together). Calling the planner
    (TorchRL's ``forward``) plans, keeps the plan in :attr:`last_plan` and writes its first
    action; :meth:`plan_actions` returns its first ``k`` actions for closed loops that execute
    several per plan.

    Warm start (``warm_start=True``): :meth:`initial_plan` is the previous plan shifted left by
    the actions executed since, zero-padded at the end (zero is the cold-start mean). The planner
    counts executed actions itself: a call executes the first action (the TorchRL contract),
    ``plan_actions(state, k)`` executes ``k``; a caller that executes more of :attr:`last_plan`
    says so with :meth:`advance`. :meth:`reset` (call it when new episodes start), a change of
    batch shape, and ``state["is_init"]`` (TorchRL's ``InitTracker``, per row) start cold.

    Args:
        env: the model env to plan in (not batch-locked, e.g. :class:`~dinowm_rl.DinoWMEnv`).
        planning_horizon: actions per plan.
        warm_start: start each plan from the previous one (see above).
        reward_key: where rollouts hold the reward.
        action_key: where the planner writes its action.

    Examples:
        >>> import torch
        >>> from dinowm_rl import DinoWMEnv, DinoWorldModel, WorldModelConfig
        >>> class ZeroPlanner(SequencePlanner):
        ...     def plan(self, state):
        ...         return self.initial_plan(state)
        >>> cfg = WorldModelConfig(emb_dim=8, num_patches=4, history=2, depth=1, heads=2, dim_head=4, mlp_dim=16)
        >>> env = DinoWMEnv(DinoWorldModel(cfg).eval(), -torch.ones(10), torch.ones(10))
        >>> planner = ZeroPlanner(env, planning_horizon=3)
        >>> planner(env.reset().expand(2))["action"].shape
        torch.Size([2, 10])
        >>> planner.last_plan.shape, planner.plan_actions(env.reset().expand(2), 2).shape
        (torch.Size([2, 3, 10]), torch.Size([2, 2, 10]))
    """

    def __init__(
        self,
        env,
        planning_horizon: int,
        warm_start: bool = False,
        reward_key: NestedKey = ("next", "reward"),
        action_key: NestedKey = "action",
    ):
        super().__init__(env=env, action_key=action_key)
        self.planning_horizon = planning_horizon
        self.warm_start = warm_start
        self.reward_key = reward_key
        self.last_plan: torch.Tensor | None = None  # (*B, horizon, A), the latest plan
        self.executed = 0  # actions of last_plan executed since it was planned

    @abc.abstractmethod
    def plan(self, state: TensorDictBase) -> torch.Tensor:
        """The action sequence ``(*state.batch_size, planning_horizon, A)`` to execute."""

    def planning(self, tensordict: TensorDictBase) -> torch.Tensor:
        """Plan (what TorchRL's ``forward`` calls): keep the plan, return its first action."""
        self.last_plan = self.plan(tensordict)
        self.executed = 1  # TorchRL's contract: the returned first action is executed
        return self.last_plan[..., 0, :]

    def plan_actions(self, state: TensorDictBase, k: int) -> torch.Tensor:
        """Plan and return the first ``k`` actions ``(*B, k, A)``, all to be executed.

        Examples:
            >>> # actions = planner.plan_actions(state, 5)  # (E, 5, A); execute all five, then replan
        """
        if not 1 <= k <= self.planning_horizon:
            raise ValueError(f"k must be in [1, planning_horizon={self.planning_horizon}], got {k}")
        self.planning(state)
        self.executed = k
        return self.action_spec.project(self.last_plan[..., :k, :])

    def advance(self, k: int) -> None:
        """Record that ``k`` more actions of :attr:`last_plan` were executed (for warm starts).

        Examples:
            >>> # action = planner(state)["action"]  # counts as one executed action
            >>> # ...execute last_plan[..., 1:3, :] as well, then:  planner.advance(2)
        """
        self.executed += k

    def reset(self) -> None:
        """Forget the previous plan: the next one starts cold (call it when new episodes start)."""
        self.last_plan, self.executed = None, 0

    def initial_plan(self, state: TensorDictBase) -> torch.Tensor:
        """Where the search starts ``(*B, horizon, A)``: zeros, or with ``warm_start``
        the previous plan shifted left by the executed actions and zero-padded."""
        batch = state.batch_size
        device = state.device if state.device is not None else self.action_spec.device
        plan = torch.zeros(*batch, self.planning_horizon, *self.action_spec.shape,
                           device=device, dtype=self.action_spec.dtype)
        previous = self.last_plan
        if not self.warm_start or previous is None or previous.shape[: len(batch)] != batch:
            return plan
        # the horizon may have shrunk since (a budget's last plans): keep what fits
        kept = max(min(self.planning_horizon, previous.shape[-2] - self.executed), 0)
        plan[..., :kept, :] = previous[..., self.executed : self.executed + kept, :]
        is_init = state.get("is_init", None)
        if is_init is not None:  # rows that start a new episode start cold
            plan = torch.where(is_init.reshape(*batch, 1, 1), 0.0, plan)
        return plan

    def score(self, state: TensorDictBase, actions: torch.Tensor) -> torch.Tensor:
        """Summed reward ``(*B, N)`` of ``N`` candidate sequences ``actions`` ``(*B, N, T, A)``
        rolled out in the model env from ``state``; rewards after a candidate's ``done`` are ignored."""
        return rollout_returns(self.env, state, actions, self.reward_key)


def rollout_returns(env, state: TensorDictBase, actions: torch.Tensor,
                    reward_key: NestedKey = ("next", "reward")) -> torch.Tensor:
    """Summed reward ``(*B, N)`` of candidate sequences ``actions`` ``(*B, N, T, A)`` rolled out
    in ``env`` from ``state`` ``(*B,)`` (one copy per candidate), as a planner scores them;
    rewards after a candidate's first ``done`` are ignored, as in TorchRL's planners.

    The steps are those of ``env.rollout`` (``step_and_maybe_reset``, the last one ``step``), but
    only the current state is kept: ``env.rollout`` (and so TorchRL's ``CEMPlanner``) stacks the
    ``T`` steps' states, ``2 T`` copies of every candidate's latent history. Here memory is one
    state per candidate plus the step's own working set (bounded by ``DinoWMEnv``'s
    ``max_batch``); the rewards and dones, ``(*B, N, T, 1)``, are stacked and reduced as
    ``env.rollout``'s would be, so the returns are the same, bit for bit.

    Examples:
        >>> from dinowm_rl import DinoWMEnv, DinoWorldModel, WorldModelConfig
        >>> cfg = WorldModelConfig(emb_dim=8, num_patches=4, history=2, depth=1, heads=2, dim_head=4, mlp_dim=16)
        >>> env = DinoWMEnv(DinoWorldModel(cfg).eval(), -torch.ones(10), torch.ones(10))
        >>> rollout_returns(env, env.reset().expand(2), torch.zeros(2, 5, 3, 10)).shape
        torch.Size([2, 5])
    """
    batch, n = state.batch_size, actions.shape[len(state.batch_size)]
    steps, time_dim = actions.shape[len(batch) + 1], len(batch) + 1
    current = state.unsqueeze(-1).expand(*batch, n).clone()  # (*B, N): one copy per candidate
    done_keys = list(_planning_done_keys(env)) if _planning_done_keys is not None else []
    rewards, dones = [], []
    for t in range(steps):
        current.set(env.action_key, actions[..., t, :])
        if t == steps - 1:
            stepped = env.step(current)
        else:
            stepped, current = env.step_and_maybe_reset(current)
        step_reward = stepped.get(reward_key)  # (*B, N, 1)
        rewards.append(step_reward)
        flags = [stepped.get(key).expand_as(step_reward) for key in done_keys]
        if flags:
            dones.append(torch.stack(flags).any(0))
        del stepped  # the step's input state: only ``current`` lives on
    reward = torch.stack(rewards, time_dim)  # (*B, N, T, 1)
    if dones:
        done = torch.stack(dones, time_dim).long()
        reward = torch.where(done.cumsum(time_dim) > done, torch.zeros_like(reward), reward)
    return reward.sum(dim=time_dim).reshape(*batch, n)

