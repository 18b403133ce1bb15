"""The `MODELS` entry ``iris``: an IRIS-style baseline, discrete tokens predicted one by one.

Two parts trained together on the same offline windows (pixels), reward-free:

* a **tokenizer**: a conv encoder to a ``grid x grid`` map, vector-quantised against a codebook of
  ``codes`` vectors (straight-through; codebook + commitment losses) and decoded back to pixels by
  :class:`~dinowm_rl.models.decoder.TransposedConvDecoder` (reconstruction MSE), so every frame
  becomes ``K = grid**2`` discrete tokens;
* a **GPT-style transformer** over the window's sequence ``[frame tokens, action]`` per frame, with
  a token-level causal mask, trained by next-token cross-entropy on the frame tokens (the
  tokenizer's codes, detached).

Imagination generates the next frame's ``K`` tokens autoregressively, token by token (greedy
argmax), each one transformer pass over cached keys and values (as IRIS does): the contrast the
paper draws with DINO-WM's one-pass, frame-level prediction. The planning cost is the mean squared distance between the codebook
vectors of the predicted final frame and those of the encoded goal (``eval.planning_cost=final``).
Greedy decoding is not differentiable, so ``planner=gd`` does not apply. TorchRL has no IRIS.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase
from torch import nn
from torchrl.data import Bounded, Composite, Unbounded

from dinowm_rl.config import NON_NEGATIVE, POSITIVE, Checked
from dinowm_rl.errors import ConfigError
from dinowm_rl.models.decoder import TransposedConvDecoder, to_unit
from dinowm_rl.models.latent_goal_env import LatentGoalEntry, LatentGoalEnv
from dinowm_rl.models.registry import ModelDims


@dataclass
class IrisOptions(Checked):
    """`model=iris` options (small by default: a CPU-sized IRIS)."""

    _prefix = "model"
    grid: int = field(default=4, metadata=POSITIVE)  # tokens per frame side: K = grid ** 2
    codes: int = field(default=512, metadata=POSITIVE)  # codebook size
    code_dim: int = field(default=64, metadata=POSITIVE)  # codebook vector width
    channels: int = field(default=32, metadata=POSITIVE)  # tokenizer conv width
    dim: int = field(default=128, metadata=POSITIVE)  # transformer width
    depth: int = field(default=2, metadata=POSITIVE)  # transformer blocks
    heads: int = field(default=4, metadata=POSITIVE)
    commitment: float = field(default=0.25, metadata=POSITIVE)  # VQ commitment weight
    normalized_codes: bool = True  # l2-normalised codes and encoder vectors (cosine VQ)
    restart_dead_codes: int = field(default=20, metadata=NON_NEGATIVE)  # steps between restarts of unused codes (0: never)
    restart_until: int = field(default=200, metadata=NON_NEGATIVE)  # training steps after which codes stop moving (0: never stop)

    def check(self) -> None:
        if self.dim % self.heads:
            raise ConfigError(f"config key 'model.dim' ({self.dim}) must be a multiple of model.heads ({self.heads}).")


class _Block(nn.Module):
    """A pre-LN GPT block with token-level causal attention and an optional key/value cache."""

    def __init__(self, dim: int, heads: int):
        super().__init__()
        self.heads = heads
        self.norm1, self.norm2 = nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.qkv, self.proj = nn.Linear(dim, 3 * dim), nn.Linear(dim, dim)
        self.mlp = nn.Sequential(nn.Linear(dim, 4 * dim), nn.GELU(), nn.Linear(4 * dim, dim))

    def forward(self, x: torch.Tensor, cache: KVCache | None = None) -> torch.Tensor:
        """``x`` ``(B, n, dim)``; with ``cache``, the keys and values of ``x`` are appended to it and
        ``x`` attends to every cached position (a fresh cache: causally within ``x``)."""
        b, n, d = x.shape
        q, k, v = (t.view(b, n, self.heads, -1).transpose(1, 2) for t in self.qkv(self.norm1(x)).chunk(3, -1))
        past = cache.length if cache is not None else 0
        if cache is not None:
            k, v = cache.append(k, v)
        if past == 0 or n == 1:  # a fresh sequence is causal; one new position sees everything before it
            out = F.scaled_dot_product_attention(q, k, v, is_causal=past == 0)
        else:  # n new positions after `past` cached ones: new position i sees up to past + i
            seen = torch.ones(n, past + n, dtype=torch.bool, device=x.device).tril(past)
            out = F.scaled_dot_product_attention(q, k, v, attn_mask=seen)
        x = x + self.proj(out.transpose(1, 2).reshape(b, n, d))
        return x + self.mlp(self.norm2(x))


class KVCache:
    """One block's keys and values ``(B, heads, capacity, d)``, preallocated for the whole
    generation so that appending a position writes in place (no copy of the earlier ones)."""

    def __init__(self, capacity: int):
        self.capacity, self.length, self.k, self.v = capacity, 0, None, None

    def append(self, k: torch.Tensor, v: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Store ``k``, ``v`` ``(B, heads, n, d)`` after the cached positions; returns all of them."""
        n = k.shape[2]
        if self.k is None:
            shape = (k.shape[0], k.shape[1], self.capacity, k.shape[3])
            self.k, self.v = k.new_empty(shape), v.new_empty(shape)
        if self.length + n > self.capacity:
            raise ValueError(f"KVCache holds {self.capacity} positions; {self.length} + {n} do not fit")
        self.k[:, :, self.length : self.length + n] = k
        self.v[:, :, self.length : self.length + n] = v
        self.length += n
        return self.k[:, :, : self.length], self.v[:, :, : self.length]

    def select(self, index: torch.Tensor) -> "KVCache":
        """The cache of rows ``index`` (a gather: rows may repeat)."""
        out = KVCache(self.capacity)
        out.length, out.k, out.v = self.length, self.k[index], self.v[index]
        return out


class IrisWorldModel(nn.Module):
    """Tokenizer + autoregressive transformer (see the module doc).

    Examples:
        >>> wm = IrisWorldModel(frame_size=16, action_dim=2, history=2, grid=2, codes=8, code_dim=4, channels=4,
        ...                     dim=8, depth=1, heads=2)
        >>> tokens = wm.tokenize(torch.zeros(3, 16, 16, 3, dtype=torch.uint8))
        >>> tokens.shape, tokens.dtype
        (torch.Size([3, 4]), torch.int64)
        >>> wm.generate(tokens[:, None].expand(3, 2, 4), torch.zeros(3, 2, 2)).shape
        torch.Size([3, 4])
    """

    def __init__(self, frame_size: int, action_dim: int, history: int, grid: int = 4, codes: int = 512,
                 code_dim: int = 64, channels: int = 32, dim: int = 128, depth: int = 2, heads: int = 4,
                 commitment: float = 0.25, normalized_codes: bool = True, restart_dead_codes: int = 20,
                 restart_until: int = 200):
        super().__init__()
        self.dims = dict(frame_size=frame_size, action_dim=action_dim, history=history, grid=grid, codes=codes,
                         code_dim=code_dim, channels=channels, dim=dim, depth=depth, heads=heads, commitment=commitment,
                         normalized_codes=normalized_codes, restart_dead_codes=restart_dead_codes,
                         restart_until=restart_until)
        c, self.k, self.history, self.commitment = channels, grid * grid, history, commitment
        self.normalized_codes, self.restart_dead_codes = normalized_codes, restart_dead_codes
        self.restart_until = restart_until
        # training steps' code counts since the last restart of unused codes (not saved: a resumed
        # run starts a fresh count)
        self.register_buffer("_code_counts", torch.zeros(codes), persistent=False)
        self._counted_steps = 0
        # training steps taken (saved, so a resumed run stops restarting codes at the same step)
        self.register_buffer("_training_steps", torch.zeros((), dtype=torch.long))
        self.encoder = nn.Sequential(
            nn.Conv2d(3, c, 4, stride=2, padding=1), nn.ReLU(), nn.Conv2d(c, c, 4, stride=2, padding=1), nn.ReLU(),
            nn.Conv2d(c, code_dim, 3, padding=1), nn.AdaptiveAvgPool2d(grid))
        self.codebook = nn.Embedding(codes, code_dim)
        if not normalized_codes:  # the original VQ-VAE init; unit codes start spread over the sphere (N(0, 1))
            nn.init.uniform_(self.codebook.weight, -1.0 / codes, 1.0 / codes)
        self.decoder = TransposedConvDecoder(self.k, code_dim, frame_size, channels)
        self.token_embedding = nn.Embedding(codes, dim)
        self.action_embedding = nn.Linear(action_dim, dim)
        self.positions = nn.Parameter(torch.zeros(1, (history + 1) * (self.k + 1), dim))
        self.blocks = nn.ModuleList(_Block(dim, heads) for _ in range(depth))
        self.norm = nn.LayerNorm(dim)
        self.head = nn.Linear(dim, codes)

    # -- tokenizer ---------------------------------------------------------------------------
    def _encode(self, pixels: torch.Tensor) -> torch.Tensor:
        """``(N, S, S, 3)`` uint8 -> continuous ``(N, K, code_dim)``."""
        x = to_unit(pixels).permute(0, 3, 1, 2) - 0.5
        z = self.encoder(x).flatten(2).transpose(1, 2)
        return F.normalize(z, dim=-1) if self.normalized_codes else z

    def _codebook(self) -> torch.Tensor:
        """The code vectors ``(codes, code_dim)``: unit vectors with ``normalized_codes``."""
        w = self.codebook.weight
        return F.normalize(w, dim=-1) if self.normalized_codes else w

    def _quantise(self, z: torch.Tensor) -> torch.Tensor:
        """Nearest code index of every vector ``(..., code_dim)`` -> ``(...)``."""
        distances = (z.unsqueeze(-2) - self._codebook()).pow(2).sum(-1)
        return distances.argmin(-1)

    @torch.no_grad()
    def tokenize(self, pixels: torch.Tensor) -> torch.Tensor:
        """``(..., S, S, 3)`` uint8 -> token ids ``(..., K)``."""
        lead = pixels.shape[:-3]
        return self._quantise(self._encode(pixels.reshape(-1, *pixels.shape[-3:]))).view(*lead, self.k)

    def code_vectors(self, tokens: torch.Tensor) -> torch.Tensor:
        return F.embedding(tokens, self._codebook())

    # -- transformer -------------------------------------------------------------------------
    def _sequence(self, tokens: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Frames ``(B, T, K)`` and their actions ``(B, T, A)`` -> ``(B, T * (K + 1), dim)``."""
        b, t, _ = tokens.shape
        frame = self.token_embedding(tokens)  # (B, T, K, dim)
        act = self.action_embedding(actions.to(frame.dtype)).unsqueeze(2)  # (B, T, 1, dim)
        return torch.cat([frame, act], 2).reshape(b, t * (self.k + 1), -1)

    def _logits(self, sequence: torch.Tensor, caches: list[KVCache] | None = None, start: int = 0,
                last_only: bool = False) -> torch.Tensor:
        """Logits at every position of ``sequence`` ``(B, n, dim)`` (token-level causal), which
        begins at position ``start`` (``last_only``: at its last position, ``(B, 1, codes)``); with
        ``caches`` (one per block, extended in place) earlier positions' keys and values are reused."""
        x = self._blocks(sequence, caches, start)
        return self.head(self.norm(x[:, -1:] if last_only else x))

    def _blocks(self, sequence: torch.Tensor, caches: list[KVCache] | None = None, start: int = 0) -> torch.Tensor:
        x = sequence + self.positions[:, start : start + sequence.shape[1]]
        for i, block in enumerate(self.blocks):
            x = block(x, caches[i] if caches is not None else None)
        return x

    @torch.no_grad()
    def generate(self, tokens: torch.Tensor, actions: torch.Tensor, use_cache: bool = True) -> torch.Tensor:
        """The next frame's tokens ``(B, K)`` after history ``tokens`` ``(B, T, K)`` with actions
        ``(B, T, A)`` (the last one leads to the new frame), greedily, one token at a time. With
        ``use_cache`` (default) each new token costs one position's pass over cached keys and
        values, as IRIS does, and rows with a common prefix (a planner's candidates from one
        state) compute it once (:meth:`_shared_prefix_pass`); without, the whole sequence is
        recomputed for every token (same tokens)."""
        sequence = self._sequence(tokens, actions)
        out = []
        if not use_cache:
            for _ in range(self.k):
                nxt = self._logits(sequence, last_only=True)[:, -1].argmax(-1)
                out.append(nxt)
                sequence = torch.cat([sequence, self.token_embedding(nxt)[:, None]], 1)
            return torch.stack(out, 1)
        caches, last = self._shared_prefix_pass(tokens, actions, sequence)
        logits = self.head(self.norm(last))
        position = sequence.shape[1]
        for i in range(self.k):
            nxt = logits[:, -1].argmax(-1)  # (B,)
            out.append(nxt)
            if i + 1 < self.k:
                logits = self._logits(self.token_embedding(nxt)[:, None], caches, start=position)
                position += 1
        return torch.stack(out, 1)

    def _shared_prefix_pass(self, tokens: torch.Tensor, actions: torch.Tensor, sequence: torch.Tensor):
        """Every row's sequence through the blocks, each distinct prefix once; returns the rows'
        caches (with room for the ``K - 1`` tokens to come) and their last position's output.

        The sequence is cut into segments: ``[frame j, action j]`` for every history frame but the
        newest, then the newest frame, then its action (each row's own). Segment by segment, rows
        whose whole prefix so far is equal form one group, computed once; a group's cache is
        gathered from its parent group's before its next segment. A planner's candidates from one
        state share every observed frame; at later rollout steps they share the oldest frames.
        """
        b, t, k = tokens.shape
        bounds = [(j * (k + 1), (j + 1) * (k + 1)) for j in range(t - 1)]
        bounds += [((t - 1) * (k + 1), t * (k + 1) - 1), (t * (k + 1) - 1, t * (k + 1))]
        keys = torch.cat([tokens.to(actions), actions], 2)  # (B, T, K + A): a frame and its action
        keys = [keys[:, j].flatten(1) for j in range(t - 1)] + [tokens[:, -1].to(actions), actions[:, -1]]
        capacity = sequence.shape[1] + self.k - 1
        group = torch.zeros(b, dtype=torch.long, device=tokens.device)  # every row: one group before segment 0
        caches, x = None, None
        for (lo, hi), key in zip(bounds, keys):
            _, new_group = torch.unique(torch.cat([group[:, None].to(key), key], 1), dim=0, return_inverse=True)
            first = torch.zeros(int(new_group.max()) + 1, dtype=torch.long, device=group.device)
            first.scatter_(0, new_group, torch.arange(b, device=group.device))  # one row of each group
            caches = ([KVCache(capacity) for _ in self.blocks] if caches is None
                      else [cache.select(group[first]) for cache in caches])
            x = self._blocks(sequence[first, lo:hi], caches, start=lo)
            group = new_group
        return [cache.select(group) for cache in caches], x[group, -1:]

    # -- training ----------------------------------------------------------------------------
    def loss(self, pixels: torch.Tensor, action: torch.Tensor) -> dict[str, torch.Tensor]:
        """Tokenizer (reconstruction + VQ) and next-token losses on a window ``(B, H+1, S, S, 3)``."""
        b, t = pixels.shape[:2]
        z = self._encode(pixels.flatten(0, 1))  # (B*(H+1), K, d)
        ids = self._quantise(z.detach())
        if self.training:
            self._training_steps += 1
        if self._restarting() and self._restart_unused_codes(ids, z.detach()):
            ids = self._quantise(z.detach())  # some codes moved: quantise against the new codebook
        q = self.code_vectors(ids)
        vq = F.mse_loss(q, z.detach()) + self.commitment * F.mse_loss(z, q.detach())
        z_q = z + (q - z).detach()  # straight-through
        reconstruction = F.mse_loss(self.decoder(z_q), to_unit(pixels.flatten(0, 1)))
        tokens = ids.view(b, t, self.k)  # detached targets for the transformer
        actions = torch.cat([action, torch.zeros_like(action[:, :1])], 1)  # the last frame has no action yet
        logits = self._logits(self._sequence(tokens, actions)[:, :-1])  # position i predicts element i + 1
        targets = self._sequence_targets(tokens)[:, 1:]
        keep = targets >= 0  # frame tokens after the first frame; action slots and frame 0 are not targets
        keep[:, : self.k] = False
        prediction = F.cross_entropy(logits[keep], targets[keep])
        loss = reconstruction + vq + prediction
        accuracy = (logits[keep].argmax(-1) == targets[keep]).float().mean()
        # codebook use: the perplexity of the batch's codes (1: every frame one code, a collapse)
        share = torch.bincount(ids.flatten(), minlength=self.codebook.num_embeddings).float() / ids.numel()
        perplexity = torch.exp(-(share * share.clamp_min(1e-12).log()).sum())
        return {"loss": loss, "reconstruction_loss": reconstruction.detach(), "vq_loss": vq.detach(),
                "token_loss": prediction.detach(), "token_accuracy": accuracy.detach(), "code_perplexity": perplexity}

    def _restarting(self) -> bool:
        """Whether this training step may restart unused codes: only in the first ``restart_until``
        steps. A restart renames the tokens of every frame whose encoder vector a moved code now
        matches best, so the transformer's targets change under it; restarting for the whole run
        (every 20 steps, hundreds of codes) held its next-token accuracy at 0.05 on PushT quick
        after two epochs, where frames one step apart share 86 % of their tokens."""
        return (self.training and bool(self.restart_dead_codes)
                and (not self.restart_until or int(self._training_steps) <= self.restart_until))

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        # checkpoints written before the step count was saved: count from 0
        state_dict.setdefault(prefix + "_training_steps", torch.zeros((), dtype=torch.long))
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    @torch.no_grad()
    def _restart_unused_codes(self, ids: torch.Tensor, z: torch.Tensor) -> bool:
        """Every ``restart_dead_codes`` training steps, codes no frame used since the last check
        are moved onto encoder vectors of this batch (drawn with the seeded global generator),
        as in Jukebox and SoundStream. Without it the codebook collapsed to a single code within
        the first epoch on PushT quick (every frame one token: a world model that sees nothing).
        Under torchrun the counts are summed over ranks and rank 0's draws are broadcast, so the
        codebooks stay equal. Returns whether any code moved."""
        self._code_counts += torch.bincount(ids.flatten(), minlength=len(self._code_counts)).to(self._code_counts)
        self._counted_steps += 1
        if self._counted_steps < self.restart_dead_codes:
            return False
        distributed = torch.distributed.is_available() and torch.distributed.is_initialized()
        if distributed:
            torch.distributed.all_reduce(self._code_counts)
        dead = self._code_counts == 0
        flat = z.reshape(-1, z.shape[-1])
        picks = flat[torch.randint(len(flat), (len(dead),), device=flat.device)]
        if distributed:
            torch.distributed.broadcast(picks, 0)
        self.codebook.weight[dead] = picks[dead].to(self.codebook.weight)
        self._code_counts.zero_()
        self._counted_steps = 0
        return bool(dead.any())

    def _sequence_targets(self, tokens: torch.Tensor) -> torch.Tensor:
        """Token id at every sequence element, -1 at action slots: ``(B, T * (K + 1))``."""
        b, t, _ = tokens.shape
        slots = torch.full((b, t, 1), -1, dtype=tokens.dtype, device=tokens.device)
        return torch.cat([tokens, slots], 2).reshape(b, -1)


class IrisEnv(LatentGoalEnv):
    """The IRIS-style model as a TorchRL env. State: ``tokens`` ``(H, K)`` of the history frames,
    ``actions`` ``(H, A)`` (the actions between them; the newest slot is a placeholder),
    ``goal_vectors`` ``(K, code_dim)`` and ``goal_distance`` ``(1,)``; a step generates the next
    frame's tokens and rewards the decrease of the goal distance.

    Examples:
        >>> from torchrl.envs.utils import check_env_specs
        >>> wm = IrisWorldModel(frame_size=16, action_dim=2, history=2, grid=2, codes=8, code_dim=4, channels=4,
        ...                     dim=8, depth=1, heads=2)
        >>> check_env_specs(IrisEnv(wm, observer=None, low=-torch.ones(2), high=torch.ones(2)))
    """

    def __init__(self, model: IrisWorldModel, observer, low: torch.Tensor, high: torch.Tensor, device="cpu"):
        # every function takes any leading batch dims: (..., H, K) tokens, (..., H, A) actions, (..., A) a
        def with_action(actions, a):
            return torch.cat([actions[..., :-1, :], a[..., None, :].to(actions)], -2)

        def advance(tokens, actions, a, new_frame):
            tokens = torch.cat([tokens[..., 1:, :], new_frame[..., None, :]], -2)
            return tokens, torch.cat([with_action(actions, a)[..., 1:, :], torch.zeros_like(a[..., None, :])], -2)

        def distance(tokens, goal):
            return (model.code_vectors(tokens[..., -1, :]) - goal).pow(2).mean((-2, -1)).unsqueeze(-1)

        class Step(nn.Module):
            def forward(self, tokens, actions, a, goal, d):
                lead, (h, k) = tokens.shape[:-2], tokens.shape[-2:]
                seq_actions = with_action(actions, a)
                new_frame = model.generate(tokens.reshape(-1, h, k), seq_actions.reshape(-1, h, a.shape[-1]))
                tokens, actions = advance(tokens, actions, a, new_frame.view(*lead, k))
                d_new = distance(tokens, goal)
                return tokens, actions, d - d_new, d_new

        d, h, k = model.dims, model.history, model.k
        spec = Composite(
            tokens=Bounded(0, d["codes"] - 1, (h, k), dtype=torch.int64), actions=Unbounded((h, d["action_dim"])),
            goal_vectors=Unbounded((k, d["code_dim"])), goal_distance=Unbounded((1,)), shape=())
        super().__init__(Step(), ["tokens", "actions", "action", "goal_vectors", "goal_distance"],
                         ["tokens", "actions", "reward", "goal_distance"], spec, observer, low, high, device)
        self.model, self._advance, self._distance = model, advance, distance

    @torch.no_grad()
    def _tokens(self, obs) -> torch.Tensor:
        pixels, _ = self.observer(obs["pixels"], obs["proprio"])
        return self.model.tokenize(pixels.to(self.device))

    def initial_state(self, observations, goal) -> TensorDict:
        """History filled with the first observation; no actions yet."""
        first = self._tokens(observations)  # (E, K)
        tokens = first[:, None].expand(-1, self.model.history, -1).clone()
        goal_vectors = self.model.code_vectors(self._tokens(goal)).detach()
        actions = torch.zeros(len(first), self.model.history, self.action_spec.shape[-1], device=first.device)
        return TensorDict({"tokens": tokens, "actions": actions, "goal_vectors": goal_vectors,
                           "goal_distance": self._distance(tokens, goal_vectors).detach()}, batch_size=[len(first)])

    def observe(self, state, action, observations) -> TensorDict:
        """Shift the real new frame's tokens and the executed action into the history."""
        tokens, actions = self._advance(state["tokens"], state["actions"], action, self._tokens(observations))
        return state.clone().update({"tokens": tokens, "actions": actions,
                                     "goal_distance": self._distance(tokens, state["goal_vectors"]).detach()})


class IrisEntry(LatentGoalEntry):
    """Builds, trains and plans with :class:`IrisWorldModel` (pixel inputs).

    Examples:
        >>> from dinowm_rl.models.registry import MODELS, ModelDims
        >>> entry = MODELS.get("iris")
        >>> model = entry.build(entry.options(grid=2, codes=8, code_dim=4, channels=4, dim=8, depth=1, heads=2),
        ...                     ModelDims(frame_shape=(16, 16, 3), action_dim=2, proprio_dim=2), history=2)
        >>> entry.from_config(entry.config_of(model)).dims == model.dims
        True
    """

    name = "iris"
    options = IrisOptions
    module_class = IrisWorldModel
    env_class = IrisEnv

    def build(self, options: IrisOptions, dims: ModelDims, history: int) -> IrisWorldModel:
        return IrisWorldModel(dims.frame_shape[0], dims.action_dim, history, options.grid, options.codes,
                              options.code_dim, options.channels, options.dim, options.depth, options.heads,
                              options.commitment, options.normalized_codes, options.restart_dead_codes,
                              options.restart_until)

    def loss(self, model: IrisWorldModel, batch: TensorDictBase) -> dict[str, torch.Tensor]:
        return model.loss(batch["frames"], batch["action"])


IRIS = IrisEntry()
