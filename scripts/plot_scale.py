"""Plot `geoff3d bench scale --views A,B,…` (its WORK/scale.json): the seconds of every stage
stacked per survey size, and the peak RSS on a second axis, like the runtime figure of the
GeoFF3D paper. Needs matplotlib (a scratch venv: `python -m venv v && v/bin/pip install
matplotlib`).

    python scripts/plot_scale.py WORK/scale.json OUT.png
"""

import json
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

LABELS = {
    "load_scene": "load scene",
    "plan_with_footprints": "plan",
    "predictor": "predictor calls (simulated)",
    "inference_rest": "inference beyond the predictor",
    "alignment": "alignment",
    "fusion": "fusion",
    "export": "export (PLY, LAZ, COLMAP)",
    "copc": "COPC",
    "dsm": "DSM",
    "orthophoto": "orthophoto",
}


def main():
    if len(sys.argv) != 3:
        sys.exit("usage: plot_scale.py WORK/scale.json OUT.png")
    with open(sys.argv[1]) as f:
        data = json.load(f)
    sizes = data["sizes"]
    if not sizes:
        sys.exit(f"{sys.argv[1]}: no sizes measured")
    views = [s["views"] for s in sizes]
    keys = [k for k, _ in sizes[0]["stages"]]
    x = range(len(views))
    fig, ax = plt.subplots(figsize=(8, 6), dpi=120)
    bottom = [0.0] * len(views)
    cmap = plt.get_cmap("tab10")
    for i, key in enumerate(keys):
        values = [dict(s["stages"]).get(key, 0.0) for s in sizes]
        ax.bar(x, values, bottom=bottom, color=cmap(i % 10), label=LABELS.get(key, key))
        bottom = [b + v for b, v in zip(bottom, values)]
    ax.set_xticks(list(x), [str(v) for v in views])
    ax.set_xlabel("views")
    ax.set_ylabel("seconds per stage (stacked)")
    rss = ax.twinx()
    rss.plot(list(x), [s["peak_rss_gib"] for s in sizes], "k-o", label="peak RSS")
    rss.set_ylabel("peak RSS (GiB)")
    rss.set_ylim(bottom=0)
    handles, labels = ax.get_legend_handles_labels()
    h2, l2 = rss.get_legend_handles_labels()
    ax.legend(
        handles + h2,
        labels + l2,
        fontsize=8,
        loc="upper center",
        bbox_to_anchor=(0.5, -0.14),
        ncol=3,
    )
    ax.set_title(
        f"geoff3d on simulated block surveys ({data['width']}×{data['height']}), "
        f"{data['cpu']}, {data['threads']} threads",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(sys.argv[2])
    print(f"wrote {sys.argv[2]}")


if __name__ == "__main__":
    main()
