"""geoff3d on Ray: `geoff3d run prepare` on the driver, one Ray task per chunk following the
run's task graph (`dag.json`), then `geoff3d run finish`. The outputs are byte-identical to
`geoff3d reconstruct --propagation-order level` with the same flags."""

from .executor import run_on_ray

__all__ = ["run_on_ray"]
