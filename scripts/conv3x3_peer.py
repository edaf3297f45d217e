#!/usr/bin/env python3
"""The PyTorch peer of the model benchmark's `conv3x3_<B>x<C>x<H>x<W>x<COUT>` cases.

Pi3X's conv heads and VGGT's DPT heads spend most of their time in 3x3 convolutions. This times
the same convolutions, float32 with bias, the ways the references run them, on the machine at
hand and in the same table format as the port's cases, so the two can be run one right after
the other:
  - `replicate nchw`: `F.pad(..., mode="replicate")`, then `F.conv2d` (Pi3X's heads);
  - `zeros nhwc`: `nn.Conv2d(padding=1)` on a channels-last tensor (VGGT's DPT heads: their
    maps come from the tokens by a transpose, so PyTorch keeps them channels-last and oneDNN
    picks its channels-last kernels: 1.06-1.3x faster than on the same map channels-first on
    four of VGGT's five head shapes on a 2-core AMD EPYC, 0.8x on 2x1024x16x16x256).
Run it by hand, never in CI, with the venv of scripts/bench_model_vs_torch.sh (it has torch):

    OMP_NUM_THREADS=2 target/bench-torch/venv/bin/python scripts/conv3x3_peer.py 4x64x128x128x128
    cargo run --release -p geoff3d-model --example bench_model -- conv3x3_4x64x128x128x128
"""

import sys
import time

import torch
import torch.nn.functional as F


def main():
    shapes = sys.argv[1:] or ["4x256x32x32x512", "4x128x64x64x256", "4x64x128x128x128"]
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads")
    gen = torch.Generator().manual_seed(0)
    for shape in shapes:
        b, c, h, w, cout = (int(v) for v in shape.split("x"))
        x = torch.rand(b, c, h, w, generator=gen)
        weight = torch.rand(cout, c, 3, 3, generator=gen)
        bias = torch.rand(cout, generator=gen)
        conv = torch.nn.Conv2d(c, cout, 3, padding=1)
        with torch.no_grad():
            conv.weight.copy_(weight)
            conv.bias.copy_(bias)
        x_last = x.contiguous(memory_format=torch.channels_last)
        ways = {
            "replicate nchw": lambda: F.conv2d(
                F.pad(x, (1, 1, 1, 1), mode="replicate"), weight, bias
            ),
            "zeros nhwc": lambda: conv(x_last),
        }
        for way, run in ways.items():
            with torch.no_grad():
                run()  # warm-up
                times = []
                for _ in range(7):
                    t = time.perf_counter()
                    run()
                    times.append(time.perf_counter() - t)
            median = sorted(times)[3]
            flop = 2 * b * cout * 9 * c * h * w
            print(
                f"| conv3x3_{shape} ({way}) | median {median * 1e3:.2f} ms "
                f"| {flop / median / 1e9:.1f} GFLOP/s |"
            )


if __name__ == "__main__":
    main()
