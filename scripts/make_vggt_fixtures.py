"""Parity fixtures for a reduced ("tiny") VGGT, made with the public PyTorch reference
(github.com/facebookresearch/vggt, the VGGT-1B architecture).

    python scripts/make_vggt_fixtures.py --source TINY_SRC \
        --out crates/model/tests/fixtures/vggt_tiny \
        [--full-source ORIG_SRC --manifest crates/model/tests/fixtures/vggt_keys_full.txt] \
        [--checks]

Writes into --out: config.json, weights.safetensors, keys.txt, inputs.safetensors,
outputs.safetensors, output_stats.json and case_28x42_n2/{inputs,outputs}.safetensors + case.json.
With --full-source it also writes --manifest, the state-dict manifest ("name<TAB>[shape]") of the
official full-size VGGT() built on the meta device, and checks that TINY_SRC with the full sizes
gives exactly the same names, shapes and order. --checks runs the reproducibility checks (two runs,
reload into a fresh instance, 1 vs 2 threads, float64 evaluation) and prints their results as JSON.

No reference code ships with this repository. The user makes the two copies of the reference:

* ORIG_SRC: a folder holding the unmodified `vggt/` package (vggt/models/{vggt,aggregator}.py,
  vggt/layers/*.py, vggt/heads/{camera_head,dpt_head,head_act,utils,track_head}.py,
  vggt/heads/track_modules/*.py, vggt/utils/{pose_enc,rotation}.py).
* TINY_SRC: a copy of ORIG_SRC in which only size constants are changed so that they come from a
  config dictionary; no forward code is touched. It must provide `vggt.size_config.set_sizes(cfg)`,
  taking a dict with the "encoder", "aggregator", "camera_head" and "dpt" sections of config.json,
  to be called before `VGGT()` is constructed. The constants that change:
  - `vggt/layers/vision_transformer.py::vit_large`: embed_dim, depth, num_heads, mlp_ratio
    (= encoder.mlp_hidden / encoder.embed_dim);
  - `vggt/models/vggt.py::VGGT.__init__`: embed_dim (= aggregator.dim) and the keyword arguments
    passed to Aggregator (depth, num_heads, mlp_ratio = mlp_hidden / dim, num_register_tokens,
    rope_freq), to CameraHead (trunk_depth, num_heads, mlp_ratio = mlp_hidden / dim) and to both
    DPTHeads (features, out_channels, intermediate_layer_idx).
  Everything else keeps the reference defaults: img_size 518, patch 14, interpolate_antialias=True,
  interpolate_offset=0.0, block_chunks=0, DINOv2 LayerScale init 1.0, DPTHead head_features_2 = 32
  and frames_chunk_size = 8, four camera-head iterations.

The tiny model is run without its track head (`model.track_head = None`; no query points), so the
tiny weights have no track_head.* keys. CPU, float32, eval(), no_grad(), 2 threads, deterministic
algorithms. Needs torch, numpy, safetensors, einops, huggingface_hub.
"""

import argparse
import copy
import json
import math
import os
import re
import sys

import torch
import torch.nn as nn
from safetensors.torch import load_file, save_file

WEIGHT_SEED = 1004
INPUT_SEED = 2004
CASE2_SEED = 2104
RELOAD_SEED = 77
MAIN_CASE = dict(num_views=3, image_hw=[42, 56])
CASE2 = dict(num_views=2, image_hw=[28, 42])
LOW_GAIN = [
    "depth_head.scratch.output_conv2.2",
    "point_head.scratch.output_conv2.2",
    "camera_head.pose_branch.fc2",
]
LOW_GAIN_STD = 0.3
FOV_BIAS = 0.25
FREE_PARAMS = [
    "aggregator.camera_token",
    "aggregator.register_token",
    "aggregator.patch_embed.cls_token",
    "aggregator.patch_embed.register_tokens",
    "aggregator.patch_embed.mask_token",
    "camera_head.empty_pose_tokens",
]
FINALS = ["pose_enc", "depth", "depth_conf", "world_points", "world_points_conf"]


def tiny_config():
    full = {
        "encoder": {
            "embed_dim": 1024,
            "depth": 24,
            "num_heads": 16,
            "mlp_hidden": 4096,
            "num_registers": 4,
            "patch_size": 14,
            "pos_embed_grid": [37, 37],
            "in_chans": 3,
        },
        "aggregator": {
            "dim": 1024,
            "depth": 24,
            "num_heads": 16,
            "mlp_hidden": 4096,
            "num_register_tokens": 4,
            "rope_freq": 100.0,
        },
        "camera_head": {
            "dim": 2048,
            "trunk_depth": 4,
            "num_heads": 16,
            "mlp_hidden": 8192,
            "pose_branch_hidden": 1024,
            "num_iterations": 4,
        },
        "dpt": {
            "features": 256,
            "out_channels": [256, 512, 1024, 1024],
            "intermediate_layer_idx": [4, 11, 17, 23],
            "head_features_2": 32,
        },
    }
    return {
        "model": "vggt_tiny",
        "encoder": {
            "embed_dim": 64,
            "depth": 2,
            "num_heads": 2,
            "mlp_hidden": 128,
            "num_registers": 4,
            "patch_size": 14,
            "pos_embed_grid": [37, 37],
            "in_chans": 3,
        },
        "aggregator": {
            "dim": 64,
            "depth": 5,
            "num_heads": 2,
            "mlp_hidden": 128,
            "num_register_tokens": 4,
            "rope_freq": 100.0,
        },
        "camera_head": {
            "dim": 128,
            "trunk_depth": 2,
            "num_heads": 2,
            "mlp_hidden": 256,
            "pose_branch_hidden": 64,
            "num_iterations": 4,
        },
        "dpt": {
            "features": 32,
            "out_channels": [16, 32, 64, 64],
            "intermediate_layer_idx": [0, 2, 3, 4],
            "head_features_2": 32,
        },
        "full_size": full,
        "fixed": {
            "img_size": 518,
            "encoder": "DINOv2 ViT (vit_large layout) with 4 registers, LayerScale init 1.0, "
            "antialiased bicubic pos-embed resize to (H/14, W/14), interpolate_offset 0, "
            "block_chunks 0, LayerNorm eps 1e-6, qkv bias, erf GELU, no qk-norm",
            "aggregator_blocks": "qk-norm (LayerNorm(head_dim), eps 1e-5), 2D RoPE, "
            "LayerNorm eps 1e-5, LayerScale; frame block i then global block i",
            "dpt_frames_chunk_size": 8,
            "track_head": "not built into the tiny weights (model.track_head = None)",
        },
        "init": {
            "weight_seed": WEIGHT_SEED,
            "scheme": "after construction, torch.manual_seed(weight_seed); modules visited in "
            "named_modules() order: Linear/Conv2d weight ~ N(0, 1/fan_in) (fan_in = in/groups*kh*kw), "
            "ConvTranspose2d weight ~ N(0, 1/in_channels), except the low-gain layers (std "
            f"{LOW_GAIN_STD}/sqrt(fan_in)); every bias ~ N(0, 0.02^2); affine LayerNorm weight ~ "
            "1 + N(0, 0.1^2), bias ~ N(0, 0.05^2) (camera_head.adaln_norm has no parameters); "
            "LayerScale gamma ~ U(0.05, 0.25). Then the free parameters in named_parameters() "
            "order: aggregator.patch_embed.pos_embed: cls entry ~ N(0, 0.5^2), the 37x37 grid "
            "(row = y, column = x) per channel a*sin(2*pi*(fy*y + fx*x)/37 + phi) + N(0, 0.05^2) "
            "with a ~ U(0.5, 1), fy, fx ~ U(-3, 3), phi ~ U(0, 2*pi); every other free tensor "
            "~ N(0, 0.5^2). Finally camera_head.pose_branch.fc2.bias[7:9] (the two FoV outputs) is "
            f"set to {FOV_BIAS} (no draw skipped): with a random bias the FoV entries were <= 0 for "
            "every view, so ReLU gave 0 and the intrinsics were infinite.",
            "low_gain_layers": LOW_GAIN,
            "fov_bias": FOV_BIAS,
            "free_parameters": FREE_PARAMS + ["aggregator.patch_embed.pos_embed"],
        },
        "case": {
            "description": "B=1, S=3 views, 42x56 (3x4 patches), images uniform in [0, 1); "
            "model(imgs) without query points; extrinsic, intrinsic = "
            "pose_encoding_to_extri_intri(pose_enc, image_size_hw=(H, W))",
            "input_seed": INPUT_SEED,
            "num_views": MAIN_CASE["num_views"],
            "image_hw": MAIN_CASE["image_hw"],
            "extra_cases": {"case_28x42_n2": {"input_seed": CASE2_SEED, **CASE2}},
        },
        "source": "github.com/facebookresearch/vggt (VGGT-1B architecture, class "
        "vggt.models.vggt.VGGT); see README.md for the files and commits",
        "dtype": "float32",
    }


def import_vggt(source):
    """Import the `vggt` package found in `source`, dropping any previously imported one."""
    for name in list(sys.modules):
        if name == "vggt" or name.startswith("vggt."):
            del sys.modules[name]
    sys.path.insert(0, os.path.abspath(source))
    try:
        import vggt.models.vggt as vggt_model
        import vggt.utils.pose_enc as pose_enc
    finally:
        sys.path.pop(0)
    try:
        import vggt.size_config as size_config
    except ImportError:
        size_config = None
    return vggt_model, pose_enc, size_config


def build_on_meta(vggt_model):
    """Build VGGT() on the meta device; DINOv2's drop-path linspace(...).item() runs on the CPU."""
    linspace = torch.linspace

    def cpu_linspace(*args, **kwargs):
        kwargs.setdefault("device", "cpu")
        return linspace(*args, **kwargs)

    torch.linspace = cpu_linspace
    try:
        with torch.device("meta"):
            model = vggt_model.VGGT()
    finally:
        torch.linspace = linspace
    return model


def manifest_lines(model):
    return [f"{k}\t{list(v.shape)}" for k, v in model.state_dict().items()]


def collapse(key):
    return re.sub(r"\.\d+(?=\.|$)", ".N", key)


def build_tiny(vggt_model, size_config, cfg):
    size_config.set_sizes(cfg)
    model = vggt_model.VGGT()
    model.track_head = None
    return model.eval()


@torch.no_grad()
def init_weights(model, seed):
    torch.manual_seed(seed)
    done = set()
    for name, m in model.named_modules():
        gain = LOW_GAIN_STD if name in LOW_GAIN else 1.0
        if isinstance(m, nn.ConvTranspose2d):
            m.weight.normal_(0.0, gain / math.sqrt(m.in_channels))
        elif isinstance(m, (nn.Linear, nn.Conv2d)):
            m.weight.normal_(0.0, gain / math.sqrt(m.weight[0].numel()))
        elif isinstance(m, nn.LayerNorm):
            if m.weight is not None:
                m.weight.copy_(1.0 + 0.1 * torch.randn_like(m.weight))
            if m.bias is not None:
                m.bias.normal_(0.0, 0.05)
        elif type(m).__name__ == "LayerScale":
            m.gamma.uniform_(0.05, 0.25)
        else:
            continue
        if isinstance(m, (nn.ConvTranspose2d, nn.Linear, nn.Conv2d)) and m.bias is not None:
            m.bias.normal_(0.0, 0.02)
        done.update(id(p) for p in m.parameters(recurse=False))
    free = []
    for name, p in model.named_parameters():
        if id(p) in done:
            continue
        free.append(name)
        if name.endswith("patch_embed.pos_embed"):
            C = p.shape[-1]
            M = int(math.isqrt(p.shape[1] - 1))
            p[0, 0].normal_(0.0, 0.5)
            a = torch.empty(C).uniform_(0.5, 1.0)
            fy = torch.empty(C).uniform_(-3.0, 3.0)
            fx = torch.empty(C).uniform_(-3.0, 3.0)
            phi = torch.empty(C).uniform_(0.0, 2 * math.pi)
            y = torch.arange(M, dtype=torch.float32).view(M, 1, 1)
            x = torch.arange(M, dtype=torch.float32).view(1, M, 1)
            field = a * torch.sin(2 * math.pi * (fy * y + fx * x) / M + phi)
            field = field + 0.05 * torch.randn(M, M, C)
            p[0, 1:].copy_(field.reshape(M * M, C))
        else:
            p.normal_(0.0, 0.5)
    expected = sorted(FREE_PARAMS + ["aggregator.patch_embed.pos_embed"])
    assert sorted(free) == expected, free
    # With biases ~ N(0, 0.02^2) the two FoV entries of the pose encoding end up <= 0 for every
    # view, so the ReLU gives 0 and the intrinsics are infinite; a fixed positive bias keeps them
    # positive (0.2 to 0.5 rad in the main case). No random draw is skipped.
    model.camera_head.pose_branch.fc2.bias[7:].fill_(FOV_BIAS)


class Recorder:
    """Forward hooks that only record (cloned at capture time: DPT's ReLU(inplace=True) later
    modifies some tensors in place)."""

    def __init__(self, model):
        self.store, self.handles, self.counts = {}, [], {}
        agg = model.aggregator
        enc = agg.patch_embed
        self.hook(enc.patch_embed, "encoder.patch_embed")
        self.handles.append(
            enc.blocks[0].register_forward_pre_hook(
                lambda m, args: self.put("encoder.tokens_in", args[0])
            )
        )
        for i, blk in enumerate(enc.blocks):
            self.hook(blk, f"encoder.block_{i}")
        self.hook(enc, "encoder.x_norm_patchtokens", lambda o: o["x_norm_patchtokens"])
        interp = enc.interpolate_pos_encoding

        def interp_rec(x, w, h):
            out = interp(x, w, h)
            self.put("encoder.pos_embed_interp", out)
            return out

        enc.interpolate_pos_encoding = interp_rec
        self.restore = lambda: delattr(enc, "interpolate_pos_encoding")
        self.handles.append(
            agg.frame_blocks[0].register_forward_pre_hook(
                lambda m, args: self.put("aggregator.tokens_in", args[0])
            )
        )
        self.shape = None
        for i, blk in enumerate(agg.frame_blocks):
            self.hook(blk, f"aggregator.frame_block_{i}", lambda o: o.view(*self.shape))
        for i, blk in enumerate(agg.global_blocks):
            self.hook(blk, f"aggregator.global_block_{i}", lambda o: o.view(*self.shape))
        ch = model.camera_head
        self.hook(ch.token_norm, "camera_head.pose_tokens")

        def iters(module, args, out):
            for k, t in enumerate(out):
                self.put(f"camera_head.iter_{k}", t)

        self.handles.append(ch.register_forward_hook(iters))
        for head in ("depth_head", "point_head"):
            h = getattr(model, head)
            for j, layer in enumerate(h.resize_layers):
                self.hook(layer, f"{head}.layer_{j}")
            self.hook(h.scratch.output_conv1, f"{head}.fused")
            self.hook(h.scratch.output_conv2, f"{head}.raw")

    def put(self, name, t):
        """Record a clone; returns None so that a hook never replaces the module's output."""
        self.counts[name] = self.counts.get(name, 0) + 1
        self.store[name] = t.detach().clone()

    def hook(self, module, name, pick=lambda o: o):
        self.handles.append(
            module.register_forward_hook(lambda m, a, out: self.put(name, pick(out)))
        )

    def run(self, model, imgs):
        B, S, _, H, W = imgs.shape
        p = model.aggregator.patch_start_idx + (H // 14) * (W // 14)
        self.shape = (B, S, p, -1)
        self.store, self.counts = {}, {}
        return model(imgs)

    def close(self):
        for h in self.handles:
            h.remove()
        self.restore()


@torch.no_grad()
def evaluate(model, pose_enc_mod, imgs):
    rec = Recorder(model)
    try:
        pred = rec.run(model, imgs)
    finally:
        rec.close()
    assert all(c == 1 for c in rec.counts.values()), rec.counts
    H, W = imgs.shape[-2:]
    extrinsic, intrinsic = pose_enc_mod.pose_encoding_to_extri_intri(
        pred["pose_enc"], image_size_hw=(H, W)
    )
    out = {k: pred[k] for k in FINALS}
    out["extrinsic"], out["intrinsic"] = extrinsic, intrinsic
    out.update(rec.store)
    return out


def to_f32(tensors):
    return {k: v.detach().float().contiguous() for k, v in tensors.items()}


def stats(tensors):
    return {
        k: {
            "shape": list(v.shape),
            "max_abs": v.abs().max().item(),
            "mean_abs": v.abs().mean().item(),
            "finite": bool(torch.isfinite(v).all()),
        }
        for k, v in tensors.items()
    }


def images(seed, case):
    g = torch.Generator().manual_seed(seed)
    H, W = case["image_hw"]
    return torch.rand(1, case["num_views"], 3, H, W, generator=g)


def rel_diff(a, b):
    """max|a - b| / max|b| per tensor (b the reference)."""
    out = {}
    for k in b:
        den = b[k].double().abs().max().item()
        num = (a[k].double() - b[k].double()).abs().max().item()
        out[k] = num / den if den > 0 else num
    return out


def identical(a, b):
    return all(torch.equal(a[k], b[k]) for k in b)


def checks(vggt_model, pose_enc_mod, size_config, cfg, model, out_dir, ref_main, ref_case2):
    res = {}
    imgs = load_file(f"{out_dir}/inputs.safetensors")["imgs"]
    res["two_runs_bit_identical"] = identical(
        to_f32(evaluate(model, pose_enc_mod, imgs)), to_f32(evaluate(model, pose_enc_mod, imgs))
    )
    torch.manual_seed(RELOAD_SEED)
    fresh = build_tiny(vggt_model, size_config, cfg)
    fresh.load_state_dict(load_file(f"{out_dir}/weights.safetensors"), strict=True)
    res["reload_strict_bit_identical"] = identical(
        to_f32(evaluate(fresh, pose_enc_mod, imgs)), ref_main
    )
    imgs2 = load_file(f"{out_dir}/case_28x42_n2/inputs.safetensors")["imgs"]
    res["reload_strict_bit_identical_case2"] = identical(
        to_f32(evaluate(fresh, pose_enc_mod, imgs2)), ref_case2
    )
    torch.set_num_threads(1)
    one = to_f32(evaluate(model, pose_enc_mod, imgs))
    torch.set_num_threads(2)
    d = rel_diff(one, ref_main)
    res["threads_1_vs_2_max_rel"] = max(d.values())
    res["threads_1_vs_2_bit_identical"] = identical(one, ref_main)
    default = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    try:
        m64 = copy.deepcopy(model).double()
        for name, im, ref in (("main", imgs, ref_main), ("case2", imgs2, ref_case2)):
            o64 = evaluate(m64, pose_enc_mod, im.double())
            d = rel_diff(ref, o64)
            res[f"f32_vs_f64_{name}_max_rel"] = max(d.values())
            res[f"f32_vs_f64_{name}_worst"] = max(d, key=d.get)
            if name == "main":
                res["f32_vs_f64_main_per_tensor"] = d
    finally:
        torch.set_default_dtype(default)
    return res


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--source", required=True, help="folder holding the reduced `vggt/` copy")
    ap.add_argument("--out", required=True, help="fixture folder (vggt_tiny)")
    ap.add_argument("--full-source", help="folder holding the unmodified `vggt/` package")
    ap.add_argument("--manifest", help="where to write the full-size key manifest")
    ap.add_argument("--checks", action="store_true", help="run the reproducibility checks")
    args = ap.parse_args()

    torch.set_num_threads(2)
    torch.use_deterministic_algorithms(True)
    report = {}

    full_lines = None
    if args.full_source:
        orig_model, _, _ = import_vggt(args.full_source)
        full = build_on_meta(orig_model)
        full_lines = manifest_lines(full)
        sd = full.state_dict()
        report["full_manifest"] = {
            "tensors": len(sd),
            "values": sum(v.numel() for v in sd.values()),
        }
        del full, sd
        if args.manifest:
            with open(args.manifest, "w") as f:
                f.write("\n".join(full_lines) + "\n")

    vggt_model, pose_enc_mod, size_config = import_vggt(args.source)
    assert size_config is not None, "the reduced copy must provide vggt/size_config.py"
    cfg = tiny_config()

    if full_lines is not None:
        size_config.set_sizes(cfg["full_size"])
        copy_full = manifest_lines(build_on_meta(vggt_model))
        report["copy_with_full_sizes_matches_official"] = copy_full == full_lines

    model = build_tiny(vggt_model, size_config, cfg)
    init_weights(model, WEIGHT_SEED)
    sd = {k: v.detach().float().contiguous() for k, v in model.state_dict().items()}
    cfg["num_parameters"] = sum(v.numel() for v in sd.values())
    cfg["num_state_dict_tensors"] = len(sd)
    if full_lines is not None:
        full_patterns = {
            collapse(line.split("\t")[0])
            for line in full_lines
            if not line.startswith("track_head.")
        }
        report["tiny_key_patterns_match_full"] = {collapse(k) for k in sd} == full_patterns

    os.makedirs(f"{args.out}/case_28x42_n2", exist_ok=True)
    with open(f"{args.out}/config.json", "w") as f:
        json.dump(cfg, f, indent=2)
        f.write("\n")
    save_file(sd, f"{args.out}/weights.safetensors")
    with open(f"{args.out}/keys.txt", "w") as f:
        f.write("".join(f"{k}\t{list(v.shape)}\tfloat32\n" for k, v in sd.items()))

    imgs = images(INPUT_SEED, MAIN_CASE)
    save_file({"imgs": imgs.contiguous()}, f"{args.out}/inputs.safetensors")
    out = to_f32(evaluate(model, pose_enc_mod, imgs))
    save_file(out, f"{args.out}/outputs.safetensors")
    st = stats(out)
    with open(f"{args.out}/output_stats.json", "w") as f:
        json.dump(st, f, indent=1)
        f.write("\n")

    imgs2 = images(CASE2_SEED, CASE2)
    save_file({"imgs": imgs2.contiguous()}, f"{args.out}/case_28x42_n2/inputs.safetensors")
    out2 = to_f32(evaluate(model, pose_enc_mod, imgs2))
    save_file(out2, f"{args.out}/case_28x42_n2/outputs.safetensors")
    case2 = {
        "case": {
            "description": "second case, same weights as ../weights.safetensors: B=1, S=2 "
            "views, 28x42 (2x3 patches), images uniform in [0, 1)",
            "input_seed": CASE2_SEED,
            **CASE2,
        },
        "output_stats": stats(out2),
    }
    with open(f"{args.out}/case_28x42_n2/case.json", "w") as f:
        json.dump(case2, f, indent=1)
        f.write("\n")

    report["max_abs"] = {k: st[k]["max_abs"] for k in out}
    report["all_finite"] = all(s["finite"] for s in st.values()) and all(
        s["finite"] for s in case2["output_stats"].values()
    )
    report["layernorm_eps"] = {
        collapse(name): [m.eps, m.elementwise_affine]
        for name, m in model.named_modules()
        if isinstance(m, nn.LayerNorm)
    }
    if args.checks:
        report["checks"] = checks(
            vggt_model, pose_enc_mod, size_config, cfg, model, args.out, out, out2
        )
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
