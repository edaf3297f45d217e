"""`geoff3d-ray SCENE --out RUN --address ADDR [FLAGS…]`: any other flag is a flag of
`geoff3d reconstruct` and goes to `geoff3d run prepare`."""

import argparse
import subprocess
import sys

import ray

from .executor import run_on_ray


def main(argv=None):
    parser = argparse.ArgumentParser(
        prog="geoff3d-ray",
        description="Reconstruct SCENE into RUN on a Ray cluster: one task per chunk, following "
        "RUN/dag.json, then one per fusion band, one per part of the COPC file (as many as "
        "bands), then one per part of the orthophoto. RUN must be on a filesystem every node "
        "sees at the same path. Other "
        "flags are passed to `geoff3d run prepare` (any flag of `geoff3d reconstruct`).",
    )
    parser.add_argument("scene")
    parser.add_argument("--out", required=True, help="run directory (shared by every node)")
    parser.add_argument("--address", default="auto", help="Ray cluster address (default: auto)")
    parser.add_argument("--num-cpus", type=float, default=1, help="CPUs per chunk task")
    parser.add_argument("--num-gpus", type=float, default=0, help="GPUs per chunk task")
    parser.add_argument("--max-retries", type=int, default=3, help="retries of a failed task")
    parser.add_argument(
        "--fusion-bands",
        type=int,
        default=None,
        help="bands of tile rows the fusion is cut into, one task each, and as many COPC parts "
        "(default: one band per 16 chunks)",
    )
    parser.add_argument(
        "--ortho-bands",
        type=int,
        default=None,
        help="parts of rows the orthophoto is cut into, one task each (default: as many as "
        "fusion bands)",
    )
    args, flags = parser.parse_known_args(argv)
    try:
        out = run_on_ray(
            args.scene,
            args.out,
            flags,
            args.address,
            num_cpus=args.num_cpus,
            num_gpus=args.num_gpus,
            max_retries=args.max_retries,
            fusion_bands=args.fusion_bands,
            ortho_bands=args.ortho_bands,
            log=lambda line: print(line, file=sys.stderr, flush=True),
        )
    except subprocess.CalledProcessError as e:
        detail = (e.stderr or "").strip() if isinstance(e.stderr, str) else ""
        sys.exit(
            f"geoff3d-ray: `{' '.join(e.cmd)}` failed ({e.returncode}){': ' + detail if detail else ''}"
        )
    except ray.exceptions.RayTaskError as e:
        sys.exit(
            f"geoff3d-ray: a task failed after {args.max_retries} retries: {e.cause}\n"
            f"(the chunks and bands done are kept in {args.out}; run the same command again to "
            "resume)"
        )
    sys.stdout.write(out)


if __name__ == "__main__":
    main()
