#!/usr/bin/env python3
"""Fine-tunes the understanding stage's sentence encoder (all-MiniLM-L6-v2)
with LoRA on the project's instruction corpus and writes the adapter as a
llama.cpp LoRA GGUF, plus the out-of-fold style probabilities the combiner
learns from.

Why: a linear head on the frozen encoder reads a request by its topic ("corner
hard" sits next to "don't corner so hard"); letting the encoder itself learn
the three styles (cross-entropy through a temporary linear head, LoRA on every
projection of its six layers) took the encoder-alone 5-fold style hit from
76.7 % to ~91 % in the measurement that chose this route (README, "Learned
reader"). The adapter is ~1 MB, so it ships in `assets/policy/`; llama.cpp
adds it to the shipped GGUF at load time, and `drivetune train understanding`
then trains the shipped head on the adapted encoder, in Rust, as before.

Why out-of-fold probabilities: the combiner must learn how far to trust the
encoder on phrasing it has not seen. An encoder fine-tuned on every line
answers its own corpus from memory, so each fold is fine-tuned again without
its lines and answers them; those answers are written beside the adapter and
the combiner trains on them.

The base weights are read from the GGUF llama.cpp loads (F16 -> f32), so the
adapter is trained on exactly what it is added to; the forward pass is BERT
written out here (post-LayerNorm, GELU, mean pooling), so only torch
(Debian's python3-torch) and gguf (PyPI) are needed.

    drivetune train understanding --export-tokens target/understanding/tokens.jsonl
    PYTHONPATH=target/pylib /usr/bin/python3 scripts/train_encoder.py \\
        target/understanding/tokens.jsonl
    drivetune train understanding

`--dropout P` adds BERT's own regulariser while fine-tuning (MiniLM was
pretrained with 0.1); at 0, the default, the run is bit-identical to one
without the option (session 42: 80 lines, one epoch, 72 of 72 tensors).

Fixed seed and example order. The defaults are the shipped adapter's settings;
its GGUF metadata records them with the base model's and the tokens' sha256,
the time and the peak memory.
"""

import argparse
import hashlib
import json
import math
import os
import resource
import sys
import time

import openblas_kernel  # noqa: F401  (before numpy and torch: kernel, thread waits)

import numpy as np
import torch

import gguf

from fetch_models import sha256  # scripts/ is on the path of a script run from it
from lora_gguf import pairs_of, write_lora

# The projections LoRA adapts in every layer: llama.cpp applies an adapter to
# these six matrix products of its BERT graph (build_lora_mm).
TARGETS = ["attn_q", "attn_k", "attn_v", "attn_output", "ffn_up", "ffn_down"]


def load_base(path):
    r = gguf.GGUFReader(path)
    w = {}
    for t in r.tensors:
        shape = [int(n) for n in reversed(t.shape)]
        w[t.name] = torch.from_numpy(np.array(t.data, dtype=np.float32).reshape(shape))
    f = r.fields
    layers = int(f["bert.block_count"].parts[-1][0])
    heads = int(f["bert.attention.head_count"].parts[-1][0])
    eps = float(f["bert.attention.layer_norm_epsilon"].parts[-1][0])
    return w, layers, heads, eps


class LoraBert(torch.nn.Module):
    def __init__(self, w, layers, heads, eps, rank, alpha, seed, dropout=0.0):
        super().__init__()
        self.w, self.layers, self.heads, self.eps = w, layers, heads, eps
        # BERT's own regulariser, off at 0: where BERT's training drops
        # (attention weights, each sublayer's output before the residual),
        # only while training; llama.cpp runs the adapter without it.
        self.dropout = dropout
        self.scale = alpha / rank
        g = torch.Generator().manual_seed(seed)
        self.a = torch.nn.ParameterDict()
        self.b = torch.nn.ParameterDict()
        for layer in range(layers):
            for t in TARGETS:
                out_dim, in_dim = w[f"blk.{layer}.{t}.weight"].shape
                key = f"{layer}_{t}"
                self.a[key] = torch.nn.Parameter(torch.randn(rank, in_dim, generator=g) / math.sqrt(in_dim))
                self.b[key] = torch.nn.Parameter(torch.zeros(out_dim, rank))

    def norm(self, x, name):
        return torch.nn.functional.layer_norm(
            x, x.shape[-1:], self.w[name + ".weight"], self.w[name + ".bias"], self.eps
        )

    def proj(self, x, layer, t):
        name = f"blk.{layer}.{t}"
        y = x @ self.w[name + ".weight"].T + self.w[name + ".bias"]
        key = f"{layer}_{t}"
        return y + self.scale * ((x @ self.a[key].T) @ self.b[key].T)

    def drop(self, x):
        return torch.nn.functional.dropout(x, self.dropout, self.training) if self.dropout else x

    def forward(self, ids, mask):
        """Mean-pooled, L2-normalised embeddings of a padded batch."""
        n, t = ids.shape
        d = self.w["token_embd.weight"].shape[1]
        x = self.w["token_embd.weight"][ids] + self.w["position_embd.weight"][:t][None] + self.w["token_types.weight"][0]
        x = self.norm(x, "token_embd_norm")
        hd = d // self.heads
        bias = (1.0 - mask[:, None, None, :]) * -1e9
        for layer in range(self.layers):
            def split(z):
                return z.view(n, t, self.heads, hd).transpose(1, 2)

            q = split(self.proj(x, layer, "attn_q"))
            k = split(self.proj(x, layer, "attn_k"))
            v = split(self.proj(x, layer, "attn_v"))
            att = self.drop(torch.softmax(q @ k.transpose(-1, -2) / math.sqrt(hd) + bias, -1)) @ v
            att = att.transpose(1, 2).reshape(n, t, d)
            x = self.norm(x + self.drop(self.proj(att, layer, "attn_output")), f"blk.{layer}.attn_output_norm")
            h = torch.nn.functional.gelu(self.proj(x, layer, "ffn_up"))
            x = self.norm(x + self.drop(self.proj(h, layer, "ffn_down")), f"blk.{layer}.layer_output_norm")
        m = mask[..., None]
        return torch.nn.functional.normalize((x * m).sum(1) / m.sum(1), dim=-1)


def batch(lines, idx):
    t = max(len(lines[i]["ids"]) for i in idx)
    ids = torch.zeros(len(idx), t, dtype=torch.long)
    mask = torch.zeros(len(idx), t)
    for row, i in enumerate(idx):
        toks = lines[i]["ids"]
        ids[row, : len(toks)] = torch.tensor(toks)
        mask[row, : len(toks)] = 1.0
    return ids, mask


def finetune(base, lines, train_idx, args):
    """LoRA and a temporary linear head (scaled like the Rust head's input)
    trained together by cross-entropy on the style."""
    torch.manual_seed(args.seed)
    model = LoraBert(*base, args.rank, args.alpha, args.seed, args.dropout)
    model.train()
    dim = base[0]["token_embd.weight"].shape[1]
    head = torch.nn.Linear(dim, 3)
    opt = torch.optim.AdamW(
        [{"params": list(model.a.values()) + list(model.b.values()), "lr": args.lr},
         {"params": head.parameters(), "lr": args.head_lr}],
        weight_decay=0.0,
    )
    y = torch.tensor([lines[i]["style"] for i in range(len(lines))])
    g = torch.Generator().manual_seed(args.seed)
    for _ in range(args.epochs):
        order = torch.randperm(len(train_idx), generator=g).tolist()
        for s in range(0, len(order), args.batch):
            idx = [train_idx[k] for k in order[s : s + args.batch]]
            ids, mask = batch(lines, idx)
            logits = head(model(ids, mask) * math.sqrt(dim))
            loss = torch.nn.functional.cross_entropy(logits, y[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
    model.eval()
    return model, head


def probabilities(model, head, lines, idx):
    dim = head.in_features
    out = []
    with torch.no_grad():
        for s in range(0, len(idx), 128):
            part = idx[s : s + 128]
            ids, mask = batch(lines, part)
            out += torch.softmax(head(model(ids, mask) * math.sqrt(dim)), -1).tolist()
    return out


def write_adapter(path, model, alpha, meta):
    # f32: the adapter is small, and f16 rounding would move the embedding
    # the out-of-fold file records for the check against llama.cpp.
    write_lora(path, "bert", pairs_of(model.a, model.b, np.float32), alpha, meta)


def style_hit(lines, probs):
    hit = {1: [0, 0], 2: [0, 0], 3: [0, 0]}
    for line, p in zip(lines, probs):
        h = hit[min(max(line["level"], 1), 3)]
        h[0] += int(int(np.argmax(p)) == line["style"])
        h[1] += 1
    by_level = [100.0 * h[0] / max(h[1], 1) for h in hit.values()]
    overall = 100.0 * sum(h[0] for h in hit.values()) / max(sum(h[1] for h in hit.values()), 1)
    return by_level + [overall]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("tokens", help="JSONL from `drivetune train understanding --export-tokens`")
    ap.add_argument("--out", default="assets/policy/minilm-understanding-lora.gguf")
    ap.add_argument("--oof", default="assets/policy/understanding_encoder_oof.json",
                    help="where the out-of-fold probabilities go")
    ap.add_argument("--base", default="models/all-MiniLM-L6-v2.gguf")
    ap.add_argument("--rank", type=int, default=16)
    ap.add_argument("--alpha", type=float, default=32.0)
    ap.add_argument("--epochs", type=int, default=3)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--head-lr", type=float, default=1e-3)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--dropout", type=float, default=0.0,
                    help="BERT-style dropout while fine-tuning (0: none, the shipped adapter's setting)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    started = time.time()

    raw = open(args.tokens, "rb").read()
    tokens_sha256 = hashlib.sha256(raw).hexdigest()
    lines = [json.loads(l) for l in raw.decode().splitlines() if l.strip()]
    base = load_base(args.base)
    folds = sorted({l["fold"] for l in lines})
    print(f"{len(lines)} lines, {len(folds)} folds, tokens sha256 {tokens_sha256[:12]}", flush=True)

    oof = [None] * len(lines)
    for f in folds:
        train_idx = [i for i, l in enumerate(lines) if l["fold"] != f]
        test_idx = [i for i, l in enumerate(lines) if l["fold"] == f]
        model, head = finetune(base, lines, train_idx, args)
        for i, p in zip(test_idx, probabilities(model, head, lines, test_idx)):
            oof[i] = p
        print(f"fold {f} done at {time.time() - started:.0f} s", flush=True)
    cv = style_hit(lines, oof)
    print("out-of-fold encoder style hit, level 1 / 2 / 3 / all: "
          + " / ".join(f"{v:.1f}" for v in cv), flush=True)

    model, head = finetune(base, lines, list(range(len(lines))), args)
    with torch.no_grad():
        ids, mask = batch(lines, [0])
        check = model(ids, mask)[0].tolist()
    elapsed = time.time() - started
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    meta = {
        "base_sha256": sha256(args.base),
        "tokens_sha256": tokens_sha256,
        "rank": args.rank,
        "alpha": args.alpha,
        "epochs": args.epochs,
        "lr": args.lr,
        "head_lr": args.head_lr,
        "batch": args.batch,
        "seed": args.seed,
        **({"dropout": args.dropout} if args.dropout else {}),
        "seconds": f"{elapsed:.0f}",
        "peak_rss_mb": f"{peak_mb:.0f}",
        "torch": torch.__version__,
    }
    write_adapter(args.out, model, args.alpha, meta)
    with open(args.oof, "w") as fh:
        json.dump({
            "tokens_sha256": tokens_sha256,
            "adapter_sha256": sha256(args.out),
            "cross_validation": [round(v, 2) for v in cv],
            # The first line's embedding through the fine-tuned encoder, as
            # this script computes it: a test checks llama.cpp agrees.
            "check_embedding": [round(v, 6) for v in check],
            "probabilities": [[round(v, 5) for v in p] for p in oof],
        }, fh)
        fh.write("\n")
    print(f"{args.out}: {elapsed:.0f} s, peak RSS {peak_mb:.0f} MB", flush=True)


if __name__ == "__main__":
    sys.exit(main())
