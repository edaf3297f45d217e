"""One case of the reference PyTorch Pi3 / Pi3X / VGGT timing, for scripts/bench_model_vs_torch.sh.

    python bench_model_torch.py CASE SOURCE_DIR [--weights FILE] [--save-weights FILE]

CASE is `<pi3|pi3x|vggt>_n<N>[_priors][_<H>x<W>]` (as the port's bench_model example), or
`attn_global_30x518x392` (one global decoder attention of a 30-view 518x392 chunk on 2,048 query
rows, the reference's own attention code path). The model is the official constructor
(`Pi3()`, `Pi3X(use_multimodal=True)`, `VGGT()`) of the reference source (SOURCE_DIR holds the
`pi3/` or the `vggt/` package); with --weights its state dict is
then loaded from that safetensors file, as a user runs a released checkpoint. --save-weights
writes the random-initialised state dict (float32) and exits, to give both runtimes the same
checkpoint. Prints one JSON line: median and individual forward seconds and peak RSS.
"""

import argparse
import json
import resource
import sys
import time

import numpy as np
import torch


def peak_rss_gib():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / (1024.0 * 1024.0)


def uniform(n):
    """The port benchmark's deterministic values in [0, 1] (same formula, float64 here)."""
    i = np.arange(n, dtype=np.float64)
    return (((i * 0.618034) % 1.0 + np.abs(np.sin(i * 0.00037))) * 0.5).astype(np.float32)


def parse_case(case):
    variant, rest = case.split("_n", 1)
    parts = rest.split("_")
    n, priors, size = int(parts[0]), False, (224, 224)
    for part in parts[1:]:
        if part == "priors":
            priors = True
        else:
            h, w = part.split("x")
            size = (int(h), int(w))
    return variant, n, priors, size


def prior_kwargs(n, h, w):
    """The priors of the port benchmark: f = 0.9 W, 5 degree steps about y, 0.5-unit steps
    along x, depths in [2, 3], every mask on."""
    f = 0.9 * w
    k = torch.tensor([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1.0]]).expand(1, n, 3, 3).contiguous()
    poses = torch.eye(4).repeat(1, n, 1, 1)
    for i in range(n):
        a = np.deg2rad(5.0 * i)
        poses[0, i, :3, :3] = torch.tensor(
            [[np.cos(a), 0, np.sin(a)], [0, 1.0, 0], [-np.sin(a), 0, np.cos(a)]]
        )
        poses[0, i, 0, 3] = 0.5 * i
    idx = np.arange(n * h * w, dtype=np.float64)
    depths = torch.from_numpy((2.0 + (idx * 0.37719) % 1.0).astype(np.float32)).reshape(1, n, h, w)
    on = torch.ones(1, n, dtype=torch.bool)
    return dict(
        depths=depths,
        intrinsics=k,
        poses=poses,
        with_prior=True,
        mask_add_depth=on,
        mask_add_ray=on,
        mask_add_pose=on,
    )


def median_runs(fn, runs):
    fn()
    times = []
    for _ in range(runs):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return sorted(times)[runs // 2], times


def attention_case():
    """The reference's attention (its Attention block runs F.scaled_dot_product_attention)."""
    import torch.nn.functional as F

    heads, hd, keys, rows = 16, 64, 30 * (37 * 28 + 5), 2048

    def t(length, scale):
        return torch.from_numpy((uniform(heads * length * hd) - 0.5) * scale).reshape(
            1, heads, length, hd
        )

    q, k, v = t(rows, 2.0), t(keys, 2.0), t(keys, 1.0)
    with torch.no_grad():
        median, times = median_runs(lambda: F.scaled_dot_product_attention(q, k, v), 3)
    flop = 4.0 * rows * keys * hd * heads
    return {
        "median_s": median,
        "runs_s": times,
        "gflops": flop / median / 1e9,
        "full_layer_s": median * keys / rows,
    }


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("case")
    ap.add_argument("source")
    ap.add_argument("--weights")
    ap.add_argument("--save-weights")
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    sys.path.insert(0, a.source)
    if a.case.startswith("attn_"):
        out = attention_case()
        out.update(case=a.case, peak_rss_gib=peak_rss_gib(), torch=torch.__version__)
        print(json.dumps(out))
        return
    variant, n, priors, (h, w) = parse_case(a.case)
    torch.manual_seed(7)
    t0 = time.perf_counter()
    if variant == "pi3":
        from pi3.models.pi3 import Pi3

        model = Pi3()
    elif variant == "pi3x":
        from pi3.models.pi3x import Pi3X

        model = Pi3X(use_multimodal=True)
    elif variant == "vggt":
        from vggt.models.vggt import VGGT

        model = VGGT()
    else:
        sys.exit(f"unknown variant {variant!r} (pi3, pi3x, vggt)")
    model.eval()
    if a.save_weights:
        from safetensors.torch import save_file

        save_file(
            {k: v.detach().contiguous().float() for k, v in model.state_dict().items()},
            a.save_weights,
        )
        return
    if a.weights:
        from safetensors.torch import load_file

        model.load_state_dict(load_file(a.weights), strict=True)
    construct = time.perf_counter() - t0
    imgs = torch.from_numpy(uniform(n * 3 * h * w)).reshape(1, n, 3, h, w)
    kwargs = prior_kwargs(n, h, w) if priors and variant == "pi3x" else {}
    with torch.no_grad():
        median, times = median_runs(lambda: model(imgs.clone(), **kwargs), 3)
    print(
        json.dumps(
            {
                "case": a.case,
                "construct_s": construct,
                "median_s": median,
                "runs_s": times,
                "peak_rss_gib": peak_rss_gib(),
                "torch": torch.__version__,
            }
        )
    )


if __name__ == "__main__":
    main()
