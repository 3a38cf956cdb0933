"""The B-mode renderer against real frames: grey-level statistics of acoustic shadow, bright
obstacle surface and tissue speckle in a real recording (PLUS's SpinePhantomFreehand) and in
simulated frames of the thesis phantom with the probe over the wooden rod, and the histogram
figure of docs/simulation.md ("Realism against real frames").

    python3 -m freehand_us_guide.simulation.realism --out docs/simulation

Regions of the real frame are boxes read off the image (frame 10: the central laminar arch at
rows 90–170, its shadow cone in columns 400–470); regions of simulated frames come from the
phantom's analytic shapes (ground truth), see ``rod_regions``.
"""
from __future__ import annotations

import argparse
import json
import pathlib
import sys

import numpy as np
from scipy.ndimage import uniform_filter

from ..geometry import ImageGeometry, upright_probe_pose
from ..io.plus import plus_data_dir
from .bmode import BModeSimulator, RendererConfig
from .phantom import Phantom, load_phantom

REPO = pathlib.Path(__file__).resolve().parents[3]
REAL_SEQUENCE = plus_data_dir() / "SpinePhantomFreehand.igs.mha"
PHANTOM = REPO / "config" / "phantom_thesis.yaml"

# SpinePhantomFreehand.igs.mha, frame 10 (820×616, ≈ 0.08 mm/px, data in columns 187..631,
# rows 12..601): boxes (rows, columns) looked up on the image.
REAL_FRAME = 10
REAL_FACE_ROW = 12
REAL_SPACING = 0.08e-3                       # m per pixel (PLUS config: ≈ 0.08 mm)
REAL_SHADOW = (slice(200, 600), slice(400, 470))   # under the central arch
REAL_RIDGE_SEARCH = (slice(90, 170), slice(340, 500))  # the arch
REAL_TISSUE = (slice(60, 100), slice(200, 620))    # speckle above the bone, below the saturated near field

# Image planes y = const (probe yaw 0) where the rod lies on agar, clear of the cube and the
# potato; the probe sits 12 mm to the side of the rod so that agar beside it is in the image.
SIM_PLANES_Y = (0.042, 0.045, 0.048, 0.051, -0.045, -0.042)


def ridge_values(image: np.ndarray, search: np.ndarray) -> np.ndarray:
    """Grey levels ± 2 rows around, in every column of the boolean ``search`` mask, the row
    where the 5 × 5 mean of ``image`` peaks inside the mask: a bright surface picked the same
    way on real and simulated frames."""
    smooth = np.where(search, uniform_filter(np.asarray(image, dtype=float), 5), -1.0)
    values = []
    for column in np.flatnonzero(search.any(axis=0)):
        peak = int(smooth[:, column].argmax())
        values.append(image[max(peak - 2, 0):peak + 3, column])
    return np.concatenate(values).astype(float)


def real_regions(frame: np.ndarray) -> dict[str, np.ndarray]:
    """Grey levels of shadow, bone ridge and tissue of a real frame (the boxes above)."""
    frame = np.asarray(frame, dtype=float)
    search = np.zeros(frame.shape, dtype=bool)
    search[REAL_RIDGE_SEARCH] = True
    return {"shadow": frame[REAL_SHADOW].ravel(), "surface": ridge_values(frame, search),
            "tissue": frame[REAL_TISSUE].ravel()}


def rod_regions(phantom: Phantom, geometry: ImageGeometry, pose: np.ndarray) -> dict[str, np.ndarray]:
    """Ground-truth pixel masks of a frame from ``pose``: ``shadow`` — columns whose beam
    crosses ≥ 1 mm of wood, from 1 mm under the rod to the image bottom (no energy gets
    through: the container bottom there is not seen either); ``surface`` — ± 1 mm around the
    rod entry in those columns; ``tissue`` — agar columns that meet nothing else above 55 mm,
    from 3 mm depth."""
    wood, agar = phantom.material_label("wood"), phantom.material_label("agar")
    u, v = np.meshgrid(np.arange(geometry.columns), np.arange(geometry.rows))
    points = geometry.pixel_to_probe(u, v) @ pose[:3, :3].T + pose[:3, 3]
    labels = phantom.material_at(points.reshape(-1, 3)).reshape(u.shape)
    margin = int(round(1e-3 / geometry.spacing_v))
    masks = {name: np.zeros(u.shape, dtype=bool) for name in ("shadow", "surface", "tissue")}
    deep = int(round(0.055 / geometry.spacing_v))
    for column in range(geometry.columns):
        is_wood = np.flatnonzero(labels[:, column] == wood)
        if is_wood.size * geometry.spacing_v >= 1e-3:
            entry, exit_ = is_wood[0], is_wood[-1]
            masks["shadow"][exit_ + 1 + margin:, column] = True
            masks["surface"][max(entry - margin, 0):entry + margin + 1, column] = True
        elif is_wood.size == 0 and np.all(labels[:deep, column] == agar):
            masks["tissue"][int(round(0.003 / geometry.spacing_v)):deep, column] = True
    return masks


def _summary(values: np.ndarray) -> dict[str, float]:
    p5, p25, p50, p75, p95 = np.percentile(values, [5, 25, 50, 75, 95])
    return {"n": int(values.size), "mean": round(float(values.mean()), 1), "p5": float(p5), "p25": float(p25),
            "median": float(p50), "p75": float(p75), "p95": float(p95),
            "zeros": round(float(np.mean(values == 0)), 3)}


def _depth_profile(images, masks, spacing: float, face_row: int, bin_m: float = 2e-3):
    """Median grey of the masked pixels of all images per depth bin: (depth mm, median)."""
    rows = np.concatenate([np.nonzero(mask)[0] for mask in masks])
    values = np.concatenate([image[mask] for image, mask in zip(images, masks)])
    bins = ((rows - face_row) * spacing / bin_m).astype(int)
    depth, median = [], []
    for b in np.unique(bins):
        chosen = bins == b
        if chosen.sum() >= 50:
            depth.append((b + 0.5) * bin_m * 1e3)
            median.append(float(np.median(values[chosen])))
    return np.array(depth), np.array(median)


def measure(real_path: pathlib.Path = REAL_SEQUENCE, phantom_path: pathlib.Path = PHANTOM,
            config: RendererConfig = RendererConfig(gain_jitter=0.0, tgc_jitter=0.0)) -> dict:
    """Grey values per region, real and simulated, and the shadows' median grey vs depth."""
    from ..io.plus import read_plus_sequence

    frame = np.asarray(read_plus_sequence(str(real_path)).images[REAL_FRAME], dtype=float)
    real = real_regions(frame)
    shadow_mask = np.zeros(frame.shape, dtype=bool)
    shadow_mask[REAL_SHADOW] = True
    real_profile = _depth_profile([frame], [shadow_mask], REAL_SPACING, REAL_FACE_ROW)

    phantom = load_phantom(phantom_path)
    geometry = ImageGeometry()
    simulator = BModeSimulator(phantom, geometry, config)
    simulated = {"shadow": [], "surface": [], "tissue": []}
    images, shadows = [], []
    rod = phantom.shapes[phantom.region_names.index("rod") - 1]
    for y in SIM_PLANES_Y:
        rod_x = rod.start[0] + (y - rod.start[1]) / (rod.end[1] - rod.start[1]) * (rod.end[0] - rod.start[0])
        pose = upright_probe_pose(rod_x - 0.012, y, phantom.surface_z, 0.0)
        image = simulator.render(pose).astype(float)
        masks = rod_regions(phantom, geometry, pose)
        simulated["shadow"].append(image[masks["shadow"]])
        simulated["surface"].append(ridge_values(image, masks["surface"]))
        simulated["tissue"].append(image[masks["tissue"]])
        images.append(image)
        shadows.append(masks["shadow"])
    simulated = {name: np.concatenate(values) for name, values in simulated.items()}
    sim_profile = _depth_profile(images, shadows, geometry.spacing_v, 0)
    return {"real": real, "simulated": simulated, "real_profile": real_profile, "sim_profile": sim_profile,
            "real_frame": frame, "sim_frame": images[0]}


def figure(result: dict, path: pathlib.Path) -> None:
    """Histograms real vs simulated per region, the shadows' floor vs depth, and the two frames."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 3, figsize=(13, 7.5))
    titles = {"shadow": "acoustic shadow", "surface": "obstacle surface (bone ridge / rod top)",
              "tissue": "tissue speckle (above bone / agar)"}
    bins = np.arange(0, 257, 4)
    for ax, name in zip(axes[0], ("shadow", "surface", "tissue")):
        for key, colour, label in (("real", "tab:blue", "real (spine phantom)"),
                                   ("simulated", "tab:orange", "simulated (thesis phantom)")):
            values = result[key][name]
            ax.hist(values, bins=bins, density=True, histtype="step", linewidth=1.6, color=colour,
                    label=f"{label}: median {np.median(values):.0f}, zeros {np.mean(values == 0):.0%}")
        ax.set_title(titles[name], fontsize=10)
        ax.set_xlabel("grey")
        ax.set_yscale("log")
        ax.legend(fontsize=7)
    axes[0, 0].set_ylabel("density (log)")
    ax = axes[1, 0]
    for key, colour, label in (("real_profile", "tab:blue", "real"), ("sim_profile", "tab:orange", "simulated")):
        depth, median = result[key]
        ax.plot(depth, median, "o-", color=colour, label=label, markersize=3)
    ax.set_xlabel("depth below the face, mm")
    ax.set_ylabel("median grey in the shadow")
    ax.set_title("shadow floor vs depth (2 mm bins)", fontsize=10)
    ax.legend(fontsize=8)
    for ax, key, title in ((axes[1, 1], "real_frame", "real: SpinePhantomFreehand frame 10"),
                           (axes[1, 2], "sim_frame", "simulated: thesis phantom, plane y = 42 mm")):
        ax.imshow(result[key], cmap="gray", vmin=0, vmax=255, aspect="equal")
        ax.set_title(title, fontsize=10)
        ax.axis("off")
    rows, columns = REAL_SHADOW
    axes[1, 1].add_patch(plt.Rectangle((columns.start, rows.start), columns.stop - columns.start,
                                       rows.stop - rows.start, fill=False, edgecolor="tab:blue"))
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python3 -m freehand_us_guide.simulation.realism", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--plus-seq", default=str(REAL_SEQUENCE), help="SpinePhantomFreehand.igs.mha")
    parser.add_argument("--phantom", default=str(PHANTOM))
    parser.add_argument("--out", default=str(REPO / "docs" / "simulation"), help="directory for realism.png")
    args = parser.parse_args(argv)
    if not pathlib.Path(args.plus_seq).is_file():
        print(f"realism: no such file {args.plus_seq}", file=sys.stderr)
        return 2
    result = measure(pathlib.Path(args.plus_seq), pathlib.Path(args.phantom))
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    figure(result, out / "realism.png")
    table = {key: {name: _summary(values) for name, values in result[key].items()} for key in ("real", "simulated")}
    table["shadow_median_vs_depth_mm"] = {
        key: [[round(float(d), 1), m] for d, m in zip(*result[f"{key}_profile"])] for key in ("real", "sim")}
    print(json.dumps(table))
    return 0


if __name__ == "__main__":
    sys.exit(main())
