#!/usr/bin/env python3
"""PyTorch peer of `cargo bench -p cofl-model --bench tiny_train`: one training step of the
shipped stage-2 tiny model (tools/study/hinted-more.toml, the "hinted" field of
models/cofl-grounded) in f32 on the CPU, written after the Rust layers of cofl-model:

- image encoder (`TinyCnnEncoder`): Conv 4×4/4 3→32, ReLU, Conv 3×3/2 32→64, ReLU,
  Conv 3×3/2 64→128 (no activation) → 8×8 = 64 tokens (no pooling at 128² input) + a learned
  position table → LayerNorm;
- text encoder (`TinyTextEncoder`): token (123-word vocabulary, as `cofl train` sets it from the
  dataset) + position embeddings → LayerNorm → one post-norm encoder layer (4 heads, FFN 512,
  ReLU, key padding mask) → tokens and their masked mean (the pooled embedding);
- fusion stack: Linear+LN of the visual tokens and of [pooled; text tokens], then 2 post-norm
  layers {self-attention, cross-attention to the text (the pooled token always attended), FFN};
- query decoder: Gaussian Fourier features [cos 2πxB, sin 2πxB] (B ~ N(0, 3²), (2, 32), a
  buffer) → Linear+LN → 1 post-norm layer {cross-attention to C, FFN} → Softplus(MLP 128→64→1)
  and MLP 128→64→2 / (‖·‖ + 1e-6), velocity = magnitude · direction;
- goal head: Linear(128, 1) on C → 64 logits;
- loss (`flow_loss_with` + `TinyTrainer::total`): mean(1 − cos) + [mean (‖v̂‖ − ‖v*‖)² +
  0.3 · mean ln²((‖v̂‖ + 0.02)/(‖v*‖ + 0.02))] + 0.2 · soft cross-entropy of the goal logits;
- AdamW (lr 4e-4, β (0.9, 0.999), ε 1e-8, weight decay 1e-5 on every parameter), the gradient
  norm clipped at 1.0; batch 16, 128 queries, 128² images, 32 text tokens.

Initialisation follows the Rust builders (PyTorch's Linear/Conv defaults, Xavier q/k/v with zero
biases, N(0, 0.02²) embeddings and position tables). It times N steps on one fixed synthetic
batch after W warm-up steps at `--threads` intra-op threads and prints the parameter count, then
one JSON line (the last line of stdout) with the median step time and samples/s = 16 / median.
`--check` instead trains 30 steps on the fixed batch and fails unless the loss falls.
`--compare-rust DIR` loads the initial weights and the batch that the Rust bench wrote with
`COFL_TINY_TRAIN_DUMP=DIR` and fails unless the first step's losses and gradient norm are the
Rust step's (relative difference ≤ 1e-4) and the weights after its AdamW update are the Rust
ones (all but at most 0.1 % within 1 % of the learning rate; see `compare_rust`): the two
implementations compute the same step.

    pip install torch   # or: pip install torch --index-url https://download.pytorch.org/whl/cpu
    python3 tools/bench_train_torch.py [--threads 2] [--steps 20] [--warmup 3]
    python3 tools/bench_train_torch.py --check
    COFL_TINY_TRAIN_DUMP=/tmp/tt cargo bench -p cofl-model --bench tiny_train -- --list
    python3 tools/bench_train_torch.py --compare-rust /tmp/tt
"""

import argparse
import json
import math
import os
import re
import statistics
import sys
import time

import torch
from torch import nn
import torch.nn.functional as F

# hinted-more.toml: [model], [encoders], the batch and the optimiser.
D, HEADS, FFN, L_FUSION, L_DEC, NF, SIGMA = 128, 4, 512, 2, 1, 32, 3.0
CNN, GRID, VOCAB, TEXT, TEXT_FFN = (32, 64), 8, 123, 32, 512
HEAD_HIDDEN, LN_EPS, EPS = 64, 1e-5, 1e-6
LAMBDA, LOG_WEIGHT, LOG_OFFSET, GOAL_WEIGHT = 1.0, 0.3, 0.02, 0.2
BATCH, QUERIES, SIZE = 16, 128, 128
LR, BETAS, ADAM_EPS, WEIGHT_DECAY, CLIP = 4e-4, (0.9, 0.999), 1e-8, 1e-5, 1.0
# `TinyTrainer::param_count` of the same configuration (printed by the Rust bench's stderr).
RUST_PARAMS = 1_107_108


def xavier_mha(attn):
    """Like the Rust `Attention`: Xavier-uniform q/k/v weights of (d, d) each, zero biases,
    the output projection a default Linear."""
    d = attn.embed_dim
    with torch.no_grad():
        for i in range(3):
            nn.init.xavier_uniform_(attn.in_proj_weight[i * d:(i + 1) * d])
        attn.in_proj_bias.zero_()
        bound = 1.0 / math.sqrt(d)
        attn.out_proj.bias.uniform_(-bound, bound)


class LinearNorm(nn.Module):
    def __init__(self, i, o):
        super().__init__()
        self.linear = nn.Linear(i, o)
        self.norm = nn.LayerNorm(o, eps=LN_EPS)

    def forward(self, x):
        return self.norm(self.linear(x))


class CnnEncoder(nn.Module):
    def __init__(self):
        super().__init__()
        chans = (3,) + CNN + (D,)
        self.convs = nn.ModuleList(
            nn.Conv2d(chans[i], chans[i + 1], 4, 4, 0) if i == 0
            else nn.Conv2d(chans[i], chans[i + 1], 3, 2, 1)
            for i in range(len(chans) - 1))
        self.pos_embed = nn.Parameter(torch.randn(GRID * GRID, D) * 0.02)
        self.norm = nn.LayerNorm(D, eps=LN_EPS)

    def forward(self, images):
        x = images
        for i, conv in enumerate(self.convs):
            x = conv(x)
            if i + 1 < len(self.convs):
                x = F.relu(x)
        assert x.shape[-2:] == (GRID, GRID), x.shape  # 128² input: no adaptive pooling
        tokens = x.flatten(2).transpose(1, 2)  # (B, 64, D), row-major over the grid
        return self.norm(tokens + self.pos_embed)


class TextEncoder(nn.Module):
    def __init__(self):
        super().__init__()
        self.token_embed = nn.Embedding(VOCAB, D)
        nn.init.normal_(self.token_embed.weight, 0.0, 0.02)
        self.pos_embed = nn.Parameter(torch.randn(TEXT, D) * 0.02)
        self.embed_norm = nn.LayerNorm(D, eps=LN_EPS)
        self.layer = nn.TransformerEncoderLayer(
            D, HEADS, TEXT_FFN, dropout=0.0, activation="relu", batch_first=True,
            norm_first=False, layer_norm_eps=LN_EPS)
        xavier_mha(self.layer.self_attn)

    def forward(self, ids, mask):
        nt = ids.shape[1]
        x = self.embed_norm(self.token_embed(ids) + self.pos_embed[:nt])
        x = self.layer(x, src_key_padding_mask=mask == 0)
        w = mask.unsqueeze(-1)
        pooled = (x * w).sum(1) / w.sum(1).clamp(min=1.0)
        return x, pooled


class QueryLayer(nn.Module):
    """Post-norm cross-attention to C, then FFN (no query self-attention)."""

    def __init__(self):
        super().__init__()
        self.cross_attn = nn.MultiheadAttention(D, HEADS, dropout=0.0, batch_first=True)
        xavier_mha(self.cross_attn)
        self.norm1 = nn.LayerNorm(D, eps=LN_EPS)
        self.fc1 = nn.Linear(D, FFN)
        self.fc2 = nn.Linear(FFN, D)
        self.norm2 = nn.LayerNorm(D, eps=LN_EPS)

    def forward(self, q, c):
        q = self.norm1(q + self.cross_attn(q, c, c, need_weights=False)[0])
        return self.norm2(q + self.fc2(F.relu(self.fc1(q))))


def mlp(i, h, o):
    return nn.Sequential(nn.Linear(i, h), nn.ReLU(), nn.Linear(h, o))


class TinyCofl(nn.Module):
    def __init__(self):
        super().__init__()
        self.image_encoder = CnnEncoder()
        self.text_encoder = TextEncoder()
        self.vision_proj = LinearNorm(D, D)
        self.text_proj = LinearNorm(D, D)
        self.fusion = nn.ModuleList(
            nn.TransformerDecoderLayer(
                D, HEADS, FFN, dropout=0.0, activation="relu", batch_first=True,
                norm_first=False, layer_norm_eps=LN_EPS)
            for _ in range(L_FUSION))
        for layer in self.fusion:
            xavier_mha(layer.self_attn)
            xavier_mha(layer.multihead_attn)
        self.register_buffer("fourier", torch.randn(2, NF) * SIGMA)
        self.query_proj = LinearNorm(2 * NF, D)
        self.decoder = nn.ModuleList(QueryLayer() for _ in range(L_DEC))
        self.magnitude_head = mlp(D, HEAD_HIDDEN, 1)
        self.direction_head = mlp(D, HEAD_HIDDEN, 2)
        self.goal_head = nn.Linear(D, 1)

    def forward(self, images, ids, mask, points):
        zc, pooled = self.text_encoder(ids, mask)
        zv = self.image_encoder(images)
        text = self.text_proj(torch.cat([pooled.unsqueeze(1), zc], 1))
        # The pooled (global) token is always attended; padded text tokens never.
        pad = torch.cat([torch.zeros_like(mask[:, :1]), 1.0 - mask], 1) > 0.5
        h = self.vision_proj(zv)
        for layer in self.fusion:
            h = layer(h, text, memory_key_padding_mask=pad)
        context = h
        proj = (points @ self.fourier) * (2 * math.pi)
        q = self.query_proj(torch.cat([proj.cos(), proj.sin()], -1))
        for layer in self.decoder:
            q = layer(q, context)
        magnitude = F.softplus(self.magnitude_head(q))
        raw = self.direction_head(q)
        direction = raw / (raw.square().sum(-1, keepdim=True).sqrt() + EPS)
        velocity = direction * magnitude
        goal_logits = self.goal_head(context).squeeze(-1)  # (B, 64)
        return velocity, goal_logits


def losses(pred, target, goal_logits, goal_grid):
    """`flow_loss_with` (λ = 1, ε = 1e-6, log-ratio term μ = 0.3, c = 0.02) plus 0.2 × the
    goal head's soft cross-entropy, as `TinyTrainer::total`."""
    dot = (pred * target).sum(-1)
    norm_pred = pred.square().sum(-1).sqrt()
    norm_target = target.square().sum(-1).sqrt()
    direction = (1.0 - dot / (norm_pred * norm_target + EPS)).mean()
    magnitude = (norm_pred - norm_target).square().mean()
    ratio = (norm_pred + LOG_OFFSET).log() - (norm_target + LOG_OFFSET).log()
    magnitude = magnitude + ratio.square().mean() * LOG_WEIGHT
    flow = direction + magnitude * LAMBDA
    goal = -(goal_grid * F.log_softmax(goal_logits, -1)).sum() / goal_logits.shape[0]
    return flow + goal * GOAL_WEIGHT, direction, magnitude, goal


def synthetic_batch(seed=2026):
    """A valid batch of the training loop's shapes: pixels in [-1, 1), instructions of 6 to 13
    tokens padded to 32, queries in [0, 1)², target velocities of speed 0 to 0.5 in any
    direction, each sample's goal spread over 1 to 4 of the 64 token cells (as the Rust bench)."""
    g = torch.Generator().manual_seed(seed)
    images = torch.rand(BATCH, 3, SIZE, SIZE, generator=g) * 2 - 1
    lengths = torch.tensor([6 + i % 8 for i in range(BATCH)])
    real = torch.arange(TEXT).unsqueeze(0) < lengths.unsqueeze(1)
    ids = torch.randint(2, VOCAB, (BATCH, TEXT), generator=g) * real
    mask = real.float()
    points = torch.rand(BATCH, QUERIES, 2, generator=g)
    speed = 0.5 * torch.rand(BATCH, QUERIES, 1, generator=g)
    angle = 2 * math.pi * torch.rand(BATCH, QUERIES, 1, generator=g)
    targets = torch.cat([speed * angle.cos(), speed * angle.sin()], -1)
    goal = torch.zeros(BATCH, GRID * GRID)
    for i in range(BATCH):
        n = 1 + i % 4
        first = int(torch.randint(0, GRID * GRID - n, (1,), generator=g))
        goal[i, first:first + n] = 1.0 / n
    return images, ids, mask, points, targets, goal


def read_safetensors(path):
    """name → tensor of a safetensors file (f32 and u32 entries)."""
    with open(path, "rb") as f:
        n = int.from_bytes(f.read(8), "little")
        header = json.loads(f.read(n))
        data = f.read()
    dtypes = {"F32": torch.float32, "U32": torch.uint32, "I64": torch.int64}
    out = {}
    for name, meta in header.items():
        if name == "__metadata__":
            continue
        lo, hi = meta["data_offsets"]
        t = torch.frombuffer(bytearray(data[lo:hi]), dtype=dtypes[meta["dtype"]])
        out[name] = t.reshape(meta["shape"])
    return out


def torch_name(name):
    """The PyTorch parameter of a Rust variable, and which third of a packed q/k/v projection
    (`nn.MultiheadAttention.in_proj_*`) it is (None: the whole parameter)."""
    rules = [
        (r"^text_encoder\.token_embed$", "text_encoder.token_embed.weight"),
        (r"^text_encoder\.layers\.0\.", "text_encoder.layer."),
        (r"^fusion\.(vision|text)_proj\.", r"\1_proj."),
        (r"^fusion\.layers\.(\d+)\.cross_attn\.", r"fusion.\1.multihead_attn."),
        (r"^fusion\.layers\.(\d+)\.", r"fusion.\1."),
        (r"^decoder\.fourier\.b$", "fourier"),
        (r"^decoder\.query_proj\.", "query_proj."),
        (r"^decoder\.layers\.(\d+)\.ffn\.", r"decoder.\1."),
        (r"^decoder\.layers\.(\d+)\.", r"decoder.\1."),
        (r"^decoder\.(magnitude|direction)_head\.layers\.0\.", r"\1_head.0."),
        (r"^decoder\.(magnitude|direction)_head\.layers\.1\.", r"\1_head.2."),
        (r"\.ffn\.fc(\d)\.", r".linear\1."),
    ]
    for pat, rep in rules:
        name = re.sub(pat, rep, name)
    m = re.match(r"^(.*)\.([qkv])_proj\.(weight|bias)$", name)
    if m:
        return f"{m.group(1)}.in_proj_{m.group(3)}", "qkv".index(m.group(2))
    return name, None


def load_rust_weights(model, path):
    """Copies every variable of the Rust checkpoint into `model`; fails unless each parameter and
    buffer is written exactly once."""
    state = dict(model.named_parameters())
    state.update(model.named_buffers())
    written = {}
    with torch.no_grad():
        for name, t in read_safetensors(path).items():
            target, third = torch_name(name)
            if target not in state:
                sys.exit(f"bench_train_torch: {name} (as {target}) is not in the PyTorch model")
            dst = state[target]
            if third is not None:
                d = dst.shape[0] // 3
                dst = dst[third * d:(third + 1) * d]
            if tuple(dst.shape) != tuple(t.shape):
                sys.exit(f"bench_train_torch: {name} {tuple(t.shape)} vs {target} "
                         f"{tuple(dst.shape)}")
            dst.copy_(t)
            written[target] = written.get(target, 0) + 1
    for target, p in state.items():
        want = 3 if target.split(".")[-1].startswith("in_proj_") else 1
        if written.get(target, 0) != want:
            sys.exit(f"bench_train_torch: {target} written {written.get(target, 0)} times")


def compare_rust(model, opt, directory):
    """One step on the Rust bench's weights and batch against its first step's numbers."""
    load_rust_weights(model, os.path.join(directory, "model.safetensors"))
    b = read_safetensors(os.path.join(directory, "batch.safetensors"))
    batch = (b["pixels"], b["ids"].to(torch.int64), b["mask"], b["queries"], b["targets"],
             b["goal_grid"])
    with open(os.path.join(directory, "first_step.json")) as f:
        want = json.load(f)
    images, ids, mask, points, targets, goal = batch
    opt.zero_grad(set_to_none=True)
    velocity, goal_logits = model(images, ids, mask, points)
    total, direction, magnitude, goal_ce = losses(velocity, targets, goal_logits, goal)
    total.backward()
    norm = float(torch.nn.utils.clip_grad_norm_(model.parameters(), CLIP))
    opt.step()
    got = {"loss_dir": direction.item(), "loss_mag": magnitude.item(),
           "loss_goal": goal_ce.item(), "total": total.item(), "grad_norm": norm}
    worst = 0.0
    for k, v in got.items():
        rel = abs(v - want[k]) / max(abs(want[k]), 1e-12)
        worst = max(worst, rel)
        print(f"{k:10} PyTorch {v:.7f}  Rust {want[k]:.7f}  relative difference {rel:.2e}",
              file=sys.stderr)
    # The weights after the AdamW step: the largest difference against the size of the update.
    after = model.__class__().train()
    load_rust_weights(after, os.path.join(directory, "after_step", "model.safetensors"))
    rust_after = dict(after.named_parameters())
    # A first Adam step moves each weight by about lr · sign(g), so a gradient that is rounding
    # noise in both (a bias under a softmax, a nearly dead unit) may move either way: a few
    # weights in 10⁴ may differ by up to 2 lr, the rest must agree within 1 % of lr.
    with torch.no_grad():
        d = torch.cat([(p - rust_after[n]).abs().flatten() for n, p in model.named_parameters()])
    off = (d > 1e-2 * LR).float().mean().item()
    diff = d.max().item()
    print(f"weights after the AdamW step: largest difference {diff:.2e} (lr {LR:g}); a share "
          f"of {off:.1e} differs by more than 1 % of lr", file=sys.stderr)
    ok = worst <= 1e-4 and off <= 1e-3 and diff <= 2.5 * LR
    print(json.dumps({"compare_rust": "ok" if ok else "failed", "worst_relative": worst,
                      "weights_after_step_max_diff": diff, "weights_off_share": off}))
    sys.exit(0 if ok else 1)


def params(m):
    return sum(p.numel() for p in m.parameters())


def make_step(model, opt, batch):
    images, ids, mask, points, targets, goal = batch
    trainable = [p for p in model.parameters() if p.requires_grad]

    def step():
        opt.zero_grad(set_to_none=True)
        velocity, goal_logits = model(images, ids, mask, points)
        total, _, _, _ = losses(velocity, targets, goal_logits, goal)
        total.backward()
        norm = torch.nn.utils.clip_grad_norm_(trainable, CLIP)
        opt.step()
        # The Rust step returns its losses and gradient norm as host scalars.
        return total.item(), float(norm)

    return step


def make_optimizer(model, impl):
    kw = {}
    if impl == "foreach":
        kw["foreach"] = True
    elif impl == "fused":
        kw["fused"] = True
    return torch.optim.AdamW(model.parameters(), lr=LR, betas=BETAS, eps=ADAM_EPS,
                             weight_decay=WEIGHT_DECAY, **kw)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--steps", type=int, default=20, help="timed steps")
    ap.add_argument("--warmup", type=int, default=3, help="untimed steps first")
    ap.add_argument("--optimizer", choices=["default", "foreach", "fused"], default="default",
                    help="torch.optim.AdamW implementation (default: PyTorch's choice on the "
                         "CPU, the per-tensor loop)")
    ap.add_argument("--check", action="store_true",
                    help="train 30 steps on the fixed batch; fail unless the loss falls")
    ap.add_argument("--compare-rust", metavar="DIR",
                    help="check one step on the weights and batch the Rust bench wrote into DIR "
                         "(COFL_TINY_TRAIN_DUMP=DIR)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(13)
    model = TinyCofl().train()
    n = params(model)
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, cpu capability "
          f"{torch.backends.cpu.get_cpu_capability()}, mkldnn "
          f"{torch.backends.mkldnn.is_available()}, AdamW {args.optimizer}", file=sys.stderr)
    print(f"torch parameters: {n:,} (Rust TinyTrainer::param_count: {RUST_PARAMS:,})",
          file=sys.stderr)
    if n != RUST_PARAMS:
        sys.exit(f"bench_train_torch: {n} parameters, the Rust model has {RUST_PARAMS}")
    opt = make_optimizer(model, args.optimizer)
    if args.compare_rust:
        compare_rust(model, opt, args.compare_rust)
    batch = synthetic_batch()
    step = make_step(model, opt, batch)

    if args.check:
        curve = [step()[0] for _ in range(30)]
        print("loss over 30 steps: " + " ".join(f"{v:.4f}" for v in curve[::5] + [curve[-1]]),
              file=sys.stderr)
        ok = all(math.isfinite(v) for v in curve) and curve[-1] < 0.9 * curve[0]
        print(json.dumps({"check": "ok" if ok else "failed", "first": curve[0],
                          "last": curve[-1], "params": n}))
        sys.exit(0 if ok else 1)

    for _ in range(args.warmup):
        step()
    times = []
    for _ in range(args.steps):
        t0 = time.perf_counter()
        step()
        times.append(time.perf_counter() - t0)
    med = statistics.median(times)
    print(json.dumps({
        "impl": "pytorch", "torch": torch.__version__, "threads": args.threads,
        "optimizer": args.optimizer, "params": n, "batch": BATCH, "steps": args.steps,
        "median_s": med, "min_s": min(times), "max_s": max(times),
        "samples_per_s": BATCH / med,
    }))


if __name__ == "__main__":
    main()
