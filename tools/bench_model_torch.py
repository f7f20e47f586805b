#!/usr/bin/env python3
"""PyTorch peer of `cargo bench -p cofl-model --bench model`: the same paper-configuration CoFL
network (d = 768, 12 heads, FFN 3072, ReLU, post-norm, no dropout) in f32 on the CPU, B = 1.

- fusion: Linear+LN projections of Z_v (1, 196, 768) and [pooled; Z_c] (1, 65, 768), then 4 ×
  nn.TransformerDecoderLayer (self-attn, cross-attn to the text, FFN; norm_first=False);
- head: Gaussian Fourier features (B ~ N(0, 10²), (2, 384)) → Linear+LN → 2 × {cross-attn to
  C (1, 196, 768), FFN} (post-norm, no self-attn) → Softplus(MLP_mag), MLP_dir/(‖·‖+ε), on a
  100×100 grid (Q = 10 000).

Prints both parameter counts (Rust: head 15,359,619, fusion 38,991,360) and the median wall
time over repeated runs after warm-up.

    pip install torch --index-url https://download.pytorch.org/whl/cpu   # or: pip install torch
    python3 tools/bench_model_torch.py [--threads 2] [--runs 10]
"""

import argparse
import math
import statistics
import time

import torch
from torch import nn
import torch.nn.functional as F

D, HEADS, FFN, L_FUSION, L_DEC, NF = 768, 12, 3072, 4, 2, 384
NV, NT, GRID = 196, 64, 100


class LinearNorm(nn.Module):
    def __init__(self, i, o):
        super().__init__()
        self.linear = nn.Linear(i, o)
        self.norm = nn.LayerNorm(o, eps=1e-5)

    def forward(self, x):
        return self.norm(self.linear(x))


class Fusion(nn.Module):
    def __init__(self):
        super().__init__()
        self.vision_proj = LinearNorm(D, D)
        self.text_proj = LinearNorm(D, D)
        self.layers = nn.ModuleList(
            nn.TransformerDecoderLayer(
                D, HEADS, FFN, dropout=0.0, activation="relu", batch_first=True, norm_first=False
            )
            for _ in range(L_FUSION)
        )

    def forward(self, vision, text, pooled):
        zc = self.text_proj(torch.cat([pooled.unsqueeze(1), text], 1))
        h = self.vision_proj(vision)
        for layer in self.layers:
            h = layer(h, zc)
        return h


class QueryLayer(nn.Module):
    """Post-norm cross-attention + FFN, no self-attention."""

    def __init__(self):
        super().__init__()
        self.cross_attn = nn.MultiheadAttention(D, HEADS, dropout=0.0, batch_first=True)
        self.norm1 = nn.LayerNorm(D, eps=1e-5)
        self.linear1 = nn.Linear(D, FFN)
        self.linear2 = nn.Linear(FFN, D)
        self.norm2 = nn.LayerNorm(D, eps=1e-5)

    def forward(self, q, c):
        q = self.norm1(q + self.cross_attn(q, c, c, need_weights=False)[0])
        return self.norm2(q + self.linear2(F.relu(self.linear1(q))))


def mlp(i, h, o):
    return nn.Sequential(nn.Linear(i, h), nn.ReLU(), nn.Linear(h, o))


class Head(nn.Module):
    def __init__(self):
        super().__init__()
        self.register_buffer("fourier", torch.randn(2, NF) * 10.0)
        self.query_proj = LinearNorm(2 * NF, D)
        self.layers = nn.ModuleList(QueryLayer() for _ in range(L_DEC))
        self.magnitude_head = mlp(D, D // 2, 1)
        self.direction_head = mlp(D, D // 2, 2)

    def forward(self, points, context):
        proj = (points @ self.fourier) * (2 * math.pi)
        h = self.query_proj(torch.cat([proj.cos(), proj.sin()], -1))
        for layer in self.layers:
            h = layer(h, context)
        magnitude = F.softplus(self.magnitude_head(h))
        raw = self.direction_head(h)
        direction = raw / (raw.norm(dim=-1, keepdim=True) + 1e-6)
        return direction * magnitude


def params(m):
    return sum(p.numel() for p in m.parameters())


def median_time(f, warmup, runs):
    for _ in range(warmup):
        f()
    ts = []
    for _ in range(runs):
        t0 = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts), min(ts), max(ts)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--warmup", type=int, default=3)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, "
          f"mkldnn {torch.backends.mkldnn.is_available()}, cpu capability "
          f"{torch.backends.cpu.get_cpu_capability()}")

    fusion, head = Fusion().eval(), Head().eval()
    print(f"fusion stack: {params(fusion):>12,} parameters (Rust: 38,991,360)")
    print(f"head:         {params(head):>12,} parameters (Rust: 15,359,619)")

    vision = torch.rand(1, NV, D) * 2 - 1
    text = torch.rand(1, NT, D) * 2 - 1
    pooled = torch.rand(1, D) * 2 - 1
    ax = (torch.arange(GRID, dtype=torch.float32) + 0.5) / GRID
    yy, xx = torch.meshgrid(ax, ax, indexing="ij")
    points = torch.stack([xx.reshape(-1), yy.reshape(-1)], -1).unsqueeze(0)  # (1, Q, 2)

    # The head's largest matrix product alone: the FFN's first layer on a 100×100 grid.
    mm_x = torch.rand(GRID * GRID, D) * 2 - 1
    mm_w = torch.rand(FFN, D) * 2 - 1

    with torch.inference_mode():
        context = fusion(vision, text, pooled)
        assert context.shape == (1, NV, D)
        assert head(points, context).shape == (1, GRID * GRID, 2)
        for name, f, warm in [
            ("fusion/nv196_nt64", lambda: fusion(vision, text, pooled), args.warmup + 2),
            (f"head/q{GRID * GRID}", lambda: head(points, context), args.warmup),
            (f"matmul/{GRID * GRID}x{D}x{FFN}", lambda: F.linear(mm_x, mm_w), args.warmup),
        ]:
            med, lo, hi = median_time(f, warm, args.runs)
            print(f"{name:24} median {med * 1e3:9.2f} ms  (min {lo * 1e3:.2f}, max {hi * 1e3:.2f}, "
                  f"{args.runs} runs)")


if __name__ == "__main__":
    main()
