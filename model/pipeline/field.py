"""Evaluating a grasping-field network: one latent as a field, meshing boxes, part labels.

The GF-VAE decodes GF-frame query points (metres × ``GF_SCALE``, object-centric) with
one decoder latent into a hand SDF, an object SDF (GF units) and part logits. These
helpers wrap that as the numpy fields :func:`model.geometry.meshing.extract_mesh`
consumes, evaluate it in small chunks (1–4k points are fastest for the MLP on CPU) under
optional bfloat16 autocast, and choose the meshing box.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import warnings
import weakref
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import torch
from numpy.typing import NDArray

from model.geometry.frames import GF_SCALE
from model.geometry.meshing import MeshResult, extract_mesh

HAND_REACH_M = 0.20
"""How far (metres) beyond the object's bounding box the hand can lie."""

DEFAULT_CHUNK = 4096

PAD_ROWS = 256
"""Decoder calls are padded to a multiple of this many points (see ``LatentField``):
random row counts ran at 117k queries/s, counts rounded to 512 at 342-373k, fixed 4096
at 415-460k (one latent, 2 threads, ``/tmp``-style micro-benchmark in session 14)."""

MEMO_MAX_POINTS = 65_536
"""Most query points whose decoder outputs a :class:`LatentField` keeps for repeated
:meth:`LatentField.sdf` calls (~0.8 MB). The Reconstructor meshes the hand and the object of
one latent in the same cube, so both meshes' first stages query the same 33³ grid: the
object mesh reads it from the memo instead of decoding it again."""


@dataclass
class FieldOutputs:
    """Decoded field values at a set of points (numpy, float32).

    Attributes
    ----------
    hand_sdf, object_sdf : (Q,) GF units (divide by ``GF_SCALE`` for metres)
    part_logits : (Q, 6)
    """

    hand_sdf: NDArray[np.float32]
    object_sdf: NDArray[np.float32]
    part_logits: NDArray[np.float32]


class _BranchEvaluator:
    """One :class:`model.nets.decoder.SDFDecoder` branch specialised to a fixed latent.

    The latent's share of the first layer and of the skip layer is computed once (fp32);
    per point only the xyz columns of those layers remain, also in fp32, and the wide
    hidden layers run under bfloat16 autocast when asked. Besides saving the latent
    matmuls, this keeps the query coordinates out of bfloat16, whose 8-bit mantissa would
    quantise GF coordinates to ~2⁻⁸ relative (about 0.6 mm at 0.5 GF units) and leave
    steps in the extracted surface. Same outputs as ``branch(points, latent)`` in fp32.

    With ``bf16`` (the fused path) the weights are cast once, each hidden layer runs as
    oneDNN's fused linear + ReLU (:func:`_fused_linear_relu`; autocast re-casts every
    weight on every call, and a separate ReLU pass over bfloat16 activations costs half
    the matmul), and the first layer is one bfloat16 matmul with the coordinates split
    into high and low parts (the fp32 matmul of 111 features was 30 % of the time), and
    every activation stays bfloat16 (no fp32 round trips for the bias and skip adds).
    Measured with ``scripts/bench_decoder.py``: 2.2x autocast's queries per second on
    this CPU (next to a running dataset build); largest hand-SDF difference to fp32
    4.1e-4 GF units (autocast: 3.0-4.0e-4).
    """

    def __init__(self, branch: torch.nn.Module, latent: torch.Tensor, bf16: bool,
                 int8: bool = False) -> None:
        self.branch = branch
        self.bf16 = bf16
        d = latent.shape[-1]
        z = latent.reshape(1, d).float()
        with torch.no_grad():
            w0 = branch.layers[0].weight.float()
            # Per-point input features (scaled xyz, optional Fourier features).
            self.encode = getattr(branch, "encode_points", lambda p: p)
            self.first_xyz = w0[:, d:].T.contiguous()  # (xyz_dim, width)
            self.first_const = z @ w0[:, :d].T + branch.layers[0].bias.float()
            self.skip = int(branch.skip_layer)
            self.weights = [(layer.weight.detach(), layer.bias.detach())
                            for layer in branch.layers]
            if self.skip > 0:
                ws = self.weights[self.skip][0].float()
                hidden = ws.shape[1] - d - self.first_xyz.shape[0]
                self.skip_hidden = ws[:, :hidden]
                self.skip_xyz = ws[:, hidden + d:].T.contiguous()
                self.skip_const = (z @ ws[:, hidden:hidden + d].T
                                   + self.weights[self.skip][1].float())
                self.both_xyz = torch.cat([self.first_xyz, self.skip_xyz], dim=1).contiguous()
            # int8 hidden layers (fp32 path only): prepacked once per weights version.
            self.int8 = (_int8_weights(branch, self.skip)
                         if int8 and not bf16 and int8_available() else None)
            # Skeleton-aware part head (``part_joints``): the latent's joints, once.
            self.joints = (branch.predict_joints(z).float()
                           if getattr(branch, "joint_head", None) is not None else None)
            # bfloat16 copies for the fused path (heads included), made once per latent.
            self.fused = bf16 and _fused_linear_relu_ok()
            if self.fused:
                bf = torch.bfloat16
                # First layer (and the skip layer's xyz share) as one bfloat16 matmul. The
                # raw coordinates and their weights are split into high and low bfloat16
                # parts (x·w ≈ x_hi·w_hi + x_lo·w_hi + x_hi·w_lo), which keeps ~16 bits
                # of the coordinates: no steps in the surface; the Fourier features are
                # bounded and take one bfloat16 each.
                both = self.both_xyz if self.skip > 0 else self.first_xyz
                self.raw_dim = 3 * int(getattr(branch, "point_sets", 1))
                w_raw = both[:self.raw_dim]
                w_hi = w_raw.to(bf)
                w_lo = (w_raw - w_hi.float()).to(bf)
                packed_w = torch.cat([w_hi, w_hi, w_lo, both[self.raw_dim:].to(bf)])
                width = self.first_xyz.shape[1]
                # The first layer and the skip layer as fused oneDNN linear + bias + ReLU
                # calls (the latent's share folded into the bias): on this CPU a separate
                # bfloat16 add or ReLU over a 4096 x 256 chunk costs about half a fused
                # matmul, and there were five of them per chunk.
                self.first_w = packed_w[:, :width].T.contiguous()  # (width, packed)
                self.first_b = self.first_const.reshape(-1).to(bf)
                self.weights_bf16 = [(w.to(bf), b.to(bf)) for w, b in self.weights]
                if self.skip > 0:
                    # Skip layer input: [hidden, packed point features].
                    self.skip_w = torch.cat([self.skip_hidden.to(bf), packed_w[:, width:].T],
                                            dim=1).contiguous()
                    self.skip_b = self.skip_const.reshape(-1).to(bf)
                # Both heads as one (num_sdf + num_parts)-wide product: a second small
                # matmul per chunk cost as much as the first.
                # An MLP part head contributes its first layer here; its ReLU and second
                # layer run on that slice (``part_tail``).
                part = branch.part_head
                self.part_tail: tuple[torch.Tensor, torch.Tensor] | None = None
                if self.joints is not None:  # skeleton-aware head: runs on its own
                    part = None
                elif isinstance(part, torch.nn.Sequential):
                    self.part_tail = (part[2].weight.detach().to(bf), part[2].bias.detach().to(bf))
                    part = part[0]
                heads = [h for h in (branch.sdf_head, part) if h is not None]
                self.num_sdf = int(branch.sdf_head.weight.shape[0])
                self.heads_w = torch.cat([h.weight.detach() for h in heads]).to(bf)
                self.heads_b = torch.cat([h.bias.detach() for h in heads]).to(bf)
                self.has_parts = part is not None

    def __call__(self, points: torch.Tensor, parts: bool = True
                 ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """(Q, 3) GF points -> sdf (Q, num_sdf) GF units, part logits (Q, 6) or None.

        ``parts=False`` may skip the part head where it costs extra (the skeleton-aware
        head); a linear head rides along in the SDF product either way."""
        want_joint_parts = parts and self.joints is not None
        feats = self.encode(points.float())
        width = self.first_xyz.shape[1]
        if self.fused:
            bf = torch.bfloat16
            raw = feats[:, :self.raw_dim]
            hi = raw.to(bf)
            lo = (raw - hi.float()).to(bf)
            packed = torch.cat([hi, lo, hi, feats[:, self.raw_dim:].to(bf)], dim=1)
            x = _fused_linear_relu(packed, self.first_w, self.first_b)  # bf16 from here on
            sdf, logits, hidden = self._fused_hidden(x, packed)
            if want_joint_parts:
                logits = self._joint_parts(hidden, points)
            return sdf, logits
        # Both fp32 matmuls of the point features (first layer and skip layer) in one.
        xyz = feats @ self.both_xyz if self.skip > 0 else feats @ self.first_xyz
        x = torch.relu_(xyz[:, :width] + self.first_const)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=self.bf16):
            for i in range(1, len(self.weights)):
                if i == self.skip:
                    pre = self._hidden(i, x)
                    x = torch.relu_(pre.float() + xyz[:, width:] + self.skip_const)
                else:
                    x = self._hidden(i, x)
            sdf = self.branch.sdf_scale * torch.tanh(self.branch.sdf_head(x).float())
            if self.joints is not None:
                logits = self._joint_parts(x, points) if want_joint_parts else None
            else:
                logits = (None if self.branch.part_head is None
                          else self.branch.part_head(x).float())
        return sdf, logits

    def _hidden(self, i: int, x: torch.Tensor) -> torch.Tensor:
        """Hidden layer ``i`` (>= 1) of the fp32 / autocast path on ``x`` (Q, in): the skip
        layer's hidden-feature share alone (no bias, no ReLU; its latent and point shares
        are added by the caller), any other layer with its bias and ReLU. As int8 matmuls
        where the layers are packed (:func:`_int8_weights`)."""
        if self.int8 is not None:
            q = torch.ops.quantized
            if i == self.skip:
                return q.linear_dynamic(x, self.int8[i], True)
            return q.linear_relu_dynamic(x, self.int8[i], True)
        if i == self.skip:
            return torch.nn.functional.linear(x, self.skip_hidden)
        w, b = self.weights[i]
        return torch.nn.functional.linear(x, w, b).relu_()

    def _joint_parts(self, hidden: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
        """Skeleton-aware part logits (Q, 6) from the last hidden features (Q, width) and
        the raw points (Q, 3 * point_sets)."""
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=self.bf16):
            return self.branch.part_logits(hidden, points[None].float(), self.joints).float()

    def _fused_hidden(self, x: torch.Tensor, packed: torch.Tensor
                      ) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor]:
        """Hidden layers and heads in bfloat16 from the first layer's output ``x`` (bf16)
        and the packed point features ``packed`` (bf16, for the skip layer); returns the
        SDFs, the part logits of a linear or MLP head, and the last hidden features.

        All activations are bfloat16: the values the hidden matmuls read are rounded to
        bf16 under autocast too, so fp32 adds in between only cost conversions.
        """
        for i in range(1, len(self.weights_bf16)):
            w, b = self.weights_bf16[i]
            if i == self.skip:
                x = _fused_linear_relu(torch.cat([x, packed], dim=1), self.skip_w, self.skip_b)
            else:
                x = _fused_linear_relu(x, w, b)
        out = torch.nn.functional.linear(x, self.heads_w, self.heads_b).float()
        sdf = self.branch.sdf_scale * torch.tanh(out[:, :self.num_sdf])
        if not self.has_parts:
            return sdf, None, x
        parts = out[:, self.num_sdf:]
        if self.part_tail is not None:
            h = parts.to(torch.bfloat16).relu_()
            parts = torch.nn.functional.linear(h, *self.part_tail).float()
        return sdf, parts, x


_INT8_CACHE: weakref.WeakKeyDictionary[torch.nn.Module, tuple[tuple[int, ...], dict[int, Any]]] = (
    weakref.WeakKeyDictionary())
"""Packed int8 hidden layers per decoder branch: (its parameters' versions, packed)."""


def _int8_weights(branch: torch.nn.Module, skip: int) -> dict[int, Any]:
    """The hidden layers of ``branch`` (all but the first) as fbgemm int8 linear layers:
    {layer index: packed weights}.

    Weights are quantised per output channel (symmetric, int8); activations are quantised
    per call by the dynamic int8 linear (uint8, the chunk's range) and the products come
    back in fp32, which the caller adds and clamps as in the fp32 path. The skip layer packs
    only its hidden-feature columns (its latent and point shares stay fp32, computed
    outside). Packed once per branch and weights version (the parameters' in-place update
    counters), so a network being trained is re-packed after each step it is evaluated at.
    Packing the bundled decoder takes ~16 ms.
    """
    versions = tuple(int(p._version) for p in branch.parameters())
    hit = _INT8_CACHE.get(branch)
    if hit is not None and hit[0] == versions:
        return hit[1]
    in_dim = int(branch.layers[0].weight.shape[1])
    packed: dict[int, Any] = {}
    with torch.no_grad(), warnings.catch_warnings():
        # The quantised-tensor API warns that it is deprecated (torch 2.13 still ships it;
        # int8_available() falls back to fp32 where it is gone).
        warnings.simplefilter("ignore", UserWarning)
        for i, layer in enumerate(branch.layers):
            if i == 0:
                continue
            w = layer.weight.detach().float()
            bias = None if i == skip else layer.bias.detach().float()
            if i == skip:
                w = w[:, :w.shape[1] - in_dim]
            packed[i] = _pack_int8(w, bias)
    _INT8_CACHE[branch] = (versions, packed)
    return packed


def _pack_int8(weight: torch.Tensor, bias: torch.Tensor | None) -> Any:
    """fbgemm's packed form of a linear layer's fp32 weight (out, in), quantised per
    output channel to int8 (symmetric), with its fp32 bias (out,) or None."""
    w = weight.float().contiguous()
    scale = (w.abs().amax(dim=1) / 127.0).clamp_min(1e-12).double()
    qw = torch.quantize_per_channel(w, scale, torch.zeros(len(w), dtype=torch.long), 0,
                                    torch.qint8)
    return torch.ops.quantized.linear_prepack(qw, bias)


@functools.cache
def int8_available() -> bool:
    """Whether this torch build runs the dynamic int8 linear on this CPU (checked once
    against fp32 ``linear`` + ``relu``); the evaluator stays fp32 without it."""
    if torch.backends.quantized.engine not in ("x86", "fbgemm"):
        return False
    try:
        g = torch.Generator().manual_seed(0)
        w, b, x = (torch.randn(*shape, generator=g) for shape in ((32, 64), (32,), (16, 64)))
        x = x.abs()
        ref = torch.nn.functional.linear(x, w, b).relu()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            out = torch.ops.quantized.linear_relu_dynamic(x, _pack_int8(w, b), True)
        return bool(torch.allclose(out, ref, atol=0.05 * float(ref.abs().max()), rtol=0.0))
    except (AttributeError, RuntimeError, NotImplementedError):
        return False


def _fused_linear_relu(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor
                       ) -> torch.Tensor:
    """``relu(x @ weight.T + bias)`` as one oneDNN call (bfloat16 CPU tensors)."""
    return torch.ops.mkldnn._linear_pointwise(x, weight, bias, "relu", [], "")


@functools.cache
def _fused_linear_relu_ok() -> bool:
    """Whether this torch build has oneDNN's fused linear (checked once against
    ``linear`` + ``relu``); the evaluator falls back to autocast without it."""
    try:
        g = torch.Generator().manual_seed(0)
        x, w, b = (torch.randn(*shape, generator=g).to(torch.bfloat16)
                   for shape in ((8, 16), (4, 16), (4,)))
        ref = torch.nn.functional.linear(x, w, b).relu()
        return bool(torch.allclose(_fused_linear_relu(x, w, b).float(), ref.float(),
                                   atol=1e-2, rtol=1e-2))
    except (AttributeError, RuntimeError, NotImplementedError):
        return False


def latent_hand_frame(net: torch.nn.Module, latent: torch.Tensor
                      ) -> tuple[torch.Tensor, torch.Tensor] | None:
    """The wrist frame a hand-frame field's latent carries: rotation (3, 3) and wrist (3,)
    GF units, float32, no grad; None for fields without a frame."""
    decoder = getattr(net, "decoder", None)
    if decoder is None or getattr(decoder, "frame_head", None) is None:
        return None
    with torch.no_grad():
        rot, wrist = decoder.hand_frame(latent.reshape(1, -1).float())
    return rot[0].float(), wrist[0].float()


def latent_hand_joints(net: torch.nn.Module, latent: torch.Tensor) -> torch.Tensor | None:
    """The 21 hand keypoints a hand-frame field's joint head regresses from a latent (D,):
    (21, 3) GF units in the GF (object-centric) frame, OpenPose order (the dataset's
    ``hand_joints`` order), float32, no grad; None for fields without a frame or a joint
    head (``model.decoder.part_joints``).

    The head predicts the keypoints in the latent's wrist frame; they are moved out of it
    with that frame (``x_gf = R x_local + p``, :func:`latent_hand_frame`)."""
    frame = latent_hand_frame(net, latent)
    if frame is None:
        return None
    with torch.no_grad():
        local = net.decoder.predict_hand_joints(latent.reshape(1, -1).float())
    if local is None:
        return None
    rot, wrist = frame
    return local[0].float() @ rot.T + wrist


def _fast_decoder(net: torch.nn.Module, latent: torch.Tensor, bf16: bool, int8: bool = False
                  ) -> Callable[..., dict[str, torch.Tensor]] | None:
    """A per-latent evaluator for the project's decoders, or None for other networks."""
    decoder = getattr(net, "decoder", None)
    if decoder is None or getattr(decoder, "training", False):
        return None
    frame = latent_hand_frame(net, latent)

    def with_local(points: torch.Tensor) -> torch.Tensor:
        """[x_gf, x_local] for hand-frame decoders (see HandFrameHead), else x_gf."""
        if frame is None:
            return points
        return torch.cat([points, (points - frame[1]) @ frame[0]], dim=1)

    if hasattr(decoder, "branch") and hasattr(decoder.branch, "layers"):
        branch = _BranchEvaluator(decoder.branch, latent, bf16, int8)

        def one(points: torch.Tensor, want_parts: bool = True) -> dict[str, torch.Tensor]:
            sdf, parts = branch(with_local(points), want_parts)
            out = {"hand_sdf": sdf[:, 0], "object_sdf": sdf[:, 1]}
            if parts is not None:
                out["part_logits"] = parts
            return out

        return one
    if hasattr(decoder, "hand") and hasattr(decoder, "object"):
        hand = _BranchEvaluator(decoder.hand, latent, bf16, int8)
        obj = _BranchEvaluator(decoder.object, latent, bf16, int8)

        def two(points: torch.Tensor, want_parts: bool = True) -> dict[str, torch.Tensor]:
            hand_sdf, parts = hand(with_local(points), want_parts)
            out = {"hand_sdf": hand_sdf[:, 0], "object_sdf": obj(points)[0][:, 0]}
            if parts is not None:
                out["part_logits"] = parts
            return out

        return two
    return None


@contextlib.contextmanager
def flushed_subnormals() -> Iterator[None]:
    """Flush subnormal floats to zero for the block (this thread's FTZ/DAZ flags), then
    restore the previous setting.

    Subnormal activations send this CPU's fp32 matmuls down a slow path: gf-grasp-v1
    v1.5's fp32 decoder took 1.43 s for 65k queries, 0.60 s flushed (v1.2: 0.55 s either
    way); only values below 1.2e-38 change.
    """
    was_on = bool((torch.tensor([1e-40]) * 1.0).item() == 0.0)
    torch.set_flush_denormal(True)
    try:
        yield
    finally:
        torch.set_flush_denormal(was_on)


class LatentField:
    """The grasping field of one decoder latent, evaluated in chunks.

    Parameters
    ----------
    net : GraspingFieldVAE
        Anything with ``decode(query_points (1, Q, 3), latent (1, D)) -> dict``.
    latent : (D,) or (1, D) tensor
    chunk_size : int
        Points per decoder call.
    bf16 : bool
        CPU bfloat16 autocast of the hidden layers (2.5–4× faster on this CPU; see
        ``docs/PIPELINE.md`` for the measured surface tolerance).
    fast : bool
        Use the per-latent evaluator (:class:`_BranchEvaluator`) for the project's
        decoders: latent matmuls done once, query coordinates kept in fp32.
    int8 : bool
        With ``fast`` and without ``bf16``: the hidden layers after the first as dynamic
        int8 matmuls (:func:`_int8_weights`; fp32 where :func:`int8_available` says this
        torch cannot). On a 2-core AVX2 CPU without native bfloat16 ~1.3x fp32's queries
        per second; hand SDF within ~2e-3 GF units (0.6 mm) of fp32 (docs/PIPELINE.md,
        "int8 decoder"). Each layer quantises its input by the whole chunk's range, so a
        point's value depends slightly on the points decoded with it.
    """

    def __init__(self, net: torch.nn.Module, latent: torch.Tensor,
                 chunk_size: int = DEFAULT_CHUNK, bf16: bool = True, fast: bool = True,
                 int8: bool = False) -> None:
        self.net = net
        self.latent = latent.reshape(1, -1).float()
        self.chunk_size = int(chunk_size)
        self.bf16 = bool(bf16)
        self.num_queries = 0
        self.memo_hits = 0  # points answered from the memo (not counted in num_queries)
        self._memo: dict[bytes, dict[str, torch.Tensor]] = {}
        self._memo_points = 0
        with torch.no_grad():
            self._fast = _fast_decoder(net, self.latent, self.bf16, int8) if fast else None
            self._hand_box = _local_hand_box(net, self.latent)

    def _decode(self, points: torch.Tensor, parts: bool = True) -> dict[str, torch.Tensor]:
        n = int(points.shape[0])
        self.num_queries += n
        # Pad to a multiple of PAD_ROWS (repeating the last point): oneDNN builds a new
        # matmul primitive per distinct row count (~13 ms for the decoder's layers on
        # this CPU), and meshing's calls have arbitrary counts; PAD_ROWS-multiples up to
        # the chunk size are a handful of shapes, cached after the first grasp.
        padded = -(-n // PAD_ROWS) * PAD_ROWS
        if padded != n and n:
            points = torch.cat([points, points[-1:].expand(padded - n, -1)])
        out = self._decode_rows(points, parts)
        return {k: v[:n] for k, v in out.items()} if padded != n else out

    def _decode_rows(self, points: torch.Tensor, parts: bool) -> dict[str, torch.Tensor]:
        with torch.no_grad(), flushed_subnormals():
            if self._fast is not None:
                out = {k: v.float() for k, v in self._fast(points.float(), parts).items()}
            else:
                with torch.autocast("cpu", dtype=torch.bfloat16, enabled=self.bf16):
                    dec = self.net.decode(points[None], self.latent.to(points.device))
                out = {k: v[0].float() for k, v in dec.items()}
            if self._hand_box is not None:
                # Hand-frame fields: the hand lies inside HAND_BOX_LOCAL_M of its frame by
                # construction (every training hand does); outside it the field was never
                # supervised, so it is read as "outside the hand" (+delta).
                rot, wrist, lo, hi = self._hand_box
                local = (points.float() - wrist) @ rot
                outside = ((local < lo) | (local > hi)).any(dim=1)
                out["hand_sdf"] = torch.where(outside, out["hand_sdf"].clamp_min(HAND_BOX_SDF),
                                              out["hand_sdf"])
        return out

    def evaluate(self, points_gf: NDArray[np.floating]) -> FieldOutputs:
        """All outputs at ``points_gf`` (Q, 3), GF frame."""
        pts = torch.as_tensor(np.asarray(points_gf, dtype=np.float32))
        hand, obj, logits = [], [], []
        for start in range(0, len(pts), self.chunk_size):
            out = self._decode(pts[start:start + self.chunk_size])
            hand.append(out["hand_sdf"])
            obj.append(out["object_sdf"])
            logits.append(out["part_logits"])
        if not hand:
            return FieldOutputs(np.zeros(0, np.float32), np.zeros(0, np.float32),
                                np.zeros((0, 6), np.float32))
        return FieldOutputs(torch.cat(hand).numpy(), torch.cat(obj).numpy(),
                            torch.cat(logits).numpy())

    def sdf(self, which: Literal["hand_sdf", "object_sdf"] = "hand_sdf"):
        """A numpy field ``(n, 3) GF -> (n,) GF units`` for :func:`extract_mesh`."""

        def field(points: NDArray[np.float32]) -> NDArray[np.float32]:
            pts = np.ascontiguousarray(points, dtype=np.float32)
            # a copy: the memo's tensors must not change if a caller edits the answer
            return self._memo_decode(pts)[which].reshape(-1).numpy().copy()

        return field

    def _memo_decode(self, points: NDArray[np.float32]) -> dict[str, torch.Tensor]:
        """Both SDFs at ``points`` (n, 3), from the memo when the same points were decoded
        before (byte-identical arrays; see :data:`MEMO_MAX_POINTS`)."""
        key = hashlib.blake2b(points.tobytes(), digest_size=16).digest() + \
            len(points).to_bytes(8, "little")
        hit = self._memo.get(key)
        if hit is not None:
            self.memo_hits += len(points)
            return hit
        out = self._decode(torch.from_numpy(points), parts=False)
        if self._memo_points + len(points) <= MEMO_MAX_POINTS:
            self._memo[key] = {k: out[k] for k in ("hand_sdf", "object_sdf")}
            self._memo_points += len(points)
        return out

    def object_sdf_torch(self, points_gf: torch.Tensor) -> torch.Tensor:
        """Differentiable object SDF (GF units) at (B, N, 3) GF points, float32, no autocast."""
        b = points_gf.shape[0]
        out = self.net.decode(points_gf, self.latent.expand(b, -1))
        return out["object_sdf"]


def meshing_bounds(object_points_gf: NDArray[np.floating],
                   reach_m: float = HAND_REACH_M) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The first-stage meshing box: the object's box grown by the hand's reach, in [-1, 1]³.

    Parameters
    ----------
    object_points_gf : (N, 3) GF frame
    reach_m : metres added on every side

    Returns
    -------
    lo, hi : (3,) GF frame
    """
    pts = np.asarray(object_points_gf, dtype=np.float64)
    pad = reach_m * GF_SCALE
    lo = np.maximum(pts.min(axis=0) - pad, -1.0)
    hi = np.minimum(pts.max(axis=0) + pad, 1.0)
    return lo, hi


HAND_BOX_LOCAL_M = ((-0.045, -0.15, -0.105), (0.20, 0.04, 0.10))
"""Box around the hand in its own wrist frame (metres): the extent of every hand of the
training data (x -0.021..0.173, y -0.124..0.012, z -0.080..0.077) plus 2.5 cm."""


HAND_BOX_SDF = 0.01 * GF_SCALE
"""Hand SDF (GF units) given to points outside a hand-frame field's hand box (the 1 cm
loss clamp δ: what the network is trained to answer far from the hand)."""


def _local_hand_box(net: torch.nn.Module, latent: torch.Tensor
                    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor] | None:
    """(R, wrist, lo, hi) of a hand-frame field's hand box in GF units, or None."""
    frame = latent_hand_frame(net, latent)
    if frame is None:
        return None
    lo, hi = (torch.tensor(b, dtype=torch.float32) * GF_SCALE for b in HAND_BOX_LOCAL_M)
    return frame[0], frame[1], lo, hi


def hand_frame_bounds(net: torch.nn.Module, latent: torch.Tensor,
                      outer: tuple[NDArray[np.float64], NDArray[np.float64]]
                      ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Meshing box of a hand-frame field's hand: :data:`HAND_BOX_LOCAL_M` placed by the
    frame in ``latent``, as an axis-aligned GF box clipped to ``outer``.

    Returns ``outer`` unchanged for fields without a hand frame (or when the placed box
    misses ``outer``).
    """
    frame = latent_hand_frame(net, latent)
    if frame is None:
        return outer
    rot, wrist = frame
    lo_l, hi_l = (np.asarray(b, dtype=np.float64) for b in HAND_BOX_LOCAL_M)
    corners = np.array([[x, y, z] for x in (lo_l[0], hi_l[0]) for y in (lo_l[1], hi_l[1])
                        for z in (lo_l[2], hi_l[2])]) * GF_SCALE
    placed = corners @ rot.double().numpy().T + wrist.double().numpy()
    lo = np.maximum(placed.min(axis=0), outer[0])
    hi = np.minimum(placed.max(axis=0), outer[1])
    if np.any(hi <= lo):
        return outer
    return lo, hi


def extract_hand_mesh(field: LatentField, bounds: tuple[NDArray[np.float64], NDArray[np.float64]],
                      mode: Literal["adaptive", "dense"] = "adaptive", resolution: int = 128,
                      initial_resolution: int = 32, lipschitz: float = 1.0,
                      first_stage_resolution: int | None = None,
                      first_stage_initial_resolution: int | None = None,
                      level: float = 0.0) -> MeshResult:
    """The hand surface of one latent (GF frame): the ``level`` set (GF units) of its hand
    SDF; see :func:`extract_mesh`."""
    return extract_mesh(field.sdf("hand_sdf"), bounds, mode=mode, resolution=resolution,
                        level=level,
                        initial_resolution=initial_resolution, chunk_size=field.chunk_size,
                        lipschitz=lipschitz, first_stage_resolution=first_stage_resolution,
                        first_stage_initial_resolution=first_stage_initial_resolution)


def vertex_parts(field: LatentField, vertices_gf: NDArray[np.floating],
                 max_queries: int | None = None) -> NDArray[np.int64]:
    """Part label (0 palm .. 5 little) of each mesh vertex from the part head, (V,) int64.

    ``max_queries``: query the part head at an evenly strided subset of at most this many
    vertices and give every other vertex the label of its nearest queried one (a 128³ hand
    mesh has 35–45k vertices, ~1.5 mm apart; a 8k subset is ~3 mm apart, well inside a
    part). ``None`` queries every vertex.
    """
    v = np.asarray(vertices_gf, np.float32)
    if len(v) == 0:
        return np.zeros(0, np.int64)
    if max_queries is None or len(v) <= max_queries:
        return field.evaluate(v).part_logits.argmax(axis=1).astype(np.int64)
    from scipy.spatial import cKDTree

    stride = -(-len(v) // int(max_queries))
    subset = v[::stride]
    labels = field.evaluate(subset).part_logits.argmax(axis=1).astype(np.int64)
    _, nearest = cKDTree(subset).query(v, workers=max(1, torch.get_num_threads()))
    return labels[nearest]
