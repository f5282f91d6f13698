"""Writes a LoRA adapter in llama.cpp's GGUF form: shared by the scripts that
fine-tune the language model (train_lm.py) and the sentence encoder
(train_encoder.py)."""

import gguf


def pairs_of(a, b, dtype):
    """The (base tensor name, A, B) triples of LoRA factors kept in two dicts
    keyed "LAYER_TARGET" (torch parameters, A (r, in) and B (out, r))."""
    out = []
    for key in a:
        layer, target = key.split("_", 1)
        out.append((
            f"blk.{layer}.{target}.weight",
            a[key].detach().numpy().astype(dtype),
            b[key].detach().numpy().astype(dtype),
        ))
    return out


def write_lora(path, arch, pairs, alpha, meta):
    """`pairs`: (base tensor name, A, B) with numpy A of shape (r, in) and B of
    shape (out, r) — torch's layout. ggml's order is the reverse (lora_a has
    ne = [in, r], lora_b ne = [r, out]), which is what numpy's shapes give.
    `meta` goes under `drivetune.*` as strings."""
    w = gguf.GGUFWriter(path, arch)
    w.add_string("general.type", "adapter")
    w.add_string("adapter.type", "lora")
    w.add_float32("adapter.lora.alpha", float(alpha))
    for k, v in meta.items():
        w.add_string(f"drivetune.{k}", str(v))
    for name, a, b in pairs:
        w.add_tensor(name + ".lora_a", a)
        w.add_tensor(name + ".lora_b", b)
    w.write_header_to_file()
    w.write_kv_data_to_file()
    w.write_tensors_to_file()
    w.close()
