#!/usr/bin/env python3
"""Regenerate the PyTorch `.pth` checkpoint fixtures of crates/model/tests/fixtures/ (run by hand,
never in CI).

The checkpoints hold the weights of the tiny Pi3 parity model
(shared/fixtures/model/pi3_tiny/weights.safetensors, the smallest tiny model, 1.8 MB in f32),
unchanged, saved with `torch.save` in its default zip format:

  pi3_tiny_model_key.pth   {"model": state_dict, "epoch": 3, "args": {...}}  (the layout of the
                           GeoFF3D training checkpoints: state dict under "model", other entries
                           beside it)
  pi3_tiny_bare.pth        the bare state dict (an OrderedDict, as `module.state_dict()` returns)
  no_state_dict.pth        a checkpoint without tensors (for the loader's error message)

crates/model/tests/pth_checkpoint.rs loads both and checks that every tensor equals the
safetensors tensor bit for bit and that the forward passes agree.

Needs a scratch virtual environment with torch, safetensors and numpy (CPU build is enough):
    python3 -m venv venv-torch
    venv-torch/bin/pip install torch --index-url https://download.pytorch.org/whl/cpu
    venv-torch/bin/pip install safetensors numpy
    venv-torch/bin/python scripts/make_pth_fixture.py
"""

import collections
import os

import torch
from safetensors.torch import load_file

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
SRC = os.path.join(ROOT, "..", "shared", "fixtures", "model", "pi3_tiny", "weights.safetensors")
OUT = os.path.join(ROOT, "crates", "model", "tests", "fixtures")
LIMIT = 2_000_000  # bytes per checkpoint file kept in the repository


def main():
    os.makedirs(OUT, exist_ok=True)
    tensors = load_file(SRC)
    # keys.txt lists the tensors in state_dict() order. Each tensor owns its storage (no shared
    # or offset views), like a real state dict.
    with open(os.path.join(os.path.dirname(SRC), "keys.txt")) as f:
        order = [line.split("\t")[0] for line in f if line.strip()]
    assert sorted(order) == sorted(tensors), "keys.txt and weights.safetensors disagree"
    state = collections.OrderedDict((k, tensors[k].clone().contiguous()) for k in order)
    # `module.state_dict()` attaches per-module versions; torch.save pickles them as a
    # `_metadata` attribute of the OrderedDict, which a reader must skip.
    state._metadata = collections.OrderedDict([("", {"version": 1})])
    paths = {
        "pi3_tiny_model_key.pth": {
            "model": state,
            "epoch": 3,
            "args": {"lr": 1e-4, "img_size": 518},
        },
        "pi3_tiny_bare.pth": state,
        # No state dict at all: the loader must say so instead of reporting every key missing.
        "no_state_dict.pth": {"epoch": 3, "args": {"lr": 1e-4}},
    }
    for name, obj in paths.items():
        path = os.path.join(OUT, name)
        torch.save(obj, path)  # default: zip-based format of torch >= 1.6
        size = os.path.getsize(path)
        if size >= LIMIT:
            raise SystemExit(f"{name}: {size} bytes, over the {LIMIT}-byte limit")
        back = torch.load(path, map_location="cpu", weights_only=True)
        if name == "no_state_dict.pth":
            print(f"{name}: {size} bytes")
            continue
        back = back["model"] if "model" in back else back
        assert list(back.keys()) == list(state.keys())
        assert all(torch.equal(back[k], state[k]) for k in state)
        print(f"{name}: {len(state)} tensors, {size} bytes")


if __name__ == "__main__":
    main()
