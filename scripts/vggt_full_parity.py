"""Full-size VGGT parity case from the public reference (github.com/facebookresearch/vggt): builds
the official VGGT() (VGGT-1B layout, track head included) with the reference's own random
initialisation after torch.manual_seed(SEED), writes its state dict, a 3-view 168x224 input and the
reference outputs, and times the forward.

    python scripts/vggt_full_parity.py OUT_DIR [SEED] [VGGT_SOURCE_DIR]

SEED defaults to 2 (see DEFAULT_SEED).

OUT_DIR receives weights.safetensors (the full state_dict(), float32, about 5 GB),
inputs.safetensors (`imgs`, (1, 3, 3, 168, 224), uniform in [0, 1)) and outputs.safetensors
(pose_enc, depth, depth_conf, world_points, world_points_conf, and extrinsic / intrinsic from
pose_encoding_to_extri_intri(pose_enc, image_size_hw=(168, 224))). Compare a port's outputs with
these tensor by tensor (max|diff| / max|ref|). VGGT_SOURCE_DIR is the folder holding the unmodified
reference `vggt/` package (default: the current directory); no reference code ships with this
repository. model(imgs) is called without query points, so the track head is built (its weights
are in the state dict) but not run. CPU, float32, eval(), no_grad(), 2 threads. Needs torch,
numpy, safetensors, einops, huggingface_hub; about 6 GiB of memory.
"""

import json
import os
import sys
import time

import torch
from safetensors.torch import save_file

IMAGE_SEED = 99
# The reference's init leaves the FoV outputs of the camera head to chance: they pass a ReLU, and
# where they end <= 0 the FoV is 0 and the intrinsics are infinite (seeds 0, 3, 4, 5, 7, 8 on this
# input). Seed 2 gives FoV 0.9 to 1.8 rad for all three views.
DEFAULT_SEED = 2
S, H, W = 3, 168, 224


def main():
    out = sys.argv[1]
    seed = int(sys.argv[2]) if len(sys.argv) > 2 else DEFAULT_SEED
    sys.path.insert(0, os.path.abspath(sys.argv[3] if len(sys.argv) > 3 else "."))
    from vggt.models.vggt import VGGT
    from vggt.utils.pose_enc import pose_encoding_to_extri_intri

    torch.set_num_threads(2)
    torch.use_deterministic_algorithms(True)
    os.makedirs(out, exist_ok=True)

    torch.manual_seed(seed)
    t = time.perf_counter()
    model = VGGT().eval()
    build_s = time.perf_counter() - t
    sd = model.state_dict()
    save_file(
        {k: v.detach().float().contiguous() for k, v in sd.items()}, f"{out}/weights.safetensors"
    )
    n_values = sum(v.numel() for v in sd.values())
    n_tensors = len(sd)
    del sd

    g = torch.Generator().manual_seed(IMAGE_SEED)
    imgs = torch.rand(1, S, 3, H, W, generator=g)
    save_file({"imgs": imgs.contiguous()}, f"{out}/inputs.safetensors")

    with torch.no_grad():
        t = time.perf_counter()
        pred = model(imgs.clone())
        forward_s = time.perf_counter() - t
        extrinsic, intrinsic = pose_encoding_to_extri_intri(pred["pose_enc"], image_size_hw=(H, W))
    names = ["pose_enc", "depth", "depth_conf", "world_points", "world_points_conf"]
    outputs = {k: pred[k] for k in names}
    outputs["extrinsic"], outputs["intrinsic"] = extrinsic, intrinsic
    outputs = {k: v.detach().float().contiguous() for k, v in outputs.items()}
    save_file(outputs, f"{out}/outputs.safetensors")
    print(
        json.dumps(
            {
                "model": "VGGT (full size, reference random init)",
                "seed": seed,
                "image_seed": IMAGE_SEED,
                "views": S,
                "image_hw": [H, W],
                "state_dict_tensors": n_tensors,
                "state_dict_values": n_values,
                "build_s": build_s,
                "forward_s": forward_s,
                "threads": torch.get_num_threads(),
                "outputs": {
                    k: {
                        "shape": list(v.shape),
                        "max_abs": v.abs().max().item(),
                        "finite": bool(torch.isfinite(v).all()),
                    }
                    for k, v in outputs.items()
                },
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
