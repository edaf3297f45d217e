//! One module per subcommand.

pub mod bench;
pub mod bench_chunk_size;
pub mod bench_fuzz;
pub mod bench_maps;
pub mod bench_priors;
pub mod bench_report;
pub mod bench_scale;
pub mod bench_slrf;
pub mod bench_study;
pub mod bench_train;
pub mod demo;
pub mod eval;
pub mod export;
mod fuzz_mutate;
pub mod plan;
pub mod reconstruct;
pub mod small_network;
pub mod stages;
pub mod synth;
pub mod train;
pub mod weights;

/// The values a group of flags takes when none is given (its clap defaults), for commands
/// that build another command's options in code (`demo`, the benchmarks): the defaults are
/// then written once, on the flags.
pub fn flag_defaults<T: clap::Args + clap::FromArgMatches>() -> T {
    let matches = T::augment_args(clap::Command::new("defaults"))
        .try_get_matches_from(["defaults"])
        .expect("every flag of the group is optional");
    T::from_arg_matches(&matches).expect("the defaults parse")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flag_defaults_are_the_documented_defaults() {
        let plan: plan::PlanOptions = flag_defaults();
        assert_eq!((plan.max_views, plan.min_chunk_size), (30, 8));
        assert!(matches!(plan.pipeline, plan::PipelineArg::Hierarchical));
        assert!(matches!(plan.footprints, plan::FootprintArg::PriorPlane));
        assert!(plan.ground_height.is_none() && plan.origin.is_none() && !plan.force_plan);
        let run: reconstruct::RunOptions = flag_defaults();
        assert_eq!(run.predictor, "simulated");
        assert_eq!(
            (run.voxel.as_str(), run.max_side, run.seed),
            ("auto", 518, 0)
        );
        assert!(run.align.is_none());
        assert!(matches!(run.align_or_default(), reconstruct::AlignArg::Ga));
        let vggt = reconstruct::RunOptions {
            predictor: "vggt".into(),
            ..flag_defaults()
        };
        assert!(matches!(
            vggt.align_or_default(),
            reconstruct::AlignArg::Sim3
        ));
        assert!(!run.no_propagation && run.perturb.is_none() && run.weights.is_none());
    }
}
