//! Parameter groups: each parameter takes the learning rates of the group whose name prefix is
//! its longest match (the reference matches prefixes of the wrapper's `model.`-prefixed names;
//! the names here are the network's own, without that prefix), and weight decay except for 1-D
//! tensors and biases.

/// One group's peak and final learning rate.
#[derive(Debug, Clone, PartialEq)]
pub struct ParamGroup {
    /// Name prefix (a module path such as `camera_head`); empty for the default group.
    pub prefix: String,
    pub lr: f64,
    pub min_lr: f64,
}

/// The groups of one stage, longest prefix first.
#[derive(Debug, Clone, PartialEq)]
pub struct ParamGroups {
    groups: Vec<ParamGroup>,
    /// Weight decay of the decayed parameters.
    pub weight_decay: f64,
}

impl ParamGroups {
    /// Groups from (prefix, lr, min_lr); the empty prefix is the default for every other name.
    pub fn new(groups: Vec<ParamGroup>, weight_decay: f64) -> Self {
        let mut groups = groups;
        groups.sort_by(|a, b| {
            b.prefix
                .len()
                .cmp(&a.prefix.len())
                .then(a.prefix.cmp(&b.prefix))
        });
        Self {
            groups,
            weight_decay,
        }
    }

    /// The stage-1 table of the authors' `geoff3d_stage1.yaml`.
    pub fn stage1() -> Self {
        let g = |prefix: &str, lr: f64, min_lr: f64| ParamGroup {
            prefix: prefix.to_string(),
            lr,
            min_lr,
        };
        Self::new(
            vec![
                g("", 1e-5, 5e-8),
                g("encoder", 1e-7, 1e-9),
                g("world_translation_encoder", 1e-4, 1e-7),
                g("world_rotation_encoder", 5e-5, 5e-8),
                g("camera_decoder", 5e-5, 5e-8),
                g("camera_head", 1e-4, 1e-7),
                g("point_decoder", 2e-5, 2e-8),
                g("point_head", 2e-5, 2e-8),
            ],
            0.05,
        )
    }

    /// Stage 2: the launcher's 5e-6 / 5e-8 for every module (the stage-2 per-module file is not
    /// among the authors' stored sources).
    pub fn stage2() -> Self {
        Self::new(
            vec![ParamGroup {
                prefix: String::new(),
                lr: 5e-6,
                min_lr: 5e-8,
            }],
            0.05,
        )
    }

    /// One group for every parameter (the stages' floor ratio min/lr = 1/200 kept).
    pub fn uniform(lr: f64, min_lr: f64) -> Self {
        Self::new(
            vec![ParamGroup {
                prefix: String::new(),
                lr,
                min_lr,
            }],
            0.05,
        )
    }

    /// The groups of a stage.
    pub fn for_stage(stage: crate::Stage) -> Self {
        match stage {
            crate::Stage::One => Self::stage1(),
            crate::Stage::Two => Self::stage2(),
        }
    }

    /// Every group scaled so that the default group's peak is `lr` (a user's `--lr`).
    pub fn scaled_to(&self, lr: f64) -> Self {
        let base = self.group_of("").lr;
        let factor = lr / base;
        Self {
            groups: self
                .groups
                .iter()
                .map(|g| ParamGroup {
                    prefix: g.prefix.clone(),
                    lr: g.lr * factor,
                    min_lr: g.min_lr * factor,
                })
                .collect(),
            weight_decay: self.weight_decay,
        }
    }

    /// The group of a parameter: the longest prefix that matches whole name components.
    pub fn group_of(&self, name: &str) -> &ParamGroup {
        self.groups
            .iter()
            .find(|g| {
                g.prefix.is_empty()
                    || name == g.prefix
                    || (name.starts_with(&g.prefix) && name[g.prefix.len()..].starts_with('.'))
            })
            .unwrap_or(&self.groups[self.groups.len() - 1])
    }

    /// Weight decay of a parameter: none for 1-D tensors and biases (LayerNorm/GroupNorm
    /// weights, LayerScale gammas); the reference decays `register_token`, `pos_embed` and the
    /// other multi-dimensional tokens.
    pub fn weight_decay_of(&self, name: &str, rank: usize) -> f64 {
        if rank <= 1 || name.ends_with(".bias") {
            0.0
        } else {
            self.weight_decay
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn longest_whole_component_prefix_wins() {
        let g = ParamGroups::stage1();
        assert_eq!(g.group_of("camera_head.fc_t.weight").lr, 1e-4);
        assert_eq!(g.group_of("camera_decoder.blocks.0.norm1.weight").lr, 5e-5);
        assert_eq!(g.group_of("encoder.blocks.3.mlp.fc1.weight").lr, 1e-7);
        // `depth_encoder` is not `encoder`: it falls to the default group.
        assert_eq!(g.group_of("depth_encoder.patch_embed.proj.weight").lr, 1e-5);
        assert_eq!(g.group_of("register_token").lr, 1e-5);
        assert_eq!(g.weight_decay_of("decoder.0.norm1.weight", 1), 0.0);
        assert_eq!(g.weight_decay_of("camera_head.fc_t.bias", 1), 0.0);
        assert_eq!(g.weight_decay_of("register_token", 4), 0.05);
        let s = g.scaled_to(1e-3);
        assert!((s.group_of("camera_head.fc_t.weight").lr - 1e-2).abs() < 1e-12);
    }
}
