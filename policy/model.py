"""The student network, all of it in this file: depth + BEM fusion through bidirectional cross-attention.

    depth (B,3,224,224) ─ MobileNet-V3-Small features ─► (B,576,7,7) ─ tokens (B,49,576) ─┐
    BEM   (B,3,224,224) ─ MobileNet-V3-Small features ─► (B,576,7,7) ─ tokens (B,49,576) ─┤
        depth2event = Attention(Q = depth, K = V = events)   (paper Eq. F_depth2event)     │
        event2depth = Attention(Q = events, K = V = depth)   (paper Eq. F_event2depth)     │
        F_fusion = depth2event + event2depth, flattened in token order ─► (B, 49·d_attn) ──┤
    state (B, STATE_DIM) ─ MLP ─► (B, state_hidden) ──────────────── concat ──────────────┘
        head MLP ─► (B, 2) ─ normalise ─► unit xy velocity (vx² + vy² = 1), scaled by v_set outside.
        (head="bins": head MLP ─► (B, n_bins) heading logits ─ decode ─► unit xy velocity)

Decisions: scaled dot-product attention over the 7×7 spatial tokens with learned Q/K/V projections
to ``attn_dim`` (the paper gives the softmax form, not the projections); one head. Where an
obstacle is (left or right) decides the dodge, so the tokens keep their place: a learned
positional embedding per backbone is added to its tokens before the attention
(``positional``), and the fused tokens are flattened in token order, not averaged
(``pooling="flatten"``). Sessions 1-4 averaged them without positions (``pooling="mean"``,
``positional=False``): the pooled feature could not tell left from right, and the network's
validation error stayed at that of a constant prediction.

Variants (``StudentConfig.variant``): ``fusion`` (both paths, summed), ``depth2event``,
``event2depth`` (one path), ``depth_only``/``event_only`` (one backbone, its projected tokens
pooled as ``pooling`` says; the other input is accepted and ignored, so every variant has the
same I/O signature).
Output head (``StudentConfig.head``): ``"regression"`` is the paper's, two numbers normalised to a
unit xy vector. ``"bins"`` (decision, session 6) scores ``n_bins`` headings evenly spaced over
±``bin_max_rad`` about the course axis, the xy labeller's own candidate set (SPS preset
``student_xy``: 12 samples per side from 0 to 1.3 rad, 23 headings), and decodes the heading of
the most likely bin, refined by the probability-weighted mean over it and its two neighbours,
to the same unit xy vector. Why: where the expert dodges left in one scene and right in a
nearly equal one, a regressed direction is their average, straight on. A classifier picks
one mode. On the validation split of the final session-6 dataset, for labels with |y| >= 0.5
(``tools/dodge_agreement.py``): the session-5 regression student got the sign right in 67 %
and dodged 0.25 on average (labels 0.77); the shipped bins student 71 % and 0.42
(models/README.md). ``"clearance"`` (session 26, policy.clearance): the head regresses the
labeller's clearance of each of its candidate paths, piece by piece, and the labeller's own
score and margin rule pick the heading inside the graph; with ``clearance_head="columns"``
(session 29, :class:`ColumnClearanceHead`) one MLP shared by the candidates reads, for each, the
fused tokens of the image column its heading looks through. The I/O signature and the ONNX output
(``velocity_xy``) are the same for every head.

ImageNet weights load from a local torchvision MobileNet-V3-Small state-dict file; nothing is
downloaded.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torchvision.models import mobilenet_v3_small

from perception.camera import DEFAULT_CAMERA
from policy.features import MIRROR_SIGNS, STATE_DIM

__all__ = ["StudentConfig", "StudentNet", "ColumnClearanceHead", "candidate_column_weights", "VARIANTS", "HEADS", "STATE_INPUTS", "BackboneSpec", "BACKBONE_SPECS", "BACKBONES",
           "BACKBONE_STRIDE_PX", "make_backbone", "load_backbone_weights", "mirror_inputs"]

VARIANTS = ("fusion", "depth2event", "event2depth", "depth_only", "event_only")
HEADS = ("regression", "bins", "clearance")
STATE_INPUTS = {"full": tuple(range(STATE_DIM)), "speed_alt": (7, 8), "speed_alt_y": (7, 8, 9),
                "vel_speed_alt_y": (0, 1, 2, 7, 8, 9)}  # feature indices kept
BACKBONE_CHANNELS = 576  # MobileNet-V3-Small's last feature map


@dataclass(frozen=True)
class BackboneSpec:
    """A feature extractor (StudentConfig.backbone). ``family``: the builder, either
    ``"mobilenet_v3_small"`` (torchvision's function of that name, also the name of the paper's
    backbone in BACKBONE_SPECS; ImageNet weights load; ``dilated``: its last stage at stride 16,
    dilation 2) or ``"small_cnn"`` (one stride per conv layer in ``layer_strides``). ``channels``: its last
    feature map's; ``stride_px``: one token per stride x stride pixels, derived."""

    family: str
    channels: int
    dilated: bool = False
    layer_strides: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        ok = (self.family == "mobilenet_v3_small" and not self.layer_strides) or (
            self.family == "small_cnn" and bool(self.layer_strides) and not self.dilated)
        if not ok:
            raise ValueError(f"a backbone is a mobilenet_v3_small (no layer strides) or a small_cnn (layer strides, "
                             f"not dilated); got {self}")

    @property
    def stride_px(self) -> int:
        if self.family == "small_cnn":
            return math.prod(self.layer_strides)
        return 16 if self.dilated else 32


def _small_cnn(*layer_strides: int) -> BackboneSpec:
    return BackboneSpec(family="small_cnn", channels=64, layer_strides=layer_strides)


# "small_cnn_s16" (session 27) is the small CNN with its last layer at stride 1, so a 96 px frame
# gives 6 x 6 tokens instead of 3 x 3 (each 14° of the 86° view wide, not 29°): a finer grid for
# heads that must place an obstacle to within a candidate heading (models/README.md, "A finer
# token grid"); "small_cnn_s8": its last two layers at stride 1, 12 x 12 tokens.
# "mobilenet_v3_small_s16" (session 28): torchvision's own dilated MobileNet-V3-Small
# (``mobilenet_v3_small(dilated=True)``; torchvision dilates the Large one the same way for its
# LR-ASPP segmentation model): the last stage keeps stride 16 and dilates its convolutions by 2,
# so it has the same tensors as the paper's backbone (ImageNet weights load unchanged) and
# 6 x 6 tokens at 96 px
BACKBONE_SPECS = {
    "mobilenet_v3_small": BackboneSpec(family="mobilenet_v3_small", channels=BACKBONE_CHANNELS),
    "mobilenet_v3_small_s16": BackboneSpec(family="mobilenet_v3_small", channels=BACKBONE_CHANNELS, dilated=True),
    "small_cnn": _small_cnn(2, 2, 2, 2, 2),
    "small_cnn_s16": _small_cnn(2, 2, 2, 2, 1),
    "small_cnn_s8": _small_cnn(2, 2, 2, 1, 1),
}
BACKBONES = {k: b.channels for k, b in BACKBONE_SPECS.items()}  # name -> channels of its last feature map
BACKBONE_STRIDE_PX = {k: b.stride_px for k, b in BACKBONE_SPECS.items()}


@dataclass(frozen=True)
class StudentConfig:
    variant: str = "fusion"
    image_size_px: int = 224
    attn_dim: int = 128
    state_dim: int = STATE_DIM
    state_hidden: int = 64
    head_hidden: int = 128
    # which state features reach the state MLP (the others are multiplied by 0 inside the
    # network, so the input signature stays (B, STATE_DIM)): "full", "speed_alt" = only
    # v_set and the altitude error (policy.features 7, 8), or "speed_alt_y" = those and the
    # lateral offset across the course (9; the presets since session 6, policy.features). Why: the velocity direction and the
    # attitude (the controller's tilt toward the current command) give away the expert's last
    # command; a student fed them learns to repeat its own motion and never starts a dodge in
    # closed loop (causal confusion). On data/cpu a linear fit of the label from the state alone
    # has a validation MSE of 0.076 against 0.114 for the constant, and 0.089 from the depth.
    # "vel_speed_alt_y" (session 19) adds the velocity back (0..2, not the attitude): the labels
    # of the expert on the depth frame depend on it (its path model starts from the velocity),
    # and DAgger labels the student's own states, which is what causal confusion needs.
    state_inputs: str = "full"
    pooling: str = "flatten"  # "flatten": fused tokens in order (B, T·d); "mean": averaged (B, d), sessions 1-4
    positional: bool = True  # learned positional embedding added to each backbone's tokens
    head: str = "regression"  # "regression" (paper): 2 outputs normalised; "bins": heading classifier; "clearance": candidate clearances (docstring)
    n_bins: int = 23  # head="bins": headings evenly spaced over [-bin_max_rad, bin_max_rad]
    bin_max_rad: float = 1.3  # the xy labeller's cone (policy.experts.sps SPS_PRESETS["student_xy"])
    # head="clearance" (session 26, policy.clearance): the labeller's candidates, n_per_side
    # headings per side from 0 to cand_phi_max_rad, each path in cand_pieces pieces (the
    # depth labeller's: phi_max_rad=0.75, n_per_direction=8; FeasibilityConfig.path_samples).
    # policy.clearance.CandidateGeometry takes its defaults from these three.
    cand_per_side: int = 8
    cand_phi_max_rad: float = 0.75
    cand_pieces: int = 6
    # head="clearance": "mlp" (session 26): the head MLP maps all fused tokens and the state to
    # every candidate's clearances; "columns" (session 29, ColumnClearanceHead): one small MLP,
    # shared by the candidates, reads the fused tokens of the image column that the candidate's
    # heading looks through, the tokens' mean and the state
    clearance_head: str = "mlp"
    # the native camera's horizontal field of view, degrees: clearance_head="columns" maps each
    # heading to the image column it looks through with it (candidate_column_weights). The
    # default is perception.camera.DEFAULT_CAMERA's; policy.train replaces it with the dataset's
    # (its manifest's camera, session 31) and refuses a config that names another. Checkpoints
    # from before this field (session 30) were trained on DEFAULT_CAMERA. policy.export refuses a
    # column head whose value is not the contract camera's.
    camera_hfov_deg: float = DEFAULT_CAMERA.hfov_deg
    # a name of BACKBONE_SPECS: "mobilenet_v3_small" (the paper's); "small_cnn": five stride-2
    # 3x3 conv + BN + ReLU layers (16, 32, 64, 64, 64 channels), the same stride 32 and token grid,
    # 98 k parameters against the MobileNet's 927 k: not the paper's network, a fast stand-in for
    # studies on a CPU (session 8: models/README.md, "Why the student stays far from the
    # expert"). No ImageNet weights. The "_s16" / "_s8" names: finer token grids (BACKBONE_SPECS).
    backbone: str = "mobilenet_v3_small"
    # frame history (not in the paper; policy.history): 1 = one frame repeated to the three
    # input channels (the paper); 3 = the frames now, history_step_s and 2·history_step_s ago
    history_frames: int = 1
    history_step_s: float = 0.0

    def __post_init__(self) -> None:
        from policy.history import check_history

        check_history(self.history_frames, self.history_step_s)
        if self.backbone not in BACKBONES:
            raise ValueError(f"unknown backbone {self.backbone!r}; choose one of {', '.join(BACKBONES)}")
        if self.head not in HEADS:
            raise ValueError(f"head must be one of {', '.join(HEADS)}, got {self.head!r}")
        if self.head == "bins" and not (self.n_bins >= 3 and self.n_bins % 2 == 1 and 0 < self.bin_max_rad < math.pi):
            raise ValueError(f"head='bins' needs an odd n_bins >= 3 (one bin straight on) and 0 < bin_max_rad < pi, "
                             f"got n_bins={self.n_bins}, bin_max_rad={self.bin_max_rad}")
        if self.head == "clearance":
            if self.state_dim < STATE_DIM:
                raise ValueError(f"head='clearance' decides from state features 7-9 (v_set, altitude error, course y): "
                                 f"state_dim must be {STATE_DIM}, got {self.state_dim}")
            self.candidates()  # checks the candidate fields
        if not 0.0 < self.camera_hfov_deg < 180.0:
            raise ValueError(f"camera_hfov_deg must be in (0, 180), got {self.camera_hfov_deg}")
        if self.clearance_head not in ("mlp", "columns"):
            raise ValueError(f"clearance_head must be 'mlp' or 'columns', got {self.clearance_head!r}")
        if self.clearance_head == "columns" and (self.head != "clearance" or self.pooling != "flatten"):
            raise ValueError(f"clearance_head='columns' reads the fused tokens in place: it needs head='clearance' and "
                             f"pooling='flatten', got head={self.head!r}, pooling={self.pooling!r}")
        if self.pooling not in ("flatten", "mean"):
            raise ValueError(f"pooling must be 'flatten' or 'mean', got {self.pooling!r}")
        if self.state_inputs not in STATE_INPUTS:
            raise ValueError(f"unknown state_inputs {self.state_inputs!r}; choose one of {', '.join(STATE_INPUTS)}")
        if self.variant not in VARIANTS:
            raise ValueError(f"unknown variant {self.variant!r}; choose one of {', '.join(VARIANTS)}")
        if self.image_size_px < 32 or self.image_size_px % 32:
            raise ValueError(f"image_size_px must be a multiple of 32 (>= 32), got {self.image_size_px}")

    @property
    def uses_depth(self) -> bool:
        return self.variant != "event_only"

    @property
    def uses_events(self) -> bool:
        return self.variant != "depth_only"

    @property
    def n_tokens(self) -> int:
        return (self.image_size_px // BACKBONE_STRIDE_PX[self.backbone]) ** 2

    @property
    def head_outputs(self) -> int:
        if self.head == "clearance":
            return self.candidates().n_candidates * self.cand_pieces
        return self.n_bins if self.head == "bins" else 2

    def candidates(self):
        from policy.clearance import CandidateGeometry

        return CandidateGeometry(n_per_side=self.cand_per_side, phi_max_rad=self.cand_phi_max_rad, pieces=self.cand_pieces)

    def bin_angles_rad(self) -> Tensor:
        """(n_bins,) headings of the bins, from -bin_max_rad (left of the course axis in NED: -y) up."""
        return torch.linspace(-self.bin_max_rad, self.bin_max_rad, self.n_bins)

    @property
    def backbone_channels(self) -> int:
        return BACKBONES[self.backbone]

    @property
    def fused_dim(self) -> int:
        return self.attn_dim * (self.n_tokens if self.pooling == "flatten" else 1)

    def to_dict(self) -> dict:
        return asdict(self)


class CrossAttention(nn.Module):
    """softmax(Q Kᵀ / sqrt(d)) V with Q from one modality's tokens and K, V from the other's."""

    def __init__(self, in_dim: int, attn_dim: int) -> None:
        super().__init__()
        self.q = nn.Linear(in_dim, attn_dim)
        self.k = nn.Linear(in_dim, attn_dim)
        self.v = nn.Linear(in_dim, attn_dim)
        self.scale = 1.0 / math.sqrt(attn_dim)

    def forward(self, query_tokens: Tensor, context_tokens: Tensor) -> Tensor:
        q = self.q(query_tokens)  # (B, T, d)
        k = self.k(context_tokens)  # (B, T, d)
        v = self.v(context_tokens)  # (B, T, d)
        w = torch.softmax((q @ k.transpose(1, 2)) * self.scale, dim=-1)  # (B, T, T)
        return w @ v  # (B, T, d)


def candidate_column_weights(cfg: StudentConfig) -> Tensor:
    """(C, w) weights that linearly interpolate a token column at each candidate heading's image
    column. The candidates are level headings ψ about the course axis, and the vehicle holds its
    yaw along it, so ψ looks through u = S/2 · (1 + tan ψ / tan(hfov/2)) in continuous pixel
    coordinates of the S-px network input (+ψ = +y = right in the image), hfov being
    ``cfg.camera_hfov_deg`` (the network input is a resize of the native frame, so its field of
    view is the camera's). Token j's receptive field is centred on
    pixel j·s of a stride-s map (every conv of both backbone families pads by (k - 1)/2 times
    its dilation), at u = j·s + 0.5; outside the first and last token centres the nearest is taken."""
    tan_half_h = math.tan(math.radians(cfg.camera_hfov_deg) / 2)
    s, stride = cfg.image_size_px, BACKBONE_STRIDE_PX[cfg.backbone]
    w = s // stride
    u = s / 2 * (1 + torch.tan(cfg.candidates().headings_rad().double()) / tan_half_h)  # (C,) px
    t = ((u - 0.5) / stride).clamp(0, w - 1)  # fractional token index
    return (1 - (t[:, None] - torch.arange(w)).abs()).clamp(min=0).float()  # linear interpolation: a hat per token


class ColumnClearanceHead(nn.Module):
    """head="clearance", clearance_head="columns" (session 29; not in the paper): the clearances
    of candidate c from the fused tokens of the image column its heading looks through.

        fused tokens (B, h, w, d) ─ interpolate at c's column ─► (B, C, h·d) ─┐
        their mean (B, d), the state MLP's output, (cos ψ_c, sin ψ_c) ──────── concat
        one MLP, shared by the C candidates ─► (B, C, J) clearances ─► (B, C·J)

    Why: the head MLP of clearance_head="mlp" learns each candidate's clearances from all tokens
    with its own weights, so each weight sees one candidate's targets. A candidate's path is a
    level ray along its heading, and what blocks it is mostly in that column; sharing one MLP over
    the columns gives each weight the targets of all 16 candidates. (It is not exactly left/right
    symmetric: the backbones' padded stride-2 convs centre token j on pixel j·s, so the token
    grid sits half a stride left of the image's centre.) A fused token of a cross-attention
    variant is the other modality's values mixed by that position's query, so a column reads
    what its queries attended to, not only its own pixels. The tokens' mean keeps what lies
    beside the column (the paths start from the velocity and curve), and the state carries the
    velocity. Input: :meth:`StudentNet.head_output`'s concat,
    the fused tokens flattened in row-major token order followed by the state MLP's output."""

    def __init__(self, cfg: StudentConfig) -> None:
        super().__init__()
        self.side = cfg.image_size_px // BACKBONE_STRIDE_PX[cfg.backbone]
        self.d, self.pieces = cfg.attn_dim, cfg.cand_pieces
        from policy.clearance import heading_xy

        self.register_buffer("col_weights", candidate_column_weights(cfg), persistent=False)  # (C, w)
        self.register_buffer("heading_feat", heading_xy(cfg.candidates().headings_rad()), persistent=False)  # (C, 2)
        n_in = self.side * self.d + self.d + cfg.state_hidden + 2
        self.mlp = nn.Sequential(nn.Linear(n_in, cfg.head_hidden), nn.ReLU(), nn.Linear(cfg.head_hidden, cfg.head_hidden),
                                 nn.ReLU(), nn.Linear(cfg.head_hidden, self.pieces))

    def forward(self, x: Tensor) -> Tensor:
        h = w = self.side
        n_tok = h * w * self.d
        tok = x[:, :n_tok].reshape(-1, h, w, self.d)  # (B, h, w, d)
        state = x[:, n_tok:]  # (B, state_hidden)
        c = self.col_weights.shape[0]
        col = torch.einsum("cw,bhwd->bchd", self.col_weights, tok).flatten(2)  # (B, C, h·d)
        ctx = torch.cat([tok.mean(dim=(1, 2)), state], dim=1)[:, None].expand(-1, c, -1)  # (B, C, d + state_hidden)
        feat = torch.cat([col, ctx, self.heading_feat[None].expand(col.shape[0], -1, -1)], dim=2)
        return self.mlp(feat).flatten(1)  # (B, C·J), candidate-major as StudentNet.clearances reads it


def mirror_inputs(depth: Tensor, bem: Tensor, state: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """The left/right mirror image of a student's inputs (y -> -y): images (..., S, S) flipped
    across their width, state features (B, n) times ``policy.features.MIRROR_SIGNS[:n]``. The
    training's flip augmentation and ``policy.ensemble``'s mirror pass both use it."""
    signs = torch.as_tensor(MIRROR_SIGNS[:state.shape[-1]], dtype=state.dtype, device=state.device)
    return depth.flip(-1), bem.flip(-1), state * signs


def make_backbone(name: str) -> nn.Module:
    """(B,3,H,W) -> (B, BACKBONES[name], H/s, W/s), s = BACKBONE_STRIDE_PX[name]."""
    spec = BACKBONE_SPECS[name]
    if spec.family == "mobilenet_v3_small":
        return mobilenet_v3_small(weights=None, dilated=spec.dilated).features
    layers, c_in = [], 3
    for c_out, stride in zip((16, 32, 64, 64, spec.channels), spec.layer_strides):
        layers += [nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1, bias=False), nn.BatchNorm2d(c_out), nn.ReLU(inplace=True)]
        c_in = c_out
    return nn.Sequential(*layers)


class StudentNet(nn.Module):
    def __init__(self, cfg: StudentConfig = StudentConfig()) -> None:
        super().__init__()
        self.cfg = cfg
        d = cfg.attn_dim
        c = cfg.backbone_channels
        self.depth_backbone = make_backbone(cfg.backbone) if cfg.uses_depth else None
        self.event_backbone = make_backbone(cfg.backbone) if cfg.uses_events else None
        self.depth2event = CrossAttention(c, d) if cfg.variant in ("fusion", "depth2event") else None
        self.event2depth = CrossAttention(c, d) if cfg.variant in ("fusion", "event2depth") else None
        self.single_proj = nn.Linear(c, d) if cfg.variant in ("depth_only", "event_only") else None
        self.depth_pos = self._positional(cfg) if cfg.uses_depth else None
        self.event_pos = self._positional(cfg) if cfg.uses_events else None
        mask = torch.zeros(cfg.state_dim)
        mask[list(i for i in STATE_INPUTS[cfg.state_inputs] if i < cfg.state_dim)] = 1.0
        self.register_buffer("state_mask", mask, persistent=False)
        self.state_mlp = nn.Sequential(nn.Linear(cfg.state_dim, cfg.state_hidden), nn.ReLU(), nn.Linear(cfg.state_hidden, cfg.state_hidden), nn.ReLU())
        if cfg.clearance_head == "columns":
            self.head = ColumnClearanceHead(cfg)
        else:
            self.head = nn.Sequential(nn.Linear(cfg.fused_dim + cfg.state_hidden, cfg.head_hidden), nn.ReLU(),
                                      nn.Linear(cfg.head_hidden, cfg.head_outputs))
        self.register_buffer("bin_angles", cfg.bin_angles_rad(), persistent=False)
        self.cand_geom = cfg.candidates() if cfg.head == "clearance" else None
        if self.cand_geom is not None:
            self.register_buffer("cand_headings", self.cand_geom.headings_rad(), persistent=False)

    @property
    def variant(self) -> str:
        return self.cfg.variant

    @staticmethod
    def _positional(cfg: StudentConfig) -> nn.Parameter | None:
        """(1, T, C) learned positional embedding, ViT-style small init; None without ``positional``."""
        return nn.Parameter(torch.randn(1, cfg.n_tokens, cfg.backbone_channels) * 0.02) if cfg.positional else None

    @staticmethod
    def _tokens(backbone: nn.Module, img: Tensor, pos: Tensor | None) -> Tensor:
        f = backbone(img)  # (B, C, h, w); C = 576 for the MobileNet
        t = f.flatten(2).transpose(1, 2)  # (B, h*w, C), row-major from the top left
        return t if pos is None else t + pos

    def fused_feature(self, depth: Tensor, bem: Tensor) -> Tensor:
        v = self.cfg.variant
        td = self._tokens(self.depth_backbone, depth, self.depth_pos) if self.depth_backbone is not None else None
        te = self._tokens(self.event_backbone, bem, self.event_pos) if self.event_backbone is not None else None
        if v == "depth_only":
            fused = self.single_proj(td)
        elif v == "event_only":
            fused = self.single_proj(te)
        else:
            fused = 0
            if self.depth2event is not None:
                fused = fused + self.depth2event(td, te)  # Q from depth, K/V from events
            if self.event2depth is not None:
                fused = fused + self.event2depth(te, td)  # Q from events, K/V from depth
        if self.cfg.pooling == "mean":
            return fused.mean(dim=1)  # (B, d)
        return fused.flatten(1)  # (B, T·d)

    def forward(self, depth: Tensor, bem: Tensor, state: Tensor) -> Tensor:
        """depth, bem: (B,3,S,S) in [0,1]; state: (B, STATE_DIM) -> unit xy velocity (B, 2)."""
        out = self.head_output(depth, bem, state)
        if self.cfg.head == "bins":
            return self.decode_bins(out)
        if self.cfg.head == "clearance":
            return self.decode_clearance(out, state)
        return F.normalize(out, dim=1, eps=1e-6)

    def clearances(self, out: Tensor) -> Tensor:
        """(B, C·J) head output -> (B, C, J) predicted candidate clearances, m (head="clearance")."""
        return out.reshape(out.shape[0], self.cand_geom.n_candidates, self.cand_geom.pieces)

    def decode_clearance(self, out: Tensor, state: Tensor) -> Tensor:
        """(B, C·J) predicted clearances -> unit xy (B, 2): the labeller's choice rule
        (policy.clearance.decide) on them."""
        from policy.clearance import decide

        return decide(self.clearances(out), state, self.cand_headings, self.cand_geom)

    def decode_bins(self, logits: Tensor) -> Tensor:
        """(B, n_bins) logits -> unit xy (B, 2): the most likely bin's heading, refined by the
        probability-weighted mean heading over it and its two neighbours (one mode, never an
        average of a left and a right dodge)."""
        p = torch.softmax(logits, dim=1)  # (B, K)
        k = torch.arange(self.cfg.n_bins, device=logits.device)
        near = ((k.unsqueeze(0) - logits.argmax(dim=1, keepdim=True)).abs() <= 1).to(p.dtype)  # (B, K)
        w = p * near
        heading = (w * self.bin_angles).sum(dim=1) / w.sum(dim=1)  # (B,)
        return torch.stack([torch.cos(heading), torch.sin(heading)], dim=1)

    def head_output(self, depth: Tensor, bem: Tensor, state: Tensor) -> Tensor:
        """The head's raw output: (B, 2) before normalising, (B, n_bins) logits, or (B, C·J) clearances."""
        s = self.cfg.image_size_px
        for name, t in (() if torch.jit.is_tracing() else (("depth", depth), ("bem", bem))):
            if t.ndim != 4 or tuple(t.shape[1:]) != (3, s, s):
                raise ValueError(f"{name} must have shape (B, 3, {s}, {s}), got {tuple(t.shape)}")
        if not torch.jit.is_tracing() and (state.ndim != 2 or state.shape[1] != self.cfg.state_dim):
            raise ValueError(f"state must have shape (B, {self.cfg.state_dim}), got {tuple(state.shape)}")
        x = torch.cat([self.fused_feature(depth, bem), self.state_mlp(state * self.state_mask)], dim=1)
        return self.head(x)  # (B, head_outputs)


def load_backbone_weights(model: StudentNet, path: str | Path) -> int:
    """Load a torchvision MobileNet-V3-Small state dict (ImageNet) into every backbone.

    Returns the number of tensors loaded per backbone. The classifier weights are ignored."""
    path = Path(path)
    if BACKBONE_SPECS[model.cfg.backbone].family != "mobilenet_v3_small":
        raise ValueError(f"ImageNet weights are for the MobileNet-V3-Small backbone; this model has {model.cfg.backbone!r}")
    if not path.is_file():
        raise FileNotFoundError(f"backbone weights file not found: {path}")
    sd = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(sd, dict):
        raise ValueError(f"{path}: expected a state dict, got {type(sd).__name__}")
    feats = {k[len("features."):]: v for k, v in sd.items() if k.startswith("features.")}
    if not feats:
        raise ValueError(f"{path}: no 'features.*' tensors; is this a MobileNet-V3-Small state dict?")
    for bb in (model.depth_backbone, model.event_backbone):
        if bb is not None:
            try:
                bb.load_state_dict(feats, strict=True)
            except RuntimeError as e:
                raise ValueError(f"{path}: not a MobileNet-V3-Small feature state dict: {e}") from None
    return len(feats)
