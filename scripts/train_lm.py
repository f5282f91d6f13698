#!/usr/bin/env python3
"""Fine-tunes SmolLM2-135M-Instruct with LoRA on the project's instruction
corpus and writes the adapter as a llama.cpp LoRA GGUF.

Why this route (README, "The fine-tuned model"): llama.cpp's own optimiser
(llama_opt_*, in llama-cpp-sys-2's bindings) trains the model's own tensors
in f32 — a full-weight fine-tune whose result (135 M parameters) is too large
to commit and too slow to rebuild in CI — while a LoRA adapter is ~5 MB.
The base weights are read from the
shipped GGUF itself and dequantised (Q4_1 / Q8_0 -> f32), so the adapter is
trained on exactly the weights llama.cpp adds it to. The forward pass is the
llama architecture written out here (RMSNorm, RoPE in llama.cpp's "normal"
pair order, grouped-query attention, SwiGLU, tied embeddings), so nothing but
torch (Debian's python3-torch) and gguf (PyPI) is needed.

The training examples come from `drivetune train lm --export FILE`: the
prompt and answer token ids exactly as the car tokenises them, so the prompt
format lives in one place (src/llm/compact.rs). The answers are the pinned
ones, assets/llm/taught_answers.jsonl; `drivetune train lm --pin` rewrites
them from today's built-in model before a retrain.

    apt-get install python3-torch libopenblas0-pthread   # OpenBLAS: 40x reference BLAS
    # --no-deps: gguf's own requirement would pull NumPy 2 beside Debian's
    # NumPy 1, and Debian's torch (built against 1.x) then cannot use it
    pip install --no-deps --target target/pylib gguf==0.19.0 tqdm
    drivetune train lm --pin --export target/lm/train.jsonl   # --pin: today's teacher
    PYTHONPATH=target/pylib /usr/bin/python3 scripts/train_lm.py \
        target/lm/train.jsonl assets/llm/smollm2-drivetune-lora.gguf

The defaults are the shipped adapter's settings (three epochs: 78 min, peak
RSS 5.5 GB on 2 cores, before OpenMP's waits were made passive; about 55 min
after, on session 28's slower machine: 4.3 s a step, 332 s for the cache).
Fixed seed and example order, deterministic torch algorithms: two runs on
the same examples give bit-identical tensors, on one thread or two
(session 29: the first 320 exported examples, 10 steps, three runs, one of
them paused and contended; `scripts/compare_adapters.py A B` checks).
The adapter records the training data's sha256 (file and token ids), the
base model's sha256, the settings, the time and the peak memory in its GGUF
metadata.

A full run (2 h or more on 2 cores) outlasts a working session, so
`--checkpoint DIR` keeps the frozen blocks' cache and, every `--save-every`
steps, the LoRA and AdamW state there; the same command run again goes on
from the last save. A resumed run gives the same tensors as an unbroken one
(session 42: 40 examples, 10 steps, killed after step 4 and resumed: 210 of
210 tensors bit-identical). A checkpoint from other examples, base or
settings is ignored, never mixed in.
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


def examples_sha256(examples):
    """The training data's identity: sha256 of one line per example, its
    prompt's and answer's token ids ("1,9690,...|2172,...\n"); the same as
    `drivetune train lm --export` prints, so a test can tell whether the
    shipped adapter was trained on what the corpus and prompt now give."""
    h = hashlib.sha256()
    for e in examples:
        line = ",".join(map(str, e["prompt"])) + "|" + ",".join(map(str, e["answer"])) + "\n"
        h.update(line.encode())
    return h.hexdigest()


def field(reader, key):
    f = reader.fields[key]
    return f.parts[f.data[0]][0]


class Base:
    """The base model's weights, dequantised, and its hyper-parameters."""

    def __init__(self, path):
        r = gguf.GGUFReader(path)
        self.n_layer = int(field(r, "llama.block_count"))
        self.n_embd = int(field(r, "llama.embedding_length"))
        self.n_head = int(field(r, "llama.attention.head_count"))
        self.n_kv = int(field(r, "llama.attention.head_count_kv"))
        self.rope_base = float(field(r, "llama.rope.freq_base"))
        self.eps = float(field(r, "llama.attention.layer_norm_rms_epsilon"))
        self.w = {}
        for t in r.tensors:
            a = gguf.quants.dequantize(t.data, t.tensor_type).astype(np.float32)
            shape = [int(d) for d in reversed(t.shape)]
            self.w[t.name] = torch.from_numpy(np.ascontiguousarray(a.reshape(shape)))
        self.head_dim = self.n_embd // self.n_head


# The projections a LoRA is put on (llama.cpp's tensor names).
TARGETS = ["attn_q", "attn_k", "attn_v", "attn_output", "ffn_gate", "ffn_up", "ffn_down"]


class Lora(torch.nn.Module):
    def __init__(self, base, rank, alpha, targets, seed, layers):
        super().__init__()
        g = torch.Generator().manual_seed(seed)
        self.scale = alpha / rank
        self.a = torch.nn.ParameterDict()
        self.b = torch.nn.ParameterDict()
        for i in layers:
            for t in targets:
                out_dim, in_dim = base.w[f"blk.{i}.{t}.weight"].shape
                key = f"{i}_{t}"
                # PEFT's initialisation: A random (Kaiming-uniform), B zero,
                # so training starts from the base model exactly.
                bound = 1.0 / math.sqrt(in_dim)
                a = (torch.rand(rank, in_dim, generator=g) * 2 - 1) * bound
                self.a[key] = torch.nn.Parameter(a)
                self.b[key] = torch.nn.Parameter(torch.zeros(out_dim, rank))

    def delta(self, layer, target, x):
        key = f"{layer}_{target}"
        if key not in self.a:
            return 0.0
        return (x @ self.a[key].t() @ self.b[key].t()) * self.scale


def rms_norm(x, w, eps):
    return x * torch.rsqrt(x.pow(2).mean(-1, keepdim=True) + eps) * w


def rope(x, positions, base):
    # llama.cpp's LLAMA_ROPE_TYPE_NORM: adjacent pairs (x0, x1), (x2, x3), ...
    d = x.shape[-1]
    inv = base ** (-torch.arange(0, d, 2, dtype=torch.float32) / d)
    ang = positions[:, None].float() * inv[None, :]  # (T, d/2)
    cos, sin = ang.cos()[None, :, None, :], ang.sin()[None, :, None, :]
    x0, x1 = x[..., 0::2], x[..., 1::2]
    out = torch.stack((x0 * cos - x1 * sin, x0 * sin + x1 * cos), dim=-1)
    return out.flatten(-2)


def run_layers(base, lora, layers, xp, xs, mask):
    """Runs hidden states through `layers` (a range of block indices):
    `xp` (1, P, n_embd) the prefix all rows share (the system turn; None when
    there is none), `xs` (B, T, n_embd) each row's own part, padded on the
    right, `mask` (B, T) 1 on real tokens. The prefix goes through once per
    batch instead of once per row; its keys and values carry the LoRA like
    everything else, so this is exact. Returns the new (xp, xs)."""
    w = base.w
    B, T = xs.shape[0], xs.shape[1]
    P = 0 if xp is None else xp.shape[1]
    pos_p, pos_s = torch.arange(P), torch.arange(P, P + T)
    causal_p = torch.ones(P, P, dtype=torch.bool).tril()[None, None]
    # a row's tokens see the whole prefix, then their own causal past
    see = torch.cat(
        (torch.ones(T, P, dtype=torch.bool), torch.ones(T, T, dtype=torch.bool).tril()), 1
    )
    real = torch.cat((torch.ones(B, P, dtype=torch.bool), mask.bool()), 1)
    allowed_s = see[None, None] & real[:, None, None, :]
    group = base.n_head // base.n_kv
    scale = 1.0 / math.sqrt(base.head_dim)

    def attention(q, k, v, allowed):
        k = k.repeat_interleave(group, dim=2)
        v = v.repeat_interleave(group, dim=2)
        q, k, v = (t.transpose(1, 2) for t in (q, k, v))  # (B, H, T, hd)
        att = (q @ k.transpose(-1, -2)) * scale
        att = att.masked_fill(~allowed, float("-inf")).softmax(-1)
        return (att @ v).transpose(1, 2)

    for i in layers:
        p = f"blk.{i}."

        def proj(t, inp):
            y = inp @ w[p + t + ".weight"].t()
            return y + lora.delta(i, t, inp) if lora is not None else y

        def qkv(x, pos):
            b, n = x.shape[0], x.shape[1]
            h = rms_norm(x, w[p + "attn_norm.weight"], base.eps)
            q = proj("attn_q", h).view(b, n, base.n_head, base.head_dim)
            k = proj("attn_k", h).view(b, n, base.n_kv, base.head_dim)
            v = proj("attn_v", h).view(b, n, base.n_kv, base.head_dim)
            return rope(q, pos, base.rope_base), rope(k, pos, base.rope_base), v

        def ffn(x):
            h = rms_norm(x, w[p + "ffn_norm.weight"], base.eps)
            f = torch.nn.functional.silu(proj("ffn_gate", h)) * proj("ffn_up", h)
            return x + proj("ffn_down", f)

        qs, ks, vs = qkv(xs, pos_s)
        if P:
            qp, kp, vp = qkv(xp, pos_p)
            ks = torch.cat((kp.expand(B, -1, -1, -1), ks), 1)
            vs = torch.cat((vp.expand(B, -1, -1, -1), vs), 1)
            op = attention(qp, kp, vp, causal_p).reshape(1, P, base.n_embd)
            xp = ffn(xp + proj("attn_output", op))
        o = attention(qs, ks, vs, allowed_s).reshape(B, T, base.n_embd)
        xs = ffn(xs + proj("attn_output", o))
    return xp, xs


def embed(base, ids):
    return base.w["token_embd.weight"][torch.as_tensor(ids, dtype=torch.long)]


def hidden(base, lora, prefix, ids, mask):
    """Final hidden states (B, T, n_embd) of token ids (B, T) after the
    token list `prefix`, through every layer."""
    xp = embed(base, prefix)[None] if prefix else None
    _, xs = run_layers(base, lora, range(base.n_layer), xp, embed(base, ids), mask)
    return rms_norm(xs, base.w["output_norm.weight"], base.eps)


def shared_prefix(examples):
    """The longest prompt prefix all examples share, keeping at least one
    prompt token in every example's own part."""
    first = examples[0]["prompt"]
    n = len(first) - 1
    for e in examples[1:]:
        n = min(n, len(e["prompt"]) - 1)
        while e["prompt"][:n] != first[:n]:
            n -= 1
    return first[:n]


def logits_at(base, h):
    return h @ base.w["token_embd.weight"].t()


def padded(rows, width):
    """(B, T, width) zero-padded on the right, and the (B, T) mask."""
    T = max(r.shape[0] for r in rows)
    x = torch.zeros(len(rows), T, width)
    mask = torch.zeros(len(rows), T)
    for b, r in enumerate(rows):
        x[b, : r.shape[0]] = r
        mask[b, : r.shape[0]] = 1
    return x, mask


class Frozen:
    """The layers below the first one with a LoRA never change, so their
    output for every example is computed once (no gradient) and training
    runs only the layers above: for LoRA on the top half, half the cost."""

    def __init__(self, base, examples, prefix, first_trained, batch=32):
        self.first = first_trained
        P = len(prefix)
        below = range(first_trained)
        with torch.no_grad():
            xp = embed(base, prefix)[None]
            self.xs = []
            for k in range(0, len(examples), batch):
                chunk = examples[k : k + batch]
                rows = [embed(base, e["prompt"][P:] + e["answer"]) for e in chunk]
                xs, mask = padded(rows, base.n_embd)
                _, out = run_layers(base, None, below, xp, xs, mask)
                self.xs.extend(out[b, : r.shape[0]].clone() for b, r in enumerate(rows))
            # the prefix alone, as a row of its own, is the prefix's part
            self.xp = run_layers(base, None, below, None, xp, torch.ones(1, P))[1]

    @staticmethod
    def cached(folder, run_key, compute):
        """The cache from `folder` when it was computed for this run, else
        computed now (and saved there, when a folder is given): on 2 cores
        it costs 5-27 min, which a resumed run should not pay twice."""
        if not folder:
            return compute()
        os.makedirs(folder, exist_ok=True)
        path = os.path.join(folder, "frozen.pt")
        if os.path.exists(path):
            saved = torch.load(path)
            if saved["run"] == run_key:
                frozen = Frozen.__new__(Frozen)
                frozen.first, frozen.xs, frozen.xp = saved["first"], saved["xs"], saved["xp"]
                return frozen
        frozen = compute()
        save_atomically({"run": run_key, "first": frozen.first, "xs": frozen.xs, "xp": frozen.xp}, path)
        return frozen


def batch_loss(base, lora, examples, indices, frozen, prefix, style_weight):
    """Cross-entropy over the answer tokens only (the prompt is given); the
    first answer token — the style, the decision itself — weighs
    `style_weight` times a number's digit."""
    P = len(prefix)
    xs, mask = padded([frozen.xs[j] for j in indices], base.n_embd)
    _, h = run_layers(base, lora, range(frozen.first, base.n_layer), frozen.xp, xs, mask)
    h = rms_norm(h, base.w["output_norm.weight"], base.eps)
    rows, targets, weights = [], [], []
    for b, j in enumerate(indices):
        e = examples[j]
        n_p, n_a = len(e["prompt"]) - P, len(e["answer"])
        # position t predicts token t + 1
        rows.append(h[b, n_p - 1 : n_p + n_a - 1])
        targets.extend(e["answer"])
        weights.extend([style_weight] + [1.0] * (n_a - 1))
    logits = logits_at(base, torch.cat(rows))
    each = torch.nn.functional.cross_entropy(logits, torch.tensor(targets), reduction="none")
    w = torch.tensor(weights)
    return (each * w).sum() / w.sum()


def agreement(base, examples):
    """Top-1 agreement with llama.cpp's greedy tokens, teacher-forced (each
    position given llama.cpp's own previous tokens), on the examples the
    export wrote them for."""
    agree = total = 0
    with torch.no_grad():
        for e in examples:
            want = e.get("llama_greedy", [])
            if not want:
                continue
            t = torch.tensor([e["prompt"] + want])
            h = hidden(base, None, [], t, torch.ones_like(t, dtype=torch.float32))
            got = logits_at(base, h[0, len(e["prompt"]) - 1 : -1]).argmax(-1).tolist()
            agree += sum(a == b for a, b in zip(got, want))
            total += len(want)
    return agree, total


def settings_of(args, targets):
    keys = ["rank", "alpha", "lr", "epochs", "batch", "seed", "first_layer", "style_weight"]
    return json.dumps({k: getattr(args, k) for k in keys} | {"targets": targets})


def save_atomically(obj, path):
    # written aside and renamed, so a run killed mid-save leaves the last good file
    torch.save(obj, path + ".part")
    os.replace(path + ".part", path)


def save_state(folder, run_key, next_step, lora, opt, spent):
    """The trainer's whole state after `next_step` steps. The example order
    and the learning rate follow from the seed and the step, so these and
    the seconds spent are all a resumed run needs to go on bit for bit."""
    state = {"run": run_key, "next_step": next_step, "lora": lora.state_dict(), "opt": opt.state_dict(), "spent": spent}
    save_atomically(state, os.path.join(folder, "state.pt"))


def resume(folder, run_key, lora, opt):
    """(first step, seconds already spent): (0, 0) with no checkpoint or one
    from another run, which is then left alone, not trusted."""
    path = os.path.join(folder, "state.pt") if folder else None
    if not path or not os.path.exists(path):
        return 0, 0.0
    state = torch.load(path)
    if state["run"] != run_key:
        print(f"{path} is from another run; starting afresh", flush=True)
        return 0, 0.0
    lora.load_state_dict(state["lora"])
    opt.load_state_dict(state["opt"])
    return state["next_step"], state["spent"]


def write_adapter(path, base, lora, alpha, meta):
    write_lora(path, "llama", pairs_of(lora.a, lora.b, np.float16), alpha, meta)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("examples", help="JSONL from `drivetune train lm --export`")
    ap.add_argument("out", help="the adapter GGUF to write")
    ap.add_argument("--base", default="models/SmolLM2-135M-Instruct.Q4_1.gguf")
    ap.add_argument("--rank", type=int, default=16)
    ap.add_argument("--alpha", type=float, default=32.0)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--epochs", type=float, default=3.0)
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--seed", type=int, default=13)
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--targets", default=",".join(TARGETS))
    ap.add_argument(
        "--first-layer", type=int, default=15,
        help="the LoRA goes on this block and those above (the ones below are frozen and cached)",
    )
    ap.add_argument(
        "--style-weight", type=float, default=5.0,
        help="weight of the answer's first token (the style) against a digit's",
    )
    ap.add_argument("--check", action="store_true", help="only compare with llama.cpp's greedy answers")
    ap.add_argument(
        "--checkpoint", metavar="DIR",
        help="keep the frozen blocks' cache and the trainer's state here, and resume from them",
    )
    ap.add_argument("--save-every", type=int, default=10, help="steps between two saves of the state")
    args = ap.parse_args()

    torch.manual_seed(args.seed)
    torch.set_num_threads(args.threads)
    torch.use_deterministic_algorithms(True)
    started = time.time()
    base = Base(args.base)
    with open(args.examples) as f:
        examples = [json.loads(line) for line in f if line.strip()]
    print(f"{len(examples)} examples, base loaded in {time.time() - started:.1f} s", flush=True)

    # The forward pass here must be llama.cpp's: checked on the examples
    # the export wrote llama.cpp's own greedy answers for.
    agree, total = agreement(base, examples)
    print(f"next tokens equal to llama.cpp's: {agree}/{total}", flush=True)
    if not total or agree < 0.95 * total:
        sys.exit("the forward pass disagrees with llama.cpp; not training")
    if args.check:
        return

    targets = [t for t in args.targets.split(",") if t]
    layers = range(args.first_layer, base.n_layer)
    lora = Lora(base, args.rank, args.alpha, targets, args.seed, layers)
    n_params = sum(p.numel() for p in lora.parameters())
    opt = torch.optim.AdamW(lora.parameters(), lr=args.lr, weight_decay=0.0)
    rng = np.random.default_rng(args.seed)
    steps = max(1, int(args.epochs * len(examples) / args.batch))
    order = []
    while len(order) < steps * args.batch:
        order.extend(rng.permutation(len(examples)).tolist())
    prefix = shared_prefix(examples)
    # A checkpoint belongs to one run: the same examples, base and settings.
    run_key = {
        "examples_sha256": examples_sha256(examples),
        "base_sha256": sha256(args.base),
        "settings": settings_of(args, targets),
    }
    frozen = Frozen.cached(args.checkpoint, run_key, lambda: Frozen(base, examples, prefix, args.first_layer))
    first_step, before = resume(args.checkpoint, run_key, lora, opt)
    print(
        f"LoRA rank {args.rank} on {','.join(targets)} of blocks {args.first_layer}-{base.n_layer - 1}: "
        f"{n_params} parameters, {steps} steps, shared prefix {len(prefix)} tokens, "
        f"blocks below cached in {time.time() - started:.0f} s",
        flush=True,
    )
    if first_step:
        print(f"resumed at step {first_step + 1}, {before:.0f} s already spent", flush=True)
    started -= before  # the seconds recorded are the whole run's, over all its sessions
    for step in range(first_step, steps):
        # cosine decay after a short warm-up
        warm = max(1, steps // 20)
        lr = args.lr * min(1.0, (step + 1) / warm) * 0.5 * (1 + math.cos(math.pi * step / steps))
        for g in opt.param_groups:
            g["lr"] = lr
        batch = order[step * args.batch : (step + 1) * args.batch]
        loss = batch_loss(base, lora, examples, batch, frozen, prefix, args.style_weight)
        opt.zero_grad()
        loss.backward()
        opt.step()
        if step % 10 == 0 or step == steps - 1:
            el = time.time() - started
            print(f"step {step + 1}/{steps} loss {loss.item():.4f} lr {lr:.2e} {el:.0f} s", flush=True)
        if args.checkpoint and ((step + 1) % args.save_every == 0 or step == steps - 1):
            save_state(args.checkpoint, run_key, step + 1, lora, opt, time.time() - started)

    elapsed = time.time() - started
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    meta = {
        "base_sha256": run_key["base_sha256"],
        "data_sha256": sha256(args.examples),
        "examples_sha256": run_key["examples_sha256"],
        "settings": run_key["settings"],
        "train_seconds": f"{elapsed:.0f}",
        "peak_rss_mb": f"{peak_mb:.0f}",
    }
    write_adapter(args.out, base, lora, args.alpha, meta)
    print(f"wrote {args.out}: {n_params} parameters, {elapsed:.0f} s, peak RSS {peak_mb:.0f} MB")


if __name__ == "__main__":
    main()
