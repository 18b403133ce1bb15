"""Plan in several world models at once: an ensemble as one TorchRL model env.

A planner that ranks candidates by one learned model exploits that model's errors: it picks the
candidates the model happens to misjudge as good. :class:`EnsembleModelEnv` rolls every candidate
out in each of ``K`` member model envs (e.g. :class:`~dinowm_rl.model_env.DinoWMEnv`\\ s trained
from different seeds) and scores it by the members' combined goal distance, so a plan has to
look good to every member.

Members need not share a latent space (their proprio embeddings are learned, so their distances
have different scales): each member's goal distance is divided by that member's distance at the
state the plan starts from (``member_scale``, refreshed at every :meth:`initial_state` and
:meth:`observe`). The ensemble's distance is then ``mean_i(d_i / s_i) + pessimism * std_i(d_i / s_i)``;
it is 1 (with ``pessimism=0``) at every plan's start, and a candidate's reward is its decrease
(``planning_cost="final"``, telescoping as in ``DinoWMEnv``) or its negative (``"horizon_sum"``).
"""
from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Composite, Unbounded

from dinowm_rl.model_env import PLANNING_COSTS
from dinowm_rl.planning_env import PlanningEnvBase


def member_key(i: int) -> str:
    """Where member ``i``'s state sits in the ensemble's state."""
    return f"member{i}"


class EnsembleModelEnv(PlanningEnvBase):
    """``K`` model envs planned as one; a candidate's cost combines the members' goal distances.

    The members keep their own states (nested under ``member0``, ``member1``, ...) and their own
    observers, so they may differ in history, latent space or architecture. They must share the
    action tokens: the same action box and, for the closed loop, the same action normaliser
    (models trained on one dataset do).

    Args:
        members: the model envs, each with ``initial_state`` / ``observe`` / ``to_env_actions``
            and a ``goal_distance`` ``(*B, 1)`` in its state.
        pessimism: weight of the members' disagreement (std of their normalised distances);
            0 ranks by the mean.
        planning_cost: ``"final"`` or ``"horizon_sum"``, as for ``DinoWMEnv``.

    Examples:
        >>> import torch
        >>> from torchrl.envs.utils import check_env_specs
        >>> from dinowm_rl import DinoWMEnv, DinoWorldModel, WorldModelConfig
        >>> cfg = WorldModelConfig(emb_dim=8, num_patches=4, history=2, depth=1, heads=2, dim_head=4, mlp_dim=16)
        >>> members = [DinoWMEnv(DinoWorldModel(cfg).eval(), -torch.ones(10), torch.ones(10)) for _ in range(2)]
        >>> env = EnsembleModelEnv(members)
        >>> check_env_specs(env)
        >>> env.rollout(3)["next", "reward"].shape
        torch.Size([3, 1])
    """

    def __init__(self, members: Sequence, pessimism: float = 0.0, planning_cost: str = "final"):
        members = list(members)
        if len(members) < 2:
            raise ValueError(f"an ensemble needs at least 2 member model envs, got {len(members)}")
        if planning_cost not in PLANNING_COSTS:
            raise ValueError(f"planning_cost must be one of {PLANNING_COSTS}, got {planning_cost!r}")
        if not pessimism >= 0:
            raise ValueError(f"pessimism must be >= 0, got {pessimism!r}")
        first = members[0].action_spec
        for i, m in enumerate(members[1:], 1):
            if m.action_spec.shape != first.shape or not (
                    torch.equal(m.action_spec.space.low, first.space.low)
                    and torch.equal(m.action_spec.space.high, first.space.high)):
                raise ValueError(f"ensemble member {i} has another action box than member 0: the members must "
                                 f"share their action tokens (models trained on the same dataset)")
        super().__init__(torch.nn.Identity(), device=members[0].device, batch_size=torch.Size([]))
        self.members = members
        self.pessimism, self.planning_cost = float(pessimism), planning_cost
        k = len(members)
        self.observation_spec = Composite(
            {member_key(i): m.observation_spec.clone() for i, m in enumerate(members)},
            member_scale=Unbounded((k,)),
            goal_distance=Unbounded((1,)),
            shape=(),
        )
        self.action_spec = first.clone()
        self.reward_spec = Unbounded((1,))

    # -- combining the members ---------------------------------------------------------------
    def _combined(self, distances: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
        """``(*B, 1)`` from member distances ``(*B, K)`` and their scales ``(*B, K)``."""
        d = distances / scale
        out = d.mean(-1, keepdim=True)
        if self.pessimism:
            out = out + self.pessimism * d.std(-1, keepdim=True)
        return out

    def _member_distances(self, state: TensorDictBase) -> torch.Tensor:
        return torch.cat([state[member_key(i), "goal_distance"] for i in range(len(self.members))], -1)

    def from_members(self, states: Sequence[TensorDictBase]) -> TensorDict:
        """The ensemble state of the members' states (one per member, same batch), each member's
        scale its current distance, so that the combined distance is where plans start from.

        Examples:
            >>> # state = ensemble.from_members([m.make_state(...) for m in ensemble.members])
        """
        if len(states) != len(self.members):
            raise ValueError(f"need one state per member ({len(self.members)}), got {len(states)}")
        state = TensorDict({member_key(i): s for i, s in enumerate(states)}, batch_size=states[0].batch_size,
                           device=self.device)
        distances = self._member_distances(state)
        state["member_scale"] = distances.clamp_min(1e-8)
        state["goal_distance"] = self._combined(distances, state["member_scale"])
        return state

    # -- TorchRL's env interface -------------------------------------------------------------
    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict["action"]
        out = tensordict.empty()
        for i, m in enumerate(self.members):
            key = member_key(i)
            nxt = m._step(tensordict[key].clone(recurse=False).set("action", action))
            out[key] = nxt.select(*m.observation_spec.keys())
        distance = self._combined(self._member_distances(out), tensordict["member_scale"])
        out["member_scale"] = tensordict["member_scale"]
        out["goal_distance"] = distance
        previous = tensordict["goal_distance"]
        out["reward"] = -distance if self.planning_cost == "horizon_sum" else previous - distance
        out["done"] = torch.zeros_like(distance, dtype=torch.bool)
        return out

    def blank_state(self) -> TensorDictBase:
        members = {member_key(i): m.blank_state() for i, m in enumerate(self.members)}
        state = TensorDict(members, batch_size=[], device=self.device)
        state["member_scale"] = torch.ones(len(self.members), device=self.device)
        state["goal_distance"] = self._combined(self._member_distances(state), state["member_scale"])
        return state

    # -- the closed loop's interface ---------------------------------------------------------
    @torch.no_grad()
    def initial_state(self, observations: TensorDictBase, goal: TensorDictBase | None = None) -> TensorDict:
        """Every member's :meth:`initial_state` from the same raw observations and goals."""
        return self.from_members([m.initial_state(observations, goal) for m in self.members])

    @torch.no_grad()
    def observe(self, state: TensorDictBase, action: torch.Tensor, observations: TensorDictBase) -> TensorDict:
        """Every member's :meth:`observe`; the scales become the members' new distances."""
        return self.from_members([m.observe(state[member_key(i)], action, observations)
                                  for i, m in enumerate(self.members)])

    def to_env_actions(self, tokens: torch.Tensor) -> torch.Tensor:
        """Member 0's mapping of tokens to raw env actions (the members share it)."""
        return self.members[0].to_env_actions(tokens)
