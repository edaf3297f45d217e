#!/usr/bin/env python3
"""The PyTorch peer of the model benchmark's `conv3x3_<B>x<C>x<H>x<W>x<COUT>` cases.

Pi3X's conv heads spend most of their time in 3x3 convolutions with replicate padding; this
times the same convolutions as the reference runs them (`F.pad(..., mode="replicate")`, then
`F.conv2d` with bias, float32) on the machine at hand, in the same table format as the port's
cases, so the two can be run one right after the other. Run it by hand, never in CI, with the
venv of scripts/bench_model_vs_torch.sh (it has torch):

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

        def conv():
            return F.conv2d(F.pad(x, (1, 1, 1, 1), mode="replicate"), weight, bias)

        with torch.no_grad():
            conv()  # warm-up
            times = []
            for _ in range(7):
                t = time.perf_counter()
                conv()
                times.append(time.perf_counter() - t)
        median = sorted(times)[3]
        flop = 2 * b * cout * 9 * c * h * w
        print(
            f"| conv3x3_{shape} | median {median * 1e3:.2f} ms | {flop / median / 1e9:.1f} GFLOP/s |"
        )


if __name__ == "__main__":
    main()
