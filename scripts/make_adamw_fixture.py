"""AdamW + gradient clipping oracle for geoff3d-train: torch.optim.AdamW (betas 0.9/0.95,
eps 1e-8, decoupled weight decay 0.05 on 2-D+ tensors except biases) and
torch.nn.utils.clip_grad_norm_(max_norm=1.0) on three small named parameters for five steps
with seeded gradients (steps 3 and 4 large enough to be clipped) and a per-step learning-rate
factor. Writes crates/train/tests/fixtures/adamw/{inputs,outputs}.safetensors.

    python scripts/make_adamw_fixture.py OUT_DIR        (needs torch and safetensors)
"""

import json
import sys

import torch
from safetensors.torch import save_file

out = sys.argv[1]
torch.manual_seed(5)
torch.set_num_threads(1)
shapes = {
    "encoder.blocks.0.mlp.fc1.weight": (4, 3),
    "camera_head.fc_t.bias": (3,),
    "register_token": (1, 1, 2, 3),
}
base_lr = {
    "encoder.blocks.0.mlp.fc1.weight": 1e-4,
    "camera_head.fc_t.bias": 1e-1,
    "register_token": 1e-2,
}
decay = {n: (0.0 if len(s) <= 1 or n.endswith(".bias") else 0.05) for n, s in shapes.items()}
steps = 5
lr_factor = [0.2, 0.6, 1.0, 0.9, 0.5]
grad_scale = [0.1, 0.3, 2.0, 5.0, 0.2]
inputs, outputs = {}, {}
params = {}
for n, s in shapes.items():
    init = torch.randn(s)
    inputs[f"init.{n}"] = init.clone()
    params[n] = torch.nn.Parameter(init.clone())
groups = [{"params": [params[n]], "lr": base_lr[n], "weight_decay": decay[n]} for n in shapes]
opt = torch.optim.AdamW(groups, betas=(0.9, 0.95), eps=1e-8)
for t in range(steps):
    for n in shapes:
        g = torch.randn(shapes[n]) * grad_scale[t]
        inputs[f"grad.{t}.{n}"] = g.clone()
        params[n].grad = g
    norm = torch.nn.utils.clip_grad_norm_([params[n] for n in shapes], 1.0)
    outputs[f"norm.{t}"] = norm.reshape(())
    for group, n in zip(opt.param_groups, shapes):
        group["lr"] = base_lr[n] * lr_factor[t]
    opt.step()
    for n in shapes:
        outputs[f"param.{t}.{n}"] = params[n].detach().clone()
for group, n in zip(opt.param_groups, shapes):
    state = opt.state[group["params"][0]]
    outputs[f"exp_avg.{n}"] = state["exp_avg"].clone()
    outputs[f"exp_avg_sq.{n}"] = state["exp_avg_sq"].clone()
inputs["lr_factor"] = torch.tensor(lr_factor, dtype=torch.float64)
save_file(inputs, f"{out}/inputs.safetensors")
save_file(outputs, f"{out}/outputs.safetensors")
meta = {"base_lr": base_lr, "weight_decay": decay, "steps": steps, "torch": torch.__version__}
print(json.dumps(meta))
