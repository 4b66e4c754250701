"""Flow-matching action-chunk policy (paper sec. 4.4 loss family, CPU-sized).

The policy predicts a chunk of ``H`` joint targets from one observation::

    observation at frame t:   x_t = [observation.state (D_s), environment_state (D_e), CNN(images)]
    targets:                  a_t, a_{t+1}, ..., a_{t+H-1}          (H, D)
    executed (receding):      a_t ... a_{t+n-1}, then re-plan at frame t+n

Training (rectified flow): ``A0 ~ N(0, I)``, ``A1`` the normalised chunk, flow
time ``tau ~ U(0, 1)``, ``A_tau = (1 - tau) A0 + tau A1``; the velocity field
``v_theta(A_tau, tau, x_t)`` regresses ``A1 - A0``. By default (``parameterization =
"sample"``) the MLP outputs the clean chunk ``A1_hat`` and ``v_theta = (A1_hat - A_tau) /
max(1 - tau, tau_eps)``, the form of the optimal velocity, so the network never has to copy
the ``H*D`` noise coordinates through its hidden layers. The per-target error
``l[b, n] = mean_d (v_theta - (A1 - A0))[b, n, d]^2`` (averaged over the action
coordinates) is what :func:`csdw_core.policy.loss.weighted_flow_loss` weights
(eq. 7). Inference integrates ``dA/dtau = v_theta`` with ``flow_steps`` Euler
steps from noise to ``tau = 1``.
"""

from __future__ import annotations

import json
import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from csdw_core.constants import ACTION, OBS_ENV_STATE, OBS_STATE
from csdw_core.policy.configuration import PolicyConfig
from csdw_core.policy.images import resize_frames

ACTION_IS_PAD = "action_is_pad"
"""Batch key: ``(B, H)`` bool, True for chunk targets past the episode end."""
OBS_STATE_DELTA = "observation.state_delta"
"""Derived observation ``(B, D_s)``: ``observation.state`` minus the previous frame's (0 at a start)."""
ACTION_WEIGHT = "action_weight"
"""Batch key: ``(B, H)`` float, each target's own frame weight ``w[i_b, q_bn]`` (0 on padding)."""


@dataclass
class NormStats:
    """Mean/std normalisation statistics per feature, computed on the training split.

    Attributes:
        features: feature key -> {"mean": (D,), "std": (D,)} as float lists.
    """

    features: dict[str, dict[str, list[float]]] = field(default_factory=dict)

    @classmethod
    def compute(cls, arrays: dict[str, np.ndarray], std_floor: float = 1e-3) -> NormStats:
        """Statistics of ``{key: (N, D) array}`` (rows = training frames)."""
        feats = {}
        for key, arr in arrays.items():
            arr = np.asarray(arr, dtype=np.float64)
            feats[key] = {
                "mean": arr.mean(axis=0).tolist(),
                "std": np.maximum(arr.std(axis=0), std_floor).tolist(),
            }
        return cls(feats)

    def dim(self, key: str) -> int:
        return len(self.features[key]["mean"]) if key in self.features else 0

    def to_json(self) -> str:
        return json.dumps({"features": self.features}, indent=2)

    @classmethod
    def from_json(cls, text: str) -> NormStats:
        data = json.loads(text)
        return cls(
            {
                k: {"mean": list(v["mean"]), "std": list(v["std"])}
                for k, v in data["features"].items()
            }
        )


def time_embedding(tau: Tensor, dim: int) -> Tensor:
    """Sinusoidal embedding of the flow time: ``(B,)`` in [0, 1] -> ``(B, dim)``."""
    half = dim // 2
    freqs = torch.exp(
        torch.linspace(0.0, math.log(1000.0), half, device=tau.device, dtype=tau.dtype)
    )
    ang = tau[:, None] * freqs[None, :] * math.pi
    return torch.cat([torch.sin(ang), torch.cos(ang)], dim=-1)


class ImageEncoder(nn.Module):
    """Small CNN: ``(B, 3, h, w)`` float images in [0, 1] -> ``(B, F)`` features."""

    def __init__(self, image_size: int, feature_dim: int) -> None:
        super().__init__()
        self.image_size = image_size
        self.net = nn.Sequential(
            nn.Conv2d(3, 16, 5, stride=2, padding=2),
            nn.SiLU(),
            nn.Conv2d(16, 32, 3, stride=2, padding=1),
            nn.SiLU(),
            nn.Conv2d(32, 64, 3, stride=2, padding=1),
            nn.SiLU(),
            nn.AdaptiveAvgPool2d(1),
            nn.Flatten(),
            nn.Linear(64, feature_dim),
        )

    def forward(self, images: Tensor) -> Tensor:
        if images.shape[-2:] != (self.image_size, self.image_size):
            images = F.interpolate(
                images,
                size=(self.image_size, self.image_size),
                mode="bilinear",
                align_corners=False,
                antialias=True,
            )
        return self.net(images * 2.0 - 1.0)


class FlowMatchingPolicy(nn.Module):
    """Velocity-field MLP ``v_theta(A_tau, tau, x)`` over a chunk of H joint targets.

    Args:
        config: architecture (H, widths, Euler steps, inputs).
        stats: normalisation statistics; must hold ``observation.state`` and ``action``
            (and ``observation.environment_state`` when ``config.use_env_state`` and present).
            They become buffers, so they travel with the weights and the device.
    """

    def __init__(self, config: PolicyConfig, stats: NormStats) -> None:
        super().__init__()
        self.config = config
        self.stats = stats
        for key in (OBS_STATE, ACTION):
            if key not in stats.features:
                raise ValueError(f"normalisation stats lack {key!r}")
        self.state_dim = stats.dim(OBS_STATE)
        if config.state_delta and OBS_STATE_DELTA not in stats.features:
            raise ValueError(f"normalisation stats lack {OBS_STATE_DELTA!r} (state_delta is on)")
        delta_dim = self.state_dim if config.state_delta else 0
        self.env_dim = stats.dim(OBS_ENV_STATE) if config.use_env_state else 0
        self.action_dim = stats.dim(ACTION)
        self.obs_keys = (
            [OBS_STATE]
            + ([OBS_STATE_DELTA] if delta_dim else [])
            + ([OBS_ENV_STATE] if self.env_dim else [])
        )
        for key in [*self.obs_keys, ACTION]:
            buf = key.replace(".", "_")
            self.register_buffer(
                f"{buf}_mean", torch.tensor(stats.features[key]["mean"], dtype=torch.float32)
            )
            self.register_buffer(
                f"{buf}_std", torch.tensor(stats.features[key]["std"], dtype=torch.float32)
            )
        self.image_encoders = nn.ModuleDict(
            {
                key.replace(".", "_"): ImageEncoder(config.image_size, config.image_feature_dim)
                for key in config.image_keys
            }
        )
        H, D = config.chunk_size, self.action_dim
        in_dim = (
            self.state_dim
            + delta_dim
            + self.env_dim
            + len(config.image_keys) * config.image_feature_dim
            + H * D
            + config.time_embed_dim
        )
        layers: list[nn.Module] = []
        width = in_dim
        for _ in range(config.num_layers):
            layers += [nn.Linear(width, config.hidden_dim), nn.SiLU()]
            width = config.hidden_dim
        layers.append(nn.Linear(width, H * D))
        self.velocity = nn.Sequential(*layers)

    # -- normalisation -------------------------------------------------------------------------
    def _norm(self, key: str, x: Tensor) -> Tensor:
        buf = key.replace(".", "_")
        return (x - getattr(self, f"{buf}_mean")) / getattr(self, f"{buf}_std")

    def _unnorm(self, key: str, x: Tensor) -> Tensor:
        buf = key.replace(".", "_")
        return x * getattr(self, f"{buf}_std") + getattr(self, f"{buf}_mean")

    def encode_observation(self, batch: dict[str, Tensor]) -> Tensor:
        """Normalised observation features ``(B, D_o)`` from a batch of observations."""
        parts = [self._norm(key, batch[key].float()) for key in self.obs_keys]
        for key in self.config.image_keys:
            parts.append(self.image_encoders[key.replace(".", "_")](batch[key].float()))
        return torch.cat(parts, dim=-1)

    def velocity_field(self, a_tau: Tensor, tau: Tensor, obs_feat: Tensor) -> Tensor:
        """``v_theta``: ``(B, H, D)`` noisy normalised chunk, ``(B,)`` time, ``(B, D_o)`` -> ``(B, H, D)``."""
        b = a_tau.shape[0]
        x = torch.cat(
            [obs_feat, a_tau.reshape(b, -1), time_embedding(tau, self.config.time_embed_dim)],
            dim=-1,
        )
        out = self.velocity(x).reshape(b, self.config.chunk_size, self.action_dim)
        if self.config.parameterization == "velocity":
            return out
        # sample parameterization: out = A1_hat, v = (A1_hat - A_tau) / (1 - tau)
        denom = (1.0 - tau).clamp_min(self.config.tau_eps).to(out.dtype)[:, None, None]
        return (out - a_tau.to(out.dtype)) / denom

    # -- training ------------------------------------------------------------------------------
    def compute_loss(
        self,
        batch: dict[str, Tensor],
        noise: Tensor | None = None,
        tau: Tensor | None = None,
        generator: torch.Generator | None = None,
    ) -> Tensor:
        """Per-target flow-matching errors ``l[b, n]``, shape ``(B, H)``.

        Args:
            batch: observations and ``action`` ``(B, H, D)`` raw chunk targets.
            noise: ``(B, H, D)`` source sample ``A0``; drawn from ``generator`` when None.
            tau: ``(B,)`` flow times in [0, 1]; drawn uniformly from ``generator`` when None.

        Returns:
            ``(B, H)`` squared velocity error of each target averaged over its ``D``
            action coordinates. Padding and weights are applied by the loss (eq. 7).
        """
        a1 = self._norm(ACTION, batch[ACTION].float())
        b = a1.shape[0]
        if noise is None:
            noise = torch.randn(a1.shape, generator=generator, device="cpu").to(a1.device)
        if tau is None:
            tau = torch.rand((b,), generator=generator, device="cpu").to(a1.device)
        a_tau = (1.0 - tau[:, None, None]) * noise + tau[:, None, None] * a1
        v = self.velocity_field(a_tau, tau, self.encode_observation(batch))
        return ((v.float() - (a1 - noise)) ** 2).mean(dim=-1)

    # -- inference -----------------------------------------------------------------------------
    @torch.no_grad()
    def sample_actions(
        self,
        batch: dict[str, Tensor],
        generator: torch.Generator | None = None,
        noise: Tensor | None = None,
    ) -> Tensor:
        """Euler-integrate the flow from noise to a raw action chunk ``(B, H, D)``.

        ``noise``: the source sample ``(B, H, D)`` (before ``noise_scale``); drawn from
        ``generator`` when None.

        The same integration as calling :meth:`velocity_field` at every Euler step, with the
        first layer's input split by hand: the observation's and the flow time's share of it
        do not change during the integration, so they are computed once per chunk, not once per
        step (a chunk costs about half as much at batch 1; it is predicted once per control step
        under temporal ensembling). Equal to the per-step form to float rounding (tested).
        """
        obs_feat = self.encode_observation(batch)
        b = obs_feat.shape[0]
        h, d = self.config.chunk_size, self.action_dim
        if noise is None:
            noise = torch.randn((b, h, d), generator=generator, device="cpu")
        elif tuple(noise.shape) != (b, h, d):
            raise ValueError(f"noise must have shape {(b, h, d)}, got {tuple(noise.shape)}")
        a = noise.to(obs_feat.device, torch.float32)
        if self.config.noise_scale != 1.0:
            a = a * self.config.noise_scale
        steps = self.config.flow_steps
        dt = 1.0 / steps
        taus = torch.tensor([k * dt for k in range(steps)], device=obs_feat.device)
        first, rest = self.velocity[0], self.velocity[1:]
        o = obs_feat.shape[1]
        w_obs, w_a, w_t = (
            first.weight[:, :o],
            first.weight[:, o : o + h * d],
            first.weight[:, o + h * d :],
        )
        # (steps, B, hidden): bias + observation + flow-time parts of the first layer
        fixed = (
            F.linear(obs_feat, w_obs, first.bias)[None]
            + F.linear(time_embedding(taus, self.config.time_embed_dim), w_t)[:, None]
        )
        # the sample parameterization's v = (A1_hat - A_tau) / max(1 - tau, tau_eps)
        inv_denom = 1.0 / (1.0 - taus).clamp_min(self.config.tau_eps)
        x = a.reshape(b, h * d)
        for k in range(steps):
            out = rest(torch.addmm(fixed[k], x.to(fixed.dtype), w_a.t())).float()
            v = out if self.config.parameterization == "velocity" else (out - x) * inv_denom[k]
            x = x + dt * v
        return self._unnorm(ACTION, x.reshape(b, h, d))


def env_observation_to_batch(
    obs: dict[str, Any],
    config: PolicyConfig,
    device: torch.device | str = "cpu",
    previous_state: np.ndarray | None = None,
) -> dict[str, Tensor]:
    """Map one gym observation (``agent_pos``, ``environment_state``, ``pixels``) to a batch of 1.

    Camera frames go through :func:`csdw_core.policy.images.resize_frames` (the training rule).
    With ``config.state_delta``, ``observation.state_delta`` is ``agent_pos - previous_state``
    (zero when ``previous_state`` is None: the first step, as an episode's first frame).
    """
    state = np.asarray(obs["agent_pos"], dtype=np.float32)
    batch = {OBS_STATE: torch.as_tensor(state)[None]}
    if config.state_delta:
        prev = state if previous_state is None else np.asarray(previous_state, dtype=np.float32)
        batch[OBS_STATE_DELTA] = torch.as_tensor(state - prev)[None]
    if "environment_state" in obs:
        batch[OBS_ENV_STATE] = torch.as_tensor(
            np.asarray(obs["environment_state"], dtype=np.float32)
        )[None]
    for key in config.image_keys:
        cam = key.rsplit(".", 1)[-1]
        # (h, w, 3) uint8 -> (1, 3, S, S) uint8, resized exactly as the training frames
        img = resize_frames(np.asarray(obs["pixels"][cam])[None], config.image_size)
        batch[key] = torch.from_numpy(img).float() / 255.0
    return {k: v.to(device) for k, v in batch.items()}


class RecedingHorizonController:
    """Execute the first ``n_action_steps`` targets of each predicted chunk, then re-plan.

    ::

        frame:   t  t+1 ... t+n-1 | t+n ...
        chunk:   [a_t ... a_{t+H-1}] predicted at t; a_t..a_{t+n-1} executed
                                  | new chunk predicted from the observation at t+n
    """

    def __init__(
        self,
        policy: FlowMatchingPolicy,
        n_action_steps: int | None = None,
        generator: torch.Generator | None = None,
    ) -> None:
        self.policy = policy
        self.n_action_steps = n_action_steps or policy.config.n_action_steps
        if not 1 <= self.n_action_steps <= policy.config.chunk_size:
            raise ValueError(
                f"n_action_steps must be in [1, {policy.config.chunk_size}], got {self.n_action_steps}"
            )
        self.generator = generator
        self._queue: deque[np.ndarray] = deque()
        self._previous_state: np.ndarray | None = None
        self.replans = 0

    def reset(self) -> None:
        self._queue.clear()
        self._previous_state = None
        self.replans = 0

    def act(self, obs: dict[str, Any]) -> np.ndarray:
        """The next joint target ``(D,)`` for a gym observation (one call per env step)."""
        return act_alone(self, obs)

    # -- the batched protocol (several trials share one policy call: evaluate.rollout_many) --
    def needs_chunk(self) -> bool:
        """Whether this step re-plans."""
        return not self._queue

    def chunk_input(self, obs: dict[str, Any]) -> tuple[dict[str, Tensor], Tensor]:
        """``(observation batch of 1, flow noise (1, H, D))`` for this step's chunk; the noise
        comes from this controller's generator, as in :meth:`act`."""
        return chunk_input(self.policy, obs, self._previous_state, self.generator)

    def step(self, obs: dict[str, Any], chunk: np.ndarray | None) -> np.ndarray:
        """Advance one step, given the chunk ``(H, D)`` predicted for it when :meth:`needs_chunk`."""
        if chunk is not None:
            self._queue.extend(np.asarray(chunk[: self.n_action_steps], dtype=np.float32))
            self.replans += 1
        self._previous_state = np.asarray(obs["agent_pos"], dtype=np.float32).copy()
        return self._queue.popleft()


def chunk_input(
    policy: FlowMatchingPolicy,
    obs: dict[str, Any],
    previous_state: np.ndarray | None,
    generator: torch.Generator | None,
) -> tuple[dict[str, Tensor], Tensor]:
    """One observation's batch of 1 and its flow noise ``(1, H, D)`` (drawn from ``generator``)."""
    device = next(policy.parameters()).device
    batch = env_observation_to_batch(obs, policy.config, device, previous_state=previous_state)
    noise = torch.randn(
        (1, policy.config.chunk_size, policy.action_dim), generator=generator, device="cpu"
    )
    return batch, noise


def step_all(
    policy: FlowMatchingPolicy, controllers: list[Any], observations: list[dict[str, Any]]
) -> list[np.ndarray]:
    """One step of several controllers of ``policy`` (one trial each): every controller that
    re-plans gets its chunk from a single batched policy call, with its own noise."""
    need = [i for i, c in enumerate(controllers) if c.needs_chunk()]
    chunks: dict[int, np.ndarray] = {}
    if need:
        inputs = [controllers[i].chunk_input(observations[i]) for i in need]
        batch = {k: torch.cat([b[k] for b, _ in inputs]) for k in inputs[0][0]}
        noise = torch.cat([z for _, z in inputs])
        out = policy.sample_actions(batch, noise=noise).cpu().numpy()
        chunks = {i: out[j] for j, i in enumerate(need)}
    pairs = enumerate(zip(controllers, observations, strict=True))
    return [c.step(o, chunks.get(i)) for i, (c, o) in pairs]


def act_alone(controller: Any, obs: dict[str, Any]) -> np.ndarray:
    """One controller's step with its own policy call (the batch-of-one form of :func:`step_all`)."""
    return step_all(controller.policy, [controller], [obs])[0]
