"""Does the model's planning cost rank plans as the simulator would?

A planner only needs the model to *order* candidate action sequences correctly: CEM keeps the
``top_k`` best, MPPI weights them by rank-like softmax. :func:`cost_agreement` rolls the same
candidates out in the learned model env and in a reference env (normally
:class:`~dinowm_rl.simulator_env.SimulatorModelEnv`, the true simulator with the same tokens and
the same ``planning_cost``) from the same episode starts, and reports, per episode and on average:

* ``rank_correlation``: Spearman's rho between the two costs over the candidates (1: the same
  order; 0: unrelated);
* ``top_k_overlap``: the fraction of the model's ``top_k`` candidates that are also among the
  simulator's ``top_k`` (what CEM's first refit actually uses);
* ``regret``: the simulator cost of the model's best candidate minus the simulator's best cost.

Candidates come from :func:`prior_candidates`: the distribution of a CEM's first iteration
(N(0, std) in normalised token units, clipped to the action box), the plans a planner starts from.

:func:`true_frame_agreement` is the ceiling of that agreement for the model's *encoder and cost*:
the same candidates executed in the simulator, their true final frames encoded and scored by the
model env's own goal distance. A perfect predictor reaches it; when it is low, no predictor
trained on these latents can rank plans well. :class:`TrueFrameCost` is the same ceiling for
*planning*: as the ``cost_fn`` of :class:`~dinowm_rl.simulator_env.SimulatorModelEnv`, the
planner plans in the true simulator but minimises the model's latent cost of the true frames, so
its success rate is what a perfect predictor would reach with this encoder, ``env.alpha`` and
planner (the ``perfect_predictor`` row of ``recipes/diagnose.py``).
"""
from __future__ import annotations

import numpy as np
import torch
from scipy.stats import spearmanr
from tensordict import TensorDict, TensorDictBase

from dinowm_rl.planners.base import rollout_returns


def prior_candidates(action_spec, batch: int, n: int, horizon: int, generator: torch.Generator,
                     std: float = 1.0, repeat: int = 1) -> torch.Tensor:
    """``(batch, n, horizon, A)`` candidates: N(0, std) tokens clipped to ``action_spec``'s box.
    ``repeat = r > 1``: each token is one draw of ``A / r`` numbers repeated ``r`` times (with
    ``r`` the frameskip, one raw action held over the token, as the explorers' data move).

    Examples:
        >>> from torchrl.data import Bounded
        >>> box = Bounded(-torch.ones(2), torch.ones(2), (2,))
        >>> prior_candidates(box, 3, 8, 4, torch.Generator().manual_seed(0)).abs().max() <= 1
        tensor(True)
    """
    low, high = action_spec.space.low.cpu(), action_spec.space.high.cpu()
    if low.numel() % repeat:
        raise ValueError(f"repeat={repeat} does not divide the token size {low.numel()}")
    z = std * torch.randn((batch, n, horizon, low.numel() // repeat), generator=generator).repeat(1, 1, 1, repeat)
    return torch.maximum(torch.minimum(z, high), low)


def candidate_costs(env, state: TensorDictBase, actions: torch.Tensor) -> torch.Tensor:
    """The planning cost ``(B, N)`` of candidates ``actions`` ``(B, N, T, A)`` in ``env`` from
    ``state`` ``(B,)``: minus the summed reward (what every planner maximises), in float64."""
    with torch.no_grad():
        return -rollout_returns(env, state, actions.to(env.device)).double().cpu()


def rank_correlation(a, b) -> float:
    """Spearman's rho between two cost vectors (ties averaged); NaN when either is constant.

    Examples:
        >>> rank_correlation([1.0, 2.0, 3.0], [10.0, 20.0, 35.0]), rank_correlation([1, 2, 3], [3, 2, 1])
        (1.0, -1.0)
    """
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if np.ptp(a) == 0 or np.ptp(b) == 0:
        return float("nan")
    return float(spearmanr(a, b).statistic)


def cost_agreement(model_env, model_state: TensorDictBase, reference_env, reference_state: TensorDictBase,
                   actions: torch.Tensor, top_k: int = 10) -> dict:
    """How well ``model_env``'s cost orders ``actions`` ``(B, N, T, A)`` compared with
    ``reference_env``'s, from the same ``B`` episode starts (see the module doc).

    Examples:
        >>> from dinowm_rl.envs import make_env
        >>> from dinowm_rl.simulator_env import SimulatorModelEnv
        >>> sim = SimulatorModelEnv(lambda: make_env("point", render_size=8), frameskip=2)
        >>> state = sim.make_state(torch.zeros(2, 2), torch.tensor([[0.2, 0.0], [0.0, -0.2]]))
        >>> cands = prior_candidates(sim.action_spec, 2, 16, 2, torch.Generator().manual_seed(0), std=0.05)
        >>> out = cost_agreement(sim, state, sim, state, cands, top_k=4)
        >>> out["rank_correlation"], out["top_k_overlap"], out["regret"]
        (1.0, 1.0, 0.0)
    """
    model = candidate_costs(model_env, model_state, actions).numpy()
    true = candidate_costs(reference_env, reference_state, actions).numpy()
    k = min(top_k, actions.shape[1])
    rows = [_agreement(m, t, k) for m, t in zip(model, true)]
    summary = _summary(rows)
    return {**summary, "top_k": k, "n_candidates": int(actions.shape[1]), "horizon": int(actions.shape[2]),
            "episodes": rows}


def _agreement(model: np.ndarray, true: np.ndarray, k: int) -> dict:
    """One episode's rank correlation, top-``k`` overlap and regret of costs ``model`` vs ``true`` ``(N,)``."""
    top_m, top_t = np.argsort(model, kind="stable")[:k], np.argsort(true, kind="stable")[:k]
    return {"rank_correlation": rank_correlation(model, true),
            "top_k_overlap": len(set(top_m.tolist()) & set(top_t.tolist())) / k,
            "regret": float(true[top_m[0]] - true.min())}


def _summary(rows: list[dict]) -> dict:
    """The mean of each :func:`_agreement` figure over episodes (NaN correlations skipped)."""
    return {key: float(np.nanmean([r[key] for r in rows])) for key in ("rank_correlation", "top_k_overlap", "regret")}


def agreement_at_starts(model_env, reference_env, make_envs, episodes, n_candidates: int, horizon: int,
                        top_k: int, parallel: int, seed: int) -> dict:
    """:func:`cost_agreement` at every episode's start, for each horizon ``1..horizon``.

    The same :func:`prior_candidates` (``n_candidates`` per episode, drawn from ``seed``) are rolled
    out in both envs; a horizon ``T`` uses their first ``T`` tokens, so the rows show how the
    agreement decays as the model predicts further ahead. ``make_envs(n)`` builds ``n`` real envs
    whose observations at the starts feed both envs' ``initial_state``.

    Returns ``{"by_horizon": {T: summary}, "n_episodes", "n_candidates", "top_k", "episodes": rows}``
    where each summary holds the mean ``rank_correlation``, ``top_k_overlap`` and ``regret``.
    """
    from dinowm_rl.evaluation.runner import episode_goals, episode_starts

    generator = torch.Generator().manual_seed(seed)
    by_horizon: dict[int, list[dict]] = {t: [] for t in range(1, horizon + 1)}
    for start in range(0, len(episodes), parallel):
        chunk = episodes[start : start + parallel]
        envs = make_envs(len(chunk))
        try:
            obs = envs.reset(TensorDict({"state": episode_starts(chunk).float()}, batch_size=[len(chunk)]))
        finally:
            envs.close()
        goal = episode_goals(chunk)
        with torch.no_grad():
            model_state, reference_state = model_env.initial_state(obs, goal), reference_env.initial_state(obs, goal)
        candidates = prior_candidates(model_env.action_spec, len(chunk), n_candidates, horizon, generator)
        for t in by_horizon:
            out = cost_agreement(model_env, model_state, reference_env, reference_state, candidates[:, :, :t], top_k)
            by_horizon[t] += [{"episode": ep.index, **row} for ep, row in zip(chunk, out["episodes"])]
    summary = {t: _summary(rows) for t, rows in by_horizon.items()}
    return {"by_horizon": summary, "n_episodes": len(episodes), "n_candidates": n_candidates,
            "top_k": min(top_k, n_candidates), "episodes": by_horizon[horizon]}


@torch.no_grad()
def prediction_error_by_step(model_env, make_envs, episodes, steps: int, parallel: int, seed: int,
                             repeat: int = 1) -> dict | None:
    """Open-loop latent prediction error against steps ahead, from every episode's start.

    One random token sequence per episode (:func:`prior_candidates`, from ``seed``) is rolled out
    in the model (``steps`` tokens, no observation after the start) and executed in real envs;
    each real frame is encoded as the model would see it. Per step ahead it reports the mean
    squared error of the predicted frame latent (``latent_mse``), the same error of "nothing
    moves" (the start latent, ``copy_start_mse``), and their ratio (``relative``; below 1 the
    model predicts motion better than not predicting it). ``repeat``: as :func:`prior_candidates`
    (the frameskip: one raw action held over each token). ``None`` for a model env without
    frame latents (``latest_visual`` / ``encode_observations``).
    """
    if not (hasattr(model_env, "latest_visual") and hasattr(model_env, "encode_observations")):
        return None
    from dinowm_rl.evaluation.runner import episode_goals, episode_starts

    generator = torch.Generator().manual_seed(seed + 1)
    err, copy, n = torch.zeros(steps, dtype=torch.float64), torch.zeros(steps, dtype=torch.float64), 0
    for start in range(0, len(episodes), parallel):
        chunk = episodes[start : start + parallel]
        envs = make_envs(len(chunk))
        try:
            obs = envs.reset(TensorDict({"state": episode_starts(chunk).float()}, batch_size=[len(chunk)]))
            state = model_env.initial_state(obs, episode_goals(chunk))
            first, _ = model_env.encode_observations(obs)
            tokens = prior_candidates(model_env.action_spec, len(chunk), 1, steps, generator, repeat=repeat)[:, 0]
            for t in range(steps):
                state = model_env.step(state.set("action", tokens[:, t].to(model_env.device)))["next"]
                for a in model_env.to_env_actions(tokens[:, t].to(model_env.device)).cpu().unbind(1):
                    obs = envs.step(obs.set("action", a))["next"]
                real, _ = model_env.encode_observations(obs)
                predicted = model_env.latest_visual(state).float()
                err[t] += ((predicted - real) ** 2).mean(dim=(-2, -1)).sum().double().cpu()
                copy[t] += ((first - real) ** 2).mean(dim=(-2, -1)).sum().double().cpu()
        finally:
            envs.close()
        n += len(chunk)
    err, copy = err / n, copy / n
    return {"steps_ahead": list(range(1, steps + 1)), "latent_mse": err.tolist(), "copy_start_mse": copy.tolist(),
            "relative": (err / copy.clamp_min(1e-12)).tolist(), "n_episodes": n}


@torch.no_grad()
def true_frame_agreement(model_env, make_env, to_env_actions, episodes, n_candidates: int, horizon: int,
                         top_k: int, parallel: int, seed: int) -> dict:
    """:func:`cost_agreement`'s figures for a *perfect predictor*: every candidate of
    :func:`agreement_at_starts` (same ``seed`` and batching, so the same candidates) at ``horizon``
    is executed in the real simulator (``make_env()``: a :class:`~dinowm_rl.envs.base.GoalEnv`),
    its true final frame rendered and encoded by ``model_env``, and scored by ``model_env``'s own
    goal distance (:meth:`initial_state`'s ``goal_distance``). That cost is compared with the
    simulator's state cost (:func:`~dinowm_rl.planners.oracle.state_cost` over the success
    thresholds), per episode. ``to_env_actions`` maps normalised tokens ``(N, A)`` to raw actions
    ``(N, frameskip, a)``.

    Returns ``{"rank_correlation", "top_k_overlap", "regret", "horizon", "n_candidates", "episodes"}``.
    """
    from dinowm_rl.evaluation.runner import episode_goals
    from dinowm_rl.planners.oracle import state_cost, success_scales

    sim = make_env()
    scales = success_scales(sim)
    generator = torch.Generator().manual_seed(seed)
    rows = []
    for start in range(0, len(episodes), parallel):
        chunk = episodes[start : start + parallel]
        candidates = prior_candidates(model_env.action_spec, len(chunk), n_candidates, horizon, generator)
        for ep, cands in zip(chunk, candidates):
            raw = torch.stack([to_env_actions(cands[:, t]) for t in range(horizon)], 1)  # (N, T, f, a)
            raw = raw.reshape(n_candidates, -1, raw.shape[-1]).double().numpy()
            pixels, proprio, finals = [], [], []
            for actions in raw:
                sim.set_state(ep.start_state)
                for a in actions:
                    sim._apply_action(np.clip(a, -sim.action_max, sim.action_max))
                obs = sim._observation()
                pixels.append(obs["pixels"]), proprio.append(obs["proprio"]), finals.append(obs["state"].double().numpy())
            observed = TensorDict({"pixels": torch.stack(pixels), "proprio": torch.stack(proprio)},
                                  batch_size=[n_candidates])
            goal = episode_goals([ep]).expand(n_candidates).clone()
            model = model_env.initial_state(observed, goal)["goal_distance"].squeeze(-1).double().cpu().numpy()
            true = state_cost(sim, np.asarray(ep.goal_state, dtype=np.float64), np.stack(finals), scales)
            rows.append({"episode": ep.index, **_agreement(model, true, min(top_k, n_candidates))})
    sim.close()
    summary = _summary(rows)
    return {**summary, "horizon": horizon, "n_candidates": n_candidates, "top_k": min(top_k, n_candidates),
            "episodes": rows}


class TrueFrameCost:
    """A model env's own goal distance of *true* states: each state is rendered by a copy of the real
    env (``make_env()``), encoded as the model env sees observations, and scored against the
    rendered goal state (:meth:`initial_state`'s ``goal_distance``). A ``cost_fn`` for
    :class:`~dinowm_rl.simulator_env.SimulatorModelEnv`: ``cost(goal_states, states) -> (N,)``.

    The goal is rendered from its state, so this needs an env whose frame and proprio are functions
    of its state (every registered env's ``set_state`` + observation are).

    Examples:
        >>> import numpy as np
        >>> class Distance:  # a stand-in model env: the squared pixel distance of the two frames
        ...     def initial_state(self, observed, goal):
        ...         d = (observed["pixels"].float() - goal["pixels"].float()).pow(2).mean((1, 2, 3))
        ...         return {"goal_distance": d[:, None]}
        >>> from dinowm_rl.envs import make_env
        >>> cost = TrueFrameCost(Distance(), lambda: make_env("point", render_size=16))
        >>> goal = np.array([[0.1, 0.1]] * 2)
        >>> costs = cost(goal, np.array([[0.1, 0.1], [-0.1, -0.1]]))
        >>> bool(costs[0] == 0 and costs[1] > 0)
        True
    """

    def __init__(self, model_env, make_env):
        self.model_env, self.env = model_env, make_env()
        self._goals: dict[bytes, tuple[torch.Tensor, torch.Tensor]] = {}  # goal state -> encoded goal

    def observations(self, states: np.ndarray) -> TensorDict:
        pixels, proprio = [], []
        for state in states:
            self.env.set_state(state)
            obs = self.env._observation()
            pixels.append(obs["pixels"]), proprio.append(obs["proprio"])
        return TensorDict({"pixels": torch.stack(pixels), "proprio": torch.stack(proprio)}, batch_size=[len(states)])

    @torch.no_grad()
    def __call__(self, goal_states: np.ndarray, states: np.ndarray) -> np.ndarray:
        unique, index = np.unique(np.asarray(goal_states), axis=0, return_inverse=True)
        index = torch.as_tensor(index.reshape(-1))
        observed = self.observations(np.asarray(states))
        if hasattr(self.model_env, "encode_observations"):  # encode each goal once, then reuse it every step
            visual, proprio = (torch.stack(parts) for parts in zip(*(self._encoded_goal(g) for g in unique)))
            rows = index.to(visual.device)
            distance = self.model_env.initial_state(observed, encoded_goal=(visual[rows], proprio[rows]))["goal_distance"]
        else:
            distance = self.model_env.initial_state(observed, self.observations(unique)[index])["goal_distance"]
        return distance.reshape(-1).double().cpu().numpy()

    def _encoded_goal(self, goal_state: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        key = np.ascontiguousarray(goal_state, dtype=np.float64).tobytes()
        if key not in self._goals:
            visual, proprio = self.model_env.encode_observations(self.observations(goal_state[None]))
            self._goals[key] = (visual[0], proprio[0])
        return self._goals[key]

    def close(self) -> None:
        self.env.close()
